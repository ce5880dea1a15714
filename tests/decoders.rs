//! Bad input never crashes anything: every decoder is fed random bytes and mutated valid
//! payloads, and must answer with a value or an error, never a panic. CI runs proptest's
//! default number of cases; the fuzz run in docs/tests.md sets `PROPTEST_CASES=1000000`.

use octotwin_core::msg::{
    ControllerStatus, JointCommand, JointState, OptimizerStatus, Plan, PlanReply, ResetRequest,
    RunRecord, Setpoint, ShadowAlarm, ShadowResidual, StateFlags,
};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{JOINTS, Message, Robot};
use proptest::prelude::*;

fn state() -> Vec<u8> {
    JointState {
        schema: JointState::VERSION,
        step: 77,
        sim_time: 0.077,
        q: [0.1; JOINTS],
        qd: [-0.2; JOINTS],
        current: [1.5; JOINTS],
        torque: [20.0; JOINTS],
        flags: StateFlags::ENABLED,
    }
    .encode()
}

fn command() -> Vec<u8> {
    JointCommand {
        schema: JointCommand::VERSION,
        step: 77,
        current: [0.5; JOINTS],
        enable: true,
    }
    .encode()
}

fn plan() -> Vec<u8> {
    tasks::build(&Robot::reference(), TaskKind::PegInHole, 2)
        .unwrap()
        .plan
        .encode()
}

/// A small plan with its own timing (ṡ = 1 between rests at the ends), so that mutations
/// often land in the timing's numbers.
fn timed_plan() -> Vec<u8> {
    let robot = Robot::reference();
    let text = r#"{"via": [[0.1, 0.3, -0.6, 0.4, -0.1, 0.3, -0.6, 0.4],
                          [0.3, 0.5, -0.4, 0.2, -0.3, 0.5, -0.4, 0.2]]}"#;
    let mut plan = tasks::from_json(&robot, text).unwrap().plan;
    let (n, p) = (21, plan.p_tot());
    let s: Vec<f64> = (0..n).map(|k| p * k as f64 / (n - 1) as f64).collect();
    let sd = (0..n)
        .map(|k| if k == 0 || k == n - 1 { 0.0 } else { 1.0 })
        .collect();
    plan.timing = Some(octotwin_core::msg::PathTiming { s, sd });
    plan.validate().unwrap();
    plan.encode()
}

/// A valid payload with `n` random byte edits (replace, insert or delete).
fn mutate(valid: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec((any::<prop::sample::Index>(), any::<u8>(), 0u8..3), 1..8).prop_map(
        move |edits| {
            let mut bytes = valid.clone();
            for (at, byte, kind) in edits {
                if bytes.is_empty() {
                    bytes.push(byte);
                    continue;
                }
                let i = at.index(bytes.len());
                match kind {
                    0 => bytes[i] = byte,
                    1 => bytes.insert(i, byte),
                    _ => {
                        bytes.remove(i);
                    }
                }
            }
            bytes
        },
    )
}

/// Decodes with every decoder; a decoded plan also goes through the robot checks.
fn decode_all(bytes: &[u8]) {
    let _ = JointState::decode(bytes);
    let _ = JointCommand::decode(bytes);
    let _ = Setpoint::decode(bytes);
    let _ = ResetRequest::decode(bytes);
    let _ = RunRecord::decode(bytes);
    let _ = OptimizerStatus::decode(bytes);
    let _ = ControllerStatus::decode(bytes);
    let _ = PlanReply::decode(bytes);
    let _ = ShadowResidual::decode(bytes);
    let _ = ShadowAlarm::decode(bytes);
    if let Ok(p) = Plan::decode(bytes) {
        let _ = p.check_limits(&Robot::reference());
        let _ = p.p_tot();
    }
}

proptest! {
    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        decode_all(&bytes);
    }

    #[test]
    fn mutated_states_and_commands_never_panic(bytes in mutate(state()), cmd in mutate(command())) {
        decode_all(&bytes);
        decode_all(&cmd);
        // A decoded command is always finite: NaN never reaches the drives.
        if let Ok(c) = JointCommand::decode(&cmd) {
            prop_assert!(c.current.iter().all(|i| i.is_finite()));
        }
    }

    #[test]
    fn mutated_timed_plans_never_panic_and_accepted_ones_move_finitely(bytes in mutate(timed_plan())) {
        decode_all(&bytes);
        if let Ok(p) = Plan::decode(&bytes) {
            // What the controller does with an accepted plan: sample it every period.
            let motion = octotwin_core::motion::Motion::new(&p);
            let end = motion.duration();
            prop_assert!(end.is_finite());
            for k in 0..=100 {
                let sample = motion.sample(end * k as f64 / 100.0);
                prop_assert!(sample.q.iter().chain(&sample.qd).chain(&sample.qdd).all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn mutated_plans_never_panic_and_accepted_ones_are_consistent(bytes in mutate(plan())) {
        decode_all(&bytes);
        if let Ok(p) = Plan::decode(&bytes) {
            for (i, tau) in p.segment_times.iter().enumerate() {
                prop_assert!(*tau > 0.0 && *tau >= (p.transition_times[i] + p.transition_times[i + 1]) * (1.0 - 1e-12));
            }
        }
    }
}

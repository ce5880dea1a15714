//! Bad input over the network: garbage sent to every key a component listens on is refused,
//! counted exactly (`rejected` in each component's `info`), and changes nothing — the cell
//! then runs a plan as if nothing had happened. (The decoders themselves are fuzzed in
//! `decoders.rs`.)

use octotwin_testkit as common;

use std::time::{Duration, Instant};

use octotwin_core::msg::{
    ControllerInfo, JointCommand, JointState, Plan, RunOutcome, ShadowInfo, StateFlags, TwinInfo,
    ViewerInfo,
};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, JOINTS, Message, Robot};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

/// Payloads that no component may accept: random bytes behind a wrong schema version, a
/// truncated payload, valid layouts with non-finite numbers, JSON of the wrong shape, a plan
/// with a negative time and one outside the robot's joint range.
fn garbage(n: usize) -> Vec<Vec<u8>> {
    let mut seed = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        // xorshift64*: a fixed, dependency-free sequence.
        seed ^= seed >> 12;
        seed ^= seed << 25;
        seed ^= seed >> 27;
        seed.wrapping_mul(0x2545_F491_4F6C_DD1D)
    };
    let nan_command = JointCommand {
        schema: JointCommand::VERSION,
        step: 0,
        current: [f64::NAN; JOINTS],
        enable: true,
    }
    .encode();
    let nan_state = JointState {
        schema: JointState::VERSION,
        step: 0,
        sim_time: 0.0,
        q: [f64::INFINITY; JOINTS],
        qd: [0.0; JOINTS],
        current: [0.0; JOINTS],
        torque: [0.0; JOINTS],
        flags: StateFlags(0),
    }
    .encode();
    let mut plan = tasks::build(&Robot::reference(), TaskKind::PegInHole, 1)
        .unwrap()
        .plan;
    plan.segment_times[0] = -1.0;
    let bad_plan = serde_json::to_vec(&plan).unwrap();
    plan.segment_times[0] = 3.0;
    plan.via[1][1] = 2.5; // shoulder beyond ±100°: valid message, outside the robot's range
    let unreachable = serde_json::to_vec(&plan).unwrap();
    let mut fixed = vec![
        vec![0xff],
        unreachable,
        nan_command.clone(),
        nan_command[..nan_command.len() / 2].to_vec(),
        nan_state,
        bad_plan,
        br#"{"schema": 3, "run_id": "seven"}"#.to_vec(),
        b"null".to_vec(),
    ];
    while fixed.len() < n {
        let len = (next() % 300) as usize;
        let mut bytes: Vec<u8> = (0..len).map(|_| next() as u8).collect();
        bytes.insert(0, JointState::VERSION as u8 + 1 + (next() % 100) as u8);
        fixed.push(bytes);
    }
    fixed.truncate(n);
    fixed
}

fn rejected(cell: &common::TestCell, component: Component) -> u64 {
    match component {
        Component::Twin => common::info::<TwinInfo>(cell, component).stats.rejected,
        Component::Controller => common::info::<ControllerInfo>(cell, component).rejected,
        Component::Viewer => common::info::<ViewerInfo>(cell, component).stats.rejected,
        Component::Shadow => common::info::<ShadowInfo>(cell, component).rejected,
        other => panic!("{other:?} has no info"),
    }
}

#[test]
fn every_component_counts_garbage_and_keeps_working() {
    let cell = common::start(
        "bad-input",
        &[
            ("octotwin-twin", vec![]),
            ("octotwin-controller", vec![]),
            (
                "octotwin-viewer",
                vec!["--save".into(), "bad-input.rrd".into()],
            ),
            ("octotwin-twin", vec!["--shadow".into()]),
        ],
    );
    let client = cell.client();
    for c in [
        Component::Twin,
        Component::Controller,
        Component::Viewer,
        Component::Shadow,
    ] {
        client.wait_for(c, Duration::from_secs(20)).unwrap();
    }
    let payloads = garbage(100);
    let n = payloads.len() as u64;
    let keys = &cell.keys;
    let put = |key: String| {
        for p in &payloads {
            cell.session
                .put(&key, p.clone())
                .congestion_control(CongestionControl::Block)
                .wait()
                .unwrap();
        }
    };
    // A query with a bad payload is answered with an error (the reason), never a value.
    let query = |key: String| {
        for p in &payloads {
            let replies = cell.session.get(&key).payload(p.clone()).wait().unwrap();
            let reply = replies.recv().expect("an answer to a bad query");
            assert!(reply.result().is_err(), "{key} accepted garbage");
        }
    };
    put(keys.command()); // twin and shadow
    query(keys.twin_reset()); // twin
    put(keys.plan()); // controller
    query(keys.plan()); // controller
    put(keys.twin_state()); // controller and shadow
    put(keys.twin_states()); // viewer
    put(keys.setpoints()); // viewer
    put(keys.active_plan()); // viewer and shadow
    put(keys.run_record(1)); // viewer
    put(keys.optimizer_status()); // viewer
    put(keys.shadow_residual()); // viewer
    put(keys.shadow_alarm()); // viewer
    let expected = [
        (Component::Twin, 2 * n),
        (Component::Controller, 3 * n),
        (Component::Viewer, 7 * n),
        (Component::Shadow, 3 * n),
    ];
    let deadline = Instant::now() + Duration::from_secs(10);
    for (component, want) in expected {
        loop {
            let got = rejected(&cell, component);
            if got == want {
                break;
            }
            assert!(
                Instant::now() < deadline && got < want,
                "{} counted {got} rejections, expected {want}",
                component.name()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    // Nothing moved, and the cell still works.
    let steps = common::twin_stats(&cell.session, keys).steps;
    assert_eq!(steps, 0, "garbage moved the twin");
    let mut plan: Plan = tasks::build(&Robot::reference(), TaskKind::PegInHole, 3)
        .unwrap()
        .plan;
    plan.run_id = 3;
    let record = client.run(&plan).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed);
}

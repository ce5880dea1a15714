//! A shadowed exercise of the plant twin: a computed-torque loop swings every joint through
//! a sinusoid (±0.4 rad about a pose away from the stretched arm, 2–4 rad/s) while the
//! shadow follows the states in process. The shadow's tests and `octotwin-twin bench`
//! (detection latency, time per period) run on it.

use octotwin_core::Message;
use octotwin_core::msg::{JointCommand, JointState, ResetRequest, ShadowAlarm};
use octotwin_core::robot::{JOINTS, JointVec, Robot};

use super::{Shadow, ShadowConfig};
use crate::fault::Fault;
use crate::sim::{Sim, SimConfig};
use octotwin_core::dynamics::RobotModel;

/// What the shadow made of an exercise.
#[derive(Clone, Debug, Default)]
pub struct Exercised {
    /// Alarms raised.
    pub alarms: Vec<ShadowAlarm>,
    /// Onset of the first fault, simulated s.
    pub onset: Option<f64>,
    /// Largest |residual| / threshold of the momentum observer over the run.
    pub worst_fast: f64,
    /// Likewise for the slow observer.
    pub worst_slow: f64,
    /// Likewise for the position prediction.
    pub worst_position: f64,
}

/// Runs the exercise for `seconds` with `faults` striking at their times, sensor noise with
/// seed `noise` (none: noise off).
pub fn exercise(robot: &Robot, faults: &[Fault], noise: Option<u64>, seconds: f64) -> Exercised {
    let config = SimConfig {
        noise_seed: noise,
        ..SimConfig::default()
    };
    let Ok(sim) = Sim::new(robot, &config) else {
        return Exercised::default();
    };
    let mut sim = sim.with_faults(faults);
    let _ = sim.reset(&ResetRequest {
        schema: ResetRequest::VERSION,
        q: Some([0.0; JOINTS]),
        payload: Some([0.0; 2]),
    });
    let Ok(mut shadow) = Shadow::new(robot, ShadowConfig::default(), config.period) else {
        return Exercised::default();
    };
    let model = RobotModel::new(robot);
    let mut seen = Exercised::default();
    let start = sim.step();
    let mut command: Option<JointCommand> = None;
    for _ in 0..(seconds / config.period) as u64 {
        let state = sim.state();
        let out = shadow.step(&state, command.as_ref());
        seen.alarms.extend(out.alarms);
        if let Some(r) = out.residual {
            for j in 0..JOINTS {
                let ratio = |v: f64, th: f64| v.abs() / th;
                seen.worst_fast = seen
                    .worst_fast
                    .max(ratio(r.external_torque[j], shadow.torque_threshold(j)));
                seen.worst_slow = seen.worst_slow.max(ratio(
                    shadow.slow_residual()[j],
                    shadow.friction_threshold(j),
                ));
                seen.worst_position = seen
                    .worst_position
                    .max(ratio(r.q[j], shadow.thresholds().position[j]));
            }
        }
        let t = (state.step - start) as f64 * config.period;
        let cmd = computed_torque(robot, &model, &state, t);
        sim.command(&cmd);
        sim.advance();
        command = Some(cmd);
    }
    seen.onset = sim.faults().first().and_then(|f| f.onset);
    seen
}

/// Computed torque (inverse dynamics of the desired motion, model friction, PD at
/// ω = 30 rad/s scaled by each joint's inertia) on the sinusoid of time `t`.
fn computed_torque(robot: &Robot, model: &RobotModel, s: &JointState, t: f64) -> JointCommand {
    let centre = [0.3, 0.5, 0.8, -0.4, -0.3, 0.5, 0.8, -0.4];
    let w: JointVec = std::array::from_fn(|j| 2.0 + 0.3 * j as f64);
    // Ramp the swing in over 0.3 s from rest at q = 0.
    let ramp = (t / 0.3).min(1.0);
    let q: JointVec = std::array::from_fn(|j| (centre[j] + 0.4 * (w[j] * t).sin()) * ramp);
    let v: JointVec = std::array::from_fn(|j| 0.4 * w[j] * (w[j] * t).cos() * ramp);
    let a: JointVec = std::array::from_fn(|j| -0.4 * w[j] * w[j] * (w[j] * t).sin() * ramp);
    let terms = model.terms(&q, &v, &a, [0.0; 2]);
    let current = std::array::from_fn(|j| {
        let m = terms.mass_matrix[(j, j)];
        let d = &robot.drives[j];
        let friction = d.coulomb * v[j].signum() + d.viscous * v[j];
        let pd = m * 900.0 * (q[j] - s.q[j]) + m * 60.0 * (v[j] - s.qd[j]);
        (terms.inverse_dynamics[j] + friction + pd) / d.torque_per_amp()
    });
    JointCommand {
        schema: JointCommand::VERSION,
        step: s.step,
        current,
        enable: true,
    }
}

/// Detection latency of the shadow over 24 collisions (every joint, three onsets in the
/// swing, a torque step of 20 % of the joint's peak torque, sensor noise on):
/// median, 90th percentile and maximum delay from onset to alarm (ms), and how many were
/// missed or alarmed with another class or joint within 100 ms.
pub fn detection_latency(robot: &Robot) -> octotwin_core::bench::DetectionBench {
    let mut delays = Vec::new();
    let mut per_joint = vec![Vec::new(); JOINTS];
    let (mut missed, mut wrong) = (0, Vec::new());
    for j in 0..JOINTS {
        for (i, at) in [0.6, 0.9, 1.2].into_iter().enumerate() {
            let fault = Fault {
                kind: crate::fault::FaultKind::Torque,
                target: j,
                at,
                value: 0.2 * robot.drives[j].peak_torque(),
            };
            let seen = exercise(
                robot,
                &[fault],
                Some(10 * j as u64 + i as u64 + 1),
                at + 0.2,
            );
            let onset = seen.onset.unwrap_or(at);
            match seen.alarms.first() {
                Some(a) if a.sim_time < onset => {
                    wrong.push(format!("{} before the onset", a.class.name()))
                }
                Some(a) if a.sim_time - onset > 0.1 => missed += 1,
                Some(a) if a.class == octotwin_core::msg::AlarmClass::Collision && a.joint == j => {
                    delays.push((a.sim_time - onset) * 1e3);
                    per_joint[j].push(((a.sim_time - onset) * 1e3).round());
                }
                Some(a) => wrong.push(format!(
                    "{} on joint {} for joint {j}",
                    a.class.name(),
                    a.joint
                )),
                None => missed += 1,
            }
        }
    }
    delays.sort_by(f64::total_cmp);
    let at = |p: f64| {
        delays
            .get(((delays.len() as f64 - 1.0) * p).round() as usize)
            .copied()
    };
    octotwin_core::bench::DetectionBench {
        collisions: 3 * JOINTS,
        detected: delays.len(),
        missed,
        wrong: wrong.len(),
        delay_p50_ms: at(0.5),
        delay_p90_ms: at(0.9),
        delay_max_ms: at(1.0),
        wrong_alarms: wrong,
        delays_ms_per_joint: per_joint,
    }
}

/// One period of the shadow twin (prediction, momentum observer, checks) following the
/// plant twin holding `q` against gravity: 1000 recorded periods, replayed in a loop (for
/// `octotwin-twin bench`).
pub fn shadow_step(robot: &Robot, q: JointVec) -> Box<dyn FnMut()> {
    let config = SimConfig::default();
    let Ok(mut shadow) = Shadow::new(robot, ShadowConfig::default(), config.period) else {
        return Box::new(|| {});
    };
    let Ok(mut sim) = Sim::new(robot, &config) else {
        return Box::new(|| {});
    };
    let _ = sim.reset(&ResetRequest {
        schema: ResetRequest::VERSION,
        q: Some(q),
        payload: None,
    });
    let gravity = RobotModel::new(robot).terms(&q, &[0.0; JOINTS], &[0.0; JOINTS], [0.0; 2]);
    let current = std::array::from_fn(|j| gravity.gravity[j] / robot.drives[j].torque_per_amp());
    let mut recorded = Vec::new();
    let mut command: Option<JointCommand> = None;
    for _ in 0..1000 {
        let state = sim.state();
        let cmd = JointCommand {
            schema: JointCommand::VERSION,
            step: state.step,
            current,
            enable: true,
        };
        recorded.push((state, command.replace(cmd.clone())));
        sim.command(&cmd);
        sim.advance();
    }
    let mut i = 0;
    Box::new(move || {
        if i == recorded.len() {
            shadow.restart();
            i = 0;
        }
        let (state, command) = &recorded[i];
        std::hint::black_box(shadow.step(state, command.as_ref()));
        i += 1;
    })
}

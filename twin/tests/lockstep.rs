//! The real `octotwin-twin` binary over real Zenoh sessions on loopback, driven by a small
//! test controller: holding a pose against gravity, determinism, bad input, queryables.

#![allow(clippy::needless_range_loop)] // joint loops index several 8-vectors at once

use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::TestCell;
use octotwin_core::dynamics::RobotModel;
use octotwin_core::msg::{
    ComponentInfo, JointCommand, JointState, ResetReply, ResetRequest, StateFlags, TwinInfo,
};
use octotwin_core::{Component, JOINTS, JointVec, Message, Robot};
use zenoh::Wait;

use octotwin_testkit as common;

const TIMEOUT: Duration = Duration::from_secs(10);

/// Starts the twin binary on its own loopback port and a test session connected to it.
fn start(cell: &str, extra: &[&str]) -> TestCell {
    let args = extra.iter().map(|a| a.to_string()).collect();
    common::start(cell, &[("octotwin-twin", args)])
}

/// The twin's queries and a scripted controller, on a test cell.
trait TwinClient {
    fn query<T: Message>(&self, key: &str, payload: Option<Vec<u8>>) -> Result<T, String>;
    fn reset(&self, q: JointVec, payload: [f64; 2]) -> Result<ResetReply, String>;
    fn hold(&self, target: JointVec, payload: [f64; 2], from: u64, steps: u64) -> Vec<Vec<u8>>;
}

impl TwinClient for TestCell {
    fn query<T: Message>(&self, key: &str, payload: Option<Vec<u8>>) -> Result<T, String> {
        // The twin may still be starting: retry until it answers.
        for _ in 0..50 {
            let mut get = self.session.get(key).timeout(Duration::from_secs(2));
            if let Some(p) = &payload {
                get = get.payload(p.clone());
            }
            let replies = get.wait().unwrap();
            if let Ok(reply) = replies.recv() {
                return match reply.result() {
                    Ok(sample) => Ok(T::decode(&sample.payload().to_bytes()).unwrap()),
                    Err(err) => {
                        Err(String::from_utf8_lossy(&err.payload().to_bytes()).into_owned())
                    }
                };
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!("no reply on {key}");
    }

    fn reset(&self, q: JointVec, payload: [f64; 2]) -> Result<ResetReply, String> {
        let req = ResetRequest {
            schema: ResetRequest::VERSION,
            q: Some(q),
            payload: Some(payload),
        };
        self.query(&self.keys.twin_reset(), Some(req.encode()))
    }

    /// Runs a PD + gravity-feed-forward holding controller for `steps` periods from the
    /// state numbered `from`; returns the raw state payloads, one per step.
    fn hold(&self, target: JointVec, payload: [f64; 2], from: u64, steps: u64) -> Vec<Vec<u8>> {
        let robot = Robot::reference();
        let model = RobotModel::new(&robot);
        let zero = [0.0; JOINTS];
        let gravity = model.terms(&target, &zero, &zero, payload);
        let (tx, rx) = mpsc::channel();
        let _sub = self
            .session
            .declare_subscriber(self.keys.twin_state())
            .callback(move |s| {
                let _ = tx.send(s.payload().to_bytes().into_owned());
            })
            .wait()
            .unwrap();
        let publisher = self
            .session
            .declare_publisher(self.keys.command())
            .wait()
            .unwrap();
        let mut record = Vec::new();
        while record.len() < steps as usize {
            let bytes = rx.recv_timeout(TIMEOUT).expect("state stream stalled");
            let state = JointState::decode(&bytes).unwrap();
            if state.step < from + record.len() as u64 {
                continue; // a republished or pre-reset state
            }
            let current = std::array::from_fn(|j| {
                let d = &robot.drives[j];
                let inertia = gravity.mass_matrix[(j, j)];
                let w = std::f64::consts::TAU * 5.0; // 5 Hz, critically damped
                let torque = gravity.gravity[j] + inertia * w * w * (target[j] - state.q[j])
                    - 2.0 * inertia * w * state.qd[j];
                torque / d.torque_per_amp()
            });
            let cmd = JointCommand {
                schema: JointCommand::VERSION,
                step: state.step,
                current,
                enable: true,
            };
            publisher.put(cmd.encode()).wait().unwrap();
            record.push(bytes);
        }
        record
    }
}

const POSE: JointVec = [0.3, -0.5, 0.8, 0.2, -0.4, 0.6, -0.9, -0.3];

#[test]
fn lockstep_holds_a_pose_against_gravity() {
    let cell = start("lockstep-hold", &[]);
    let payload = [1.5, 0.5];
    let reply = cell.reset(POSE, payload).unwrap();
    assert_eq!(reply.q, POSE);
    let record = cell.hold(POSE, payload, reply.step, 1500);
    let states: Vec<JointState> = record
        .iter()
        .map(|b| JointState::decode(b).unwrap())
        .collect();
    for (i, s) in states.iter().enumerate() {
        assert_eq!(s.step, reply.step + i as u64, "lockstep skipped a step");
        assert!(s.flags.contains(StateFlags::ENABLED) || i == 0);
        for j in 0..JOINTS {
            assert!(
                (s.q[j] - POSE[j]).abs() < 2e-3,
                "step {i} joint {j} sagged to {}",
                s.q[j]
            );
        }
    }
    let last = states.last().unwrap();
    for j in 0..JOINTS {
        assert!(
            (last.q[j] - POSE[j]).abs() < 2e-4,
            "joint {j} ends at {}",
            last.q[j]
        );
        assert!(
            last.qd[j].abs() < 0.05,
            "joint {j} still moving: {}",
            last.qd[j]
        );
    }
    // Gravity is carried by the motors: the shoulders draw a clear holding current.
    assert!(
        last.current[1].abs() > 0.5 && last.current[5].abs() > 0.5,
        "{:?}",
        last.current
    );
    assert!((last.sim_time - last.step as f64 * 1e-3).abs() < 1e-9);
}

#[test]
fn lockstep_is_deterministic_across_processes() {
    let run = || {
        let cell = start("lockstep-determinism", &["--noise-seed", "42"]);
        let reply = cell.reset(POSE, [1.0, 1.0]).unwrap();
        cell.hold(POSE, [1.0, 1.0], reply.step, 400)
    };
    let (a, b) = (run(), run());
    assert_eq!(a.len(), 400);
    assert!(a == b, "two lockstep runs gave different state bytes");
}

#[test]
fn bad_input_is_counted_and_refused_without_harm() {
    let cell = start("lockstep-bad-input", &[]);
    let info: ComponentInfo = cell.query(&cell.keys.info(Component::Twin), None).unwrap();
    assert_eq!(info.joints.len(), JOINTS);
    let publisher = cell
        .session
        .declare_publisher(cell.keys.command())
        .wait()
        .unwrap();
    let mut nan = JointCommand {
        schema: JointCommand::VERSION,
        step: 0,
        current: [0.0; JOINTS],
        enable: true,
    };
    nan.current[3] = f64::NAN;
    let wrong_schema = JointCommand {
        schema: 99,
        ..nan.clone()
    };
    for payload in [
        vec![],
        vec![0xff; 3],
        nan.encode(),
        wrong_schema.encode(),
        b"{}".to_vec(),
    ] {
        publisher.put(payload).wait().unwrap();
    }
    // An out-of-range reset is answered with a reason and changes nothing.
    let mut far = POSE;
    far[2] = 3.0;
    let err = cell.reset(far, [0.0; 2]).unwrap_err();
    assert!(err.contains("outside"), "{err}");
    let garbage: Result<ResetReply, String> =
        cell.query(&cell.keys.twin_reset(), Some(b"[1,2".to_vec()));
    assert!(garbage.is_err());
    std::thread::sleep(Duration::from_millis(300));
    let info: ComponentInfo = cell.query(&cell.keys.info(Component::Twin), None).unwrap();
    let twin: TwinInfo = info.config_as().unwrap();
    assert_eq!(twin.stats.rejected, 6, "{:?}", twin.stats);
    assert_eq!(twin.step, 0, "a rejected message moved the twin: {twin:?}");
}

/// Name, scheduling policy and real-time priority of every thread of process `pid`, from
/// `/proc/PID/task/*/stat` (the parenthesised name; fields 41 and 40, counted after it).
fn thread_policies(pid: u32) -> Vec<(String, u32, u32)> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).unwrap();
    tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("stat")).ok())
        .map(|stat| {
            let name = &stat[stat.find('(').unwrap() + 1..stat.rfind(')').unwrap()];
            let after = &stat[stat.rfind(')').unwrap() + 2..];
            let fields: Vec<&str> = after.split_whitespace().collect();
            // `after` starts at field 3 (state): field n is fields[n - 3].
            (
                name.to_string(),
                fields[41 - 3].parse().unwrap(),
                fields[40 - 3].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn rt_priority_puts_the_loop_and_every_zenoh_thread_of_the_twin_under_sched_fifo() {
    let allowed = std::thread::spawn(|| octotwin_core::realtime::set_realtime_priority(10))
        .join()
        .unwrap();
    if let Err(e) = allowed {
        eprintln!("SKIPPED the SCHED_FIFO test: not permitted here ({e})");
        return;
    }
    let mut cell = start(
        "lockstep-fifo",
        &["--rt-priority", "10", "--zenoh-priority", "9"],
    );
    // Once the twin answers, its session (and Zenoh's threads) exist.
    let _: ComponentInfo = cell.query(&cell.keys.info(Component::Twin), None).unwrap();
    let twin = cell.local.child("octotwin-twin").expect("the twin runs");
    let policies = thread_policies(twin.id());
    assert!(policies.len() > 2, "{policies:?}");
    // SCHED_FIFO = 1 at priority 10 on the loop (the main thread) and at 9 (`--zenoh-priority
    // 9`) on every thread of Zenoh's, so the loop preempts them; the logging thread stays
    // under SCHED_OTHER = 0 so that logging never competes with either.
    let logger = octotwin_core::session::LOGGING_THREAD;
    assert!(
        policies
            .iter()
            .all(|(name, policy, priority)| match name.as_str() {
                n if n == logger => (*policy, *priority) == (0, 0),
                "octotwin-twin" => (*policy, *priority) == (1, 10),
                _ => (*policy, *priority) == (1, 9),
            }),
        "{policies:?}"
    );
    assert_eq!(
        policies
            .iter()
            .filter(|(n, ..)| n == "octotwin-twin")
            .count(),
        1,
        "{policies:?}"
    );
    assert_eq!(policies.iter().filter(|(n, ..)| n == logger).count(), 1);
}

/// A lockstep twin waiting for command k republishes state k every `republish` (20 ms)
/// counted from its last publication, even while stale commands (for another step) keep
/// arriving faster than that (every 2 ms here): they must not hold the republication off
/// (before that was fixed, each stale command restarted the 20 ms wait and no state came).
#[test]
fn stale_commands_do_not_hold_off_the_republication() {
    let cell = start("twin-stale-flood", &[]);
    let _: ComponentInfo = cell.query(&cell.keys.info(Component::Twin), None).unwrap();
    let (tx, rx) = mpsc::channel();
    let _sub = cell
        .session
        .declare_subscriber(cell.keys.twin_state())
        .callback(move |s| {
            let _ = tx.send(JointState::decode(&s.payload().to_bytes()).map(|s| s.step));
        })
        .wait()
        .unwrap();
    let publisher = cell
        .session
        .declare_publisher(cell.keys.command())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .unwrap();
    let stale = JointCommand {
        schema: JointCommand::VERSION,
        step: 1_000_000,
        current: [0.0; JOINTS],
        enable: false,
    }
    .encode();
    let flood = Duration::from_millis(600);
    let started = Instant::now();
    let (mut sent, mut last, mut longest_gap) = (0u64, Instant::now(), Duration::ZERO);
    while started.elapsed() < flood {
        publisher.put(stale.clone()).wait().unwrap();
        sent += 1;
        longest_gap = longest_gap.max(last.elapsed());
        last = Instant::now();
        std::thread::sleep(Duration::from_millis(2));
    }
    let states: Vec<u64> = rx.try_iter().map(|s| s.unwrap()).collect();
    let info: ComponentInfo = cell.query(&cell.keys.info(Component::Twin), None).unwrap();
    let twin: TwinInfo = info.config_as().unwrap();
    println!(
        "{} states during the flood of {sent} stale commands (longest gap {longest_gap:?}), \
         {:?}",
        states.len(),
        twin.stats
    );
    assert!(
        states.iter().all(|&k| k == 0),
        "the twin stepped: {states:?}"
    );
    // Every stale command arrived and was counted (the info query came after them).
    assert_eq!(twin.stats.stale_commands, sent, "{:?}", twin.stats);
    // 600 ms of 20 ms republication: about 30; a loaded host may delay some, never all.
    assert!(
        states.len() >= 10,
        "republication held off: {} states",
        states.len()
    );
}

//! Faults with real processes: a controller killed during a real-time run, a twin killed
//! during a run, and a lossy link in lockstep.

use octotwin_testkit as common;

use std::sync::mpsc;
use std::time::{Duration, Instant};

use octotwin_core::Message;
use octotwin_core::msg::{JointCommand, JointState, RunOutcome, StateFlags};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{JOINTS, Robot};
use zenoh::Wait;

fn plan(kind: TaskKind, run_id: u64) -> octotwin_core::msg::Plan {
    let mut plan = tasks::build(&Robot::reference(), kind, 3).unwrap().plan;
    plan.run_id = run_id;
    plan
}

/// A real-time twin (with `twin_args`) and a controller, up and answering.
fn realtime_cell(name: &str, twin_args: &[&str]) -> common::TestCell {
    let twin = ["--realtime"]
        .iter()
        .chain(twin_args)
        .map(|a| a.to_string());
    let cell = common::start(
        name,
        &[
            ("octotwin-twin", twin.collect()),
            ("octotwin-controller", vec!["--realtime".into()]),
        ],
    );
    for component in [
        octotwin_core::Component::Twin,
        octotwin_core::Component::Controller,
    ] {
        cell.client()
            .wait_for(component, Duration::from_secs(20))
            .unwrap();
    }
    cell
}

#[test]
fn a_killed_controller_makes_the_realtime_twin_stop_and_hold() {
    let _turn = common::realtime_turn();
    // The tests run debug builds, in parallel, on a 2-core machine, where the controller's
    // loop stalls now and then for tens of periods; the test therefore runs the twin with a
    // watchdog of WATCHDOG periods (what the default of 5 does in release: docs/benchmarks.md).
    const WATCHDOG: u64 = 200;
    let mut cell = realtime_cell(
        "fault-controller-killed",
        &["--watchdog", &WATCHDOG.to_string()],
    );
    let (states, _s) = common::state_stream(&cell);
    let (commands_tx, commands) = mpsc::channel();
    let _c = cell
        .session
        .declare_subscriber(cell.keys.command())
        .callback(move |s| {
            let _ = commands_tx.send(JointCommand::decode(&s.payload().to_bytes()).unwrap().step);
        })
        .wait()
        .unwrap();
    // Start a run of 10 s, without waiting for its record: the controller dies in the middle.
    common::submit(&cell, &common::hold_plan(1, 10.0));
    // Wait for the run to enable the drives, let it go on for a while, then kill.
    common::await_enabled(&states);
    std::thread::sleep(Duration::from_millis(500));
    assert!(cell.local.stop("octotwin-controller")); // SIGKILL
    let killed = Instant::now();
    // The controller is dead: drain its commands until 300 ms pass without one (this test's
    // subscriber may lag behind the stream).
    let mut last_command = None;
    while let Ok(step) = commands.recv_timeout(Duration::from_millis(300)) {
        last_command = last_command.max(Some(step));
    }
    let last_command = last_command.expect("the controller was commanding");
    let stop = loop {
        let s = states
            .recv_timeout(Duration::from_secs(2))
            .expect("state stream");
        if s.flags.contains(StateFlags::PROTECTIVE_STOP) {
            break s;
        }
        // Wall time only bounds the wait (this test's subscriber may lag behind the
        // stream on a loaded machine); the criterion is the step count below.
        assert!(
            killed.elapsed() < Duration::from_secs(10),
            "no protective stop"
        );
    };
    // The watchdog's periods after the last command, +1 period of command latency, +1 for
    // the period in which the stop is applied, +10 for commands still in flight to this
    // test's subscriber when it looked.
    assert!(
        stop.step <= last_command + WATCHDOG + 12,
        "stop at step {}, last command {last_command}",
        stop.step
    );
    assert!(stop.flags.contains(StateFlags::WATCHDOG) && stop.flags.contains(StateFlags::BRAKES));
    // The brakes hold: after 50 ms of braking nothing moves any more (stated tolerance:
    // one encoder count), and the stopping distance stays below 0.01 rad.
    let mut after = Vec::new();
    let until = Instant::now() + Duration::from_millis(600);
    while Instant::now() < until {
        if let Ok(s) = states.recv_timeout(Duration::from_millis(100)) {
            after.push(s);
        }
    }
    let settled = after
        .iter()
        .find(|s| s.step >= stop.step + 50)
        .expect("states after the stop");
    let last = after.last().unwrap();
    let robot = Robot::reference();
    for j in 0..JOINTS {
        let count = robot.drives[j].encoder_resolution(robot.electronics.encoder_counts_per_rev);
        assert!(
            (last.q[j] - settled.q[j]).abs() <= count * 1.01,
            "joint {j} drifts under the brakes"
        );
        assert!(
            (last.q[j] - stop.q[j]).abs() < 0.01,
            "joint {j} stopping distance"
        );
    }
}

#[test]
fn a_killed_twin_aborts_the_run_with_a_record() {
    let mut cell = common::twin_and_controller("fault-twin-killed");
    let (tx, rx) = mpsc::channel();
    let plan = plan(TaskKind::Repeatability, 2);
    let key = cell.keys.run_record(2);
    let _r = cell
        .session
        .declare_subscriber(&key)
        .callback(move |s| {
            let _ = tx.send((
                Instant::now(),
                octotwin_core::msg::RunRecord::decode(&s.payload().to_bytes()).unwrap(),
            ));
        })
        .wait()
        .unwrap();
    common::submit(&cell, &plan);
    std::thread::sleep(Duration::from_secs(1));
    assert!(cell.local.stop("octotwin-twin")); // SIGKILL
    let killed = Instant::now();
    let (at, record) = rx
        .recv_timeout(Duration::from_secs(10))
        .expect("an aborted record");
    assert_eq!(record.outcome, RunOutcome::Aborted, "{record:?}");
    assert!(!record.usable());
    // Liveliness notices a killed process when its socket closes: well under the 2 s
    // state timeout.
    assert!(
        at - killed < Duration::from_secs(3),
        "aborted after {:?}",
        at - killed
    );
    assert!(
        record.reason.as_deref().unwrap_or("").contains("twin"),
        "{:?}",
        record.reason
    );
    // The aborted run is on disk too.
    assert!(cell.dir.join("runs/run-000002.json").exists());
}

#[test]
fn lockstep_completes_over_a_lossy_link_with_the_same_record() {
    let run = |name: &str, drop: &str| {
        let cell = common::start(
            name,
            &[
                (
                    "octotwin-twin",
                    vec![
                        "--drop-commands".into(),
                        drop.into(),
                        "--drop-seed".into(),
                        "3".into(),
                    ],
                ),
                ("octotwin-controller", vec![]),
            ],
        );
        cell.client()
            .wait_for(
                octotwin_core::Component::Controller,
                Duration::from_secs(20),
            )
            .unwrap();
        let mut record = cell.client().run(&plan(TaskKind::PegInHole, 5)).unwrap();
        record.samples_file = None;
        record
    };
    let clean = run("fault-lossless", "0");
    let lossy = run("fault-lossy", "0.05");
    assert_eq!(lossy.outcome, RunOutcome::Completed);
    // A lost command is answered by a republished state and the same command again, so the
    // deterministic lockstep run is unchanged.
    assert_eq!(clean, lossy);
}

#[test]
fn after_a_watchdog_stop_only_an_explicit_re_enable_restarts_the_drives() {
    let _turn = common::realtime_turn();
    // A real-time twin and a stand-in for a restarted controller (this test's session).
    let cell = common::start(
        "fault-re-enable",
        &[(
            "octotwin-twin",
            vec!["--realtime".into(), "--watchdog".into(), "20".into()],
        )],
    );
    let (states, _s) = common::state_stream(&cell);
    let publisher = cell
        .session
        .declare_publisher(cell.keys.command())
        .wait()
        .unwrap();
    let send = |step: u64, enable: bool| {
        let cmd = JointCommand {
            schema: JointCommand::VERSION,
            step,
            current: [0.3; JOINTS],
            enable,
        };
        publisher.put(cmd.encode()).wait().unwrap();
    };
    // Wait for the newest state satisfying `pred`, answering every state with `enable`.
    let drive = |enable: bool, pred: &dyn Fn(&JointState) -> bool| -> JointState {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            assert!(
                Instant::now() < deadline,
                "the twin never reached the expected state"
            );
            let s = states
                .recv_timeout(Duration::from_secs(2))
                .expect("state stream");
            if pred(&s) {
                return s;
            }
            send(s.step, enable);
        }
    };
    // Enable, then fall silent: the watchdog stops the twin.
    drive(true, &|s| s.flags.contains(StateFlags::ENABLED));
    std::thread::sleep(Duration::from_millis(200));
    let stopped = drive(true, &|s| s.flags.contains(StateFlags::PROTECTIVE_STOP));
    // The "restarted controller" resumes with enable = true: ignored for a while…
    let mut still = stopped.clone();
    for _ in 0..200 {
        still = states.recv_timeout(Duration::from_secs(2)).unwrap();
        send(still.step, true);
    }
    assert!(
        still.flags.contains(StateFlags::PROTECTIVE_STOP)
            && !still.flags.contains(StateFlags::ENABLED)
    );
    // …until it first says enable = false, then enable = true.
    drive(false, &|s| !s.flags.contains(StateFlags::PROTECTIVE_STOP));
    drive(true, &|s| s.flags.contains(StateFlags::ENABLED));
}

#[test]
fn realtime_over_a_lossy_link_counts_the_misses_and_stays_safe() {
    let _turn = common::realtime_turn();
    // 20 % of the commands are lost on the way to a real-time twin: it holds the previous
    // command for those periods, counts them, and the run completes within the limits,
    // without a stop. The watchdog is widened for the debug build (see the killed-controller
    // test above).
    let cell = realtime_cell(
        "fault-rt-lossy",
        &[
            "--watchdog",
            "200",
            "--drop-commands",
            "0.2",
            "--drop-seed",
            "4",
        ],
    );
    let client = cell.client();
    let (states, _s) = common::state_stream(&cell);
    // Holding a pose against gravity: the held commands are what a lost one leaves in place.
    let record = client.run(&common::hold_plan(9, 4.0)).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed, "{record:?}");
    assert!(record.trip.is_none());
    assert!(
        record.worst_velocity_ratio <= 1.0 && record.worst_current_ratio <= 1.0,
        "velocity {:.2}, current {:.2} of the limits",
        record.worst_velocity_ratio,
        record.worst_current_ratio
    );
    let max_error = record.max_error.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    assert!(max_error < 0.01, "tracking error {max_error} rad");
    // The run's last command, drives off, may be lost too: the controller repeats it until the
    // twin reports its drives off, so no watchdog stop follows the run (wait out two watchdogs).
    std::thread::sleep(Duration::from_millis(400));
    assert!(
        states
            .try_iter()
            .all(|s| !s.flags.contains(StateFlags::PROTECTIVE_STOP)),
        "the twin stopped"
    );
    let stats = common::twin_stats(&cell.session, &cell.keys);
    assert_eq!(stats.watchdog_stops, 0, "{stats:?}");
    let (dropped, missed, steps) = (stats.dropped_commands, stats.missed_commands, stats.steps);
    println!(
        "real time, 20 % loss: {steps} periods, {dropped} commands dropped, {missed} periods \
         without a new command, max tracking error {max_error:.2e} rad"
    );
    // About one command per period arrives, a fifth of them is dropped; a drop leaves its
    // period without a new command unless the next command came in the same period.
    assert!(
        dropped as f64 > 0.1 * record.steps as f64,
        "{dropped} drops"
    );
    assert!(
        missed >= dropped / 2,
        "{missed} missed for {dropped} dropped"
    );
}

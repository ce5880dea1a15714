//! The paced real-time twin (`--pace`) with real processes: a controller stalled by a signal
//! stretches simulated time and its run completes, with no period integrated without its
//! command; a controller that is gone is stopped by the wall-clock watchdog.

use octotwin_testkit as common;

use std::sync::mpsc;
use std::time::{Duration, Instant};

use octotwin_core::Component;
use octotwin_core::Message;
use octotwin_core::msg::{JointCommand, RunOutcome, StateFlags};
use zenoh::Wait;

/// A paced real-time twin (`--pace --pace-timeout TIMEOUT`) and a real-time controller.
fn paced_cell(name: &str, timeout: f64) -> common::TestCell {
    let twin = [
        "--realtime",
        "--pace",
        "--pace-timeout",
        &timeout.to_string(),
    ];
    let cell = common::start(
        name,
        &[
            (
                "octotwin-twin",
                twin.iter().map(|a| a.to_string()).collect(),
            ),
            ("octotwin-controller", vec!["--realtime".into()]),
        ],
    );
    for component in [Component::Twin, Component::Controller] {
        cell.client()
            .wait_for(component, Duration::from_secs(20))
            .unwrap();
    }
    cell
}

/// Sends `sig` (e.g. "STOP") to process `pid`.
fn signal(pid: u32, sig: &str) {
    let status = std::process::Command::new("kill")
        .args([format!("-{sig}"), pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill -{sig} {pid}");
}

#[test]
fn a_paced_twin_waits_out_a_stalled_controller_and_the_run_completes() {
    let _turn = common::realtime_turn();
    const STALL: Duration = Duration::from_millis(300);
    // The paced watchdog is far above the stall, with room for a loaded machine.
    let mut cell = paced_cell("paced-stalled", 3.0);
    let pid = cell.local.child("octotwin-controller").unwrap().id();
    let (states, _s) = common::state_stream(&cell);
    let stall = std::thread::spawn(move || {
        common::await_enabled(&states);
        std::thread::sleep(Duration::from_millis(500));
        signal(pid, "STOP");
        std::thread::sleep(STALL);
        signal(pid, "CONT");
    });
    let record = cell.client().run(&common::hold_plan(1, 3.0)).unwrap();
    stall.join().unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    let stats = common::twin_stats(&cell.session, &cell.keys);
    assert_eq!(stats.watchdog_stops, 0);
    // Never a period integrated with a held command: the twin waited for each.
    assert_eq!(stats.missed_commands, 0, "{stats:?}");
    assert!(stats.paced_stalls >= 1, "{stats:?}");
    // The stall stretched simulated time by at least its length, less the period in which
    // it began.
    let stretch = Duration::from_secs_f64(stats.paced_stretch_us / 1e6);
    assert!(stretch >= STALL - Duration::from_millis(2), "{stretch:?}");
    assert!(stats.realtime_factor > 0.0 && stats.realtime_factor < 1.0);
}

#[test]
fn a_paced_twin_stops_when_its_controller_is_gone() {
    let _turn = common::realtime_turn();
    const TIMEOUT: f64 = 1.0;
    let mut cell = paced_cell("paced-gone", TIMEOUT);
    let (states, _s) = common::state_stream(&cell);
    let (commands_tx, commands) = mpsc::channel();
    let _c = cell
        .session
        .declare_subscriber(cell.keys.command())
        .callback(move |s| {
            if let Ok(cmd) = JointCommand::decode(&s.payload().to_bytes()) {
                let _ = commands_tx.send(cmd.step);
            }
        })
        .wait()
        .unwrap();
    common::submit(&cell, &common::hold_plan(2, 10.0));
    common::await_enabled(&states);
    std::thread::sleep(Duration::from_millis(500));
    assert!(cell.local.stop("octotwin-controller")); // SIGKILL
    let killed = Instant::now();
    let stop = loop {
        let s = states
            .recv_timeout(Duration::from_secs(10))
            .expect("state stream");
        if s.flags.contains(StateFlags::PROTECTIVE_STOP) {
            break s;
        }
    };
    let waited = killed.elapsed();
    let mut last_command = None;
    while let Ok(step) = commands.try_recv() {
        last_command = last_command.max(Some(step));
    }
    let last_command = last_command.expect("the controller was commanding");
    // Not a period past the last command: the stop comes in the period after it.
    assert!(
        stop.step <= last_command + 2,
        "stop at step {}, last command {last_command}",
        stop.step
    );
    assert!(stop.flags.contains(StateFlags::WATCHDOG) && stop.flags.contains(StateFlags::BRAKES));
    // It waited on the wall clock, not a few periods (the hard mode's 5 ms): the wait began
    // with the last state the controller answered, which a controller lagging under load
    // may have answered well before it was killed, so only half the timeout is asserted.
    assert!(
        waited >= Duration::from_secs_f64(TIMEOUT / 2.0),
        "{waited:?}"
    );
    let stats = common::twin_stats(&cell.session, &cell.keys);
    assert_eq!(stats.watchdog_stops, 1, "{stats:?}");
    assert_eq!(stats.missed_commands, 0, "{stats:?}");
}

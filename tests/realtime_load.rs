//! Real time on a busy host: a real-time twin and controller (taking their default
//! real-time measures) run B-shape plans back to back while two busy processes load both
//! CPUs. Whatever the load does to the timing, every run either completes within the limits
//! or ends in a latched protective stop with an aborted record; the drives are never enabled
//! again after a stop without an explicit acknowledgement; no record is lost; and the twin's
//! counters account for every period. No wall-clock figure is asserted (the figures are the
//! bench's: `octotwin bench --soak 60 --load 2`).

use octotwin_testkit as common;

use std::sync::mpsc;
use std::time::Duration;

use octotwin_core::msg::{JointState, RunOutcome, StateFlags};
use octotwin_core::process::{ChildGuard, sibling_binary};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Message, Robot};
use zenoh::Wait;

const RUNS: u64 = 4;

#[test]
fn realtime_runs_under_load_complete_or_stop_safely_and_every_period_is_accounted_for() {
    let _load: Vec<ChildGuard> = (0..2)
        .map(|_| {
            ChildGuard(
                std::process::Command::new(sibling_binary("octotwin").unwrap())
                    .arg("load")
                    .spawn()
                    .unwrap(),
            )
        })
        .collect();
    let cell = common::start(
        "realtime-load",
        &[
            ("octotwin-twin", vec!["--realtime".into()]),
            ("octotwin-controller", vec!["--realtime".into()]),
        ],
    );
    for component in [Component::Twin, Component::Controller] {
        cell.client()
            .wait_for(component, Duration::from_secs(30))
            .unwrap();
    }
    let (tx, states) = mpsc::channel();
    let _s = cell
        .session
        .declare_subscriber(cell.keys.twin_state())
        .callback(move |s| {
            let _ = tx.send(JointState::decode(&s.payload().to_bytes()).unwrap().flags);
        })
        .wait()
        .unwrap();

    let mut watchdog_aborts = 0;
    for id in 1..=RUNS {
        let mut plan = tasks::build(&Robot::reference(), TaskKind::BShape, 2)
            .unwrap()
            .plan;
        plan.run_id = id;
        // A lost record would fail here: the client waits for it.
        let record = cell.client().run(&plan).expect("the run's record");
        println!(
            "run {id}: {:?} {:?}, current {:.2}, velocity {:.2} of the limits",
            record.outcome, record.reason, record.worst_current_ratio, record.worst_velocity_ratio
        );
        match record.outcome {
            RunOutcome::Completed => {
                assert!(record.trip.is_none());
                assert!(
                    record.worst_current_ratio <= 1.0 && record.worst_velocity_ratio <= 1.0,
                    "a completed run outside the limits: {record:?}"
                );
            }
            RunOutcome::Aborted => {
                let reason = record.reason.clone().unwrap_or_default();
                assert!(reason.contains("protective stop"), "{reason}");
                assert!(!record.usable());
                watchdog_aborts += 1;
            }
            RunOutcome::Tripped => panic!("a limit tripped under load: {record:?}"),
        }
        let json = cell.dir.join(format!("runs/run-{id:06}.json"));
        assert!(json.exists(), "{} not written", json.display());
    }
    std::thread::sleep(Duration::from_millis(200));

    // The drives are never enabled in the period after a stop: a command that came after the
    // watchdog fired was not applied. (States arrive in order over the one link.)
    let flags: Vec<StateFlags> = states.try_iter().collect();
    assert!(flags.len() > 1000, "{} states", flags.len());
    let stops = flags
        .iter()
        .filter(|f| f.contains(StateFlags::WATCHDOG))
        .count();
    for pair in flags.windows(2) {
        assert!(
            !(pair[0].contains(StateFlags::PROTECTIVE_STOP)
                && pair[1].contains(StateFlags::ENABLED)),
            "drives enabled right after a protective stop: {pair:?}"
        );
    }

    let stats = common::twin_stats(&cell.session, &cell.keys);
    println!("twin under load: {stats:?}");
    assert_eq!(
        stats.fresh_commands + stats.missed_commands + stats.idle_periods,
        stats.steps,
        "periods not accounted for: {stats:?}"
    );
    // Each aborted run is one watchdog stop the twin counted and flagged on the stream.
    assert!(stats.watchdog_stops >= watchdog_aborts, "{stats:?}");
    assert_eq!(stops > 0, stats.watchdog_stops > 0, "{stats:?}");
    assert_eq!(stats.resets, RUNS);
}

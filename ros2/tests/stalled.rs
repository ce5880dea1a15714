//! A lockstep cell (twin, controller) with `octotwin-ros2` and a ROS 2 subscriber that stops
//! reading (`tests/python/stalled_subscriber.py`: it blocks in its first callback, so the
//! bridge's sends to it back up): the cell's run still ends within a liveness timeout, and
//! every twin state the cell published is accounted for in the bridge's info — converted and
//! published (from the callback that received it, so no queue can drop it), or rejected.
//! Not a speed test: the timeout has room for a loaded host; what it catches is a bridge
//! that holds the twin (whose state publisher blocks on congestion) by waiting in a callback
//! or on a stuck ROS subscriber.
//! Says SKIPPED for the stalled subscriber when python3 lacks eclipse-zenoh (the rest runs).

use octotwin_testkit as common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use octotwin_core::msg::{RunOutcome, StateBatch};
use octotwin_core::process::ChildGuard;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Message, Robot};
use octotwin_ros2::node::Ros2Info;
use zenoh::Wait;

/// The run's record must come within this (liveness only: a B-shape run of 13.8 s simulated
/// takes 20–70 s of wall time in a dev build on a busy 2-core host).
const RUN_TIMEOUT: Duration = Duration::from_secs(400);

/// Starts the stalled subscriber against the cell; returns it once its first sample came
/// (it is blocked from then on), or why it cannot run here.
fn stalled_subscriber(cell: &common::TestCell) -> Result<ChildGuard, String> {
    let mut cmd = Command::new("python3");
    cmd.arg("tests/python/stalled_subscriber.py");
    for e in &cell.local.endpoints {
        cmd.args(["-e", e]);
    }
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("python3 does not start ({e})"))?;
    let (stdout, mut stderr) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let child = ChildGuard(child);
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        match rx.recv_timeout(left) {
            Ok(line) if line.contains("stalled") => return Ok(child),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    drop(child);
    let mut err = String::new();
    let _ = std::io::Read::read_to_string(&mut stderr, &mut err);
    Err(format!(
        "the stalled subscriber got no sample ({})",
        err.lines().last().unwrap_or("no output")
    ))
}

/// The bridge's info with the test's count of the twin's states just before it was asked
/// for and just after it came.
fn info_between(cell: &common::TestCell, seen: &AtomicU64) -> (Ros2Info, u64, u64) {
    let before = seen.load(Ordering::SeqCst);
    let info: Ros2Info = common::info(cell, Component::Ros2);
    (info, before, seen.load(Ordering::SeqCst))
}

/// The states the bridge has accounted for: converted or rejected.
fn accounted(info: &Ros2Info) -> u64 {
    info.states + info.rejected
}

#[test]
fn a_stalled_ros_subscriber_does_not_hold_a_lockstep_cell_and_every_state_is_accounted_for() {
    let cell = common::start(
        "ros2stall",
        &[
            ("octotwin-twin", vec![]),
            ("octotwin-controller", vec![]),
            ("octotwin-ros2", vec![]),
        ],
    );
    let client = cell.client();
    for c in [Component::Twin, Component::Controller, Component::Ros2] {
        client
            .wait_for(c, Duration::from_secs(30))
            .expect("component up");
    }
    let seen = Arc::new(AtomicU64::new(0));
    let (records, _records) = common::record_runs(&cell);
    // The bridge publishes from the twin's state batches: the test counts their states (each
    // state the twin publishes is in one batch, republications included).
    let _states = {
        let seen = seen.clone();
        cell.session
            .declare_subscriber(cell.keys.twin_states())
            .callback(move |s| {
                let batch = StateBatch::decode(&s.payload().to_bytes()).expect("a state batch");
                seen.fetch_add(batch.states.len() as u64, Ordering::SeqCst);
            })
            .wait()
            .expect("state batch subscriber")
    };
    // The bridge counted states before the test's subscriber was declared: from here on.
    let (start, start_before, start_after) = info_between(&cell, &seen);
    let _stalled = match stalled_subscriber(&cell) {
        Ok(child) => Some(child),
        Err(why) => {
            println!("SKIPPED (stalled subscriber): {why}; the run goes on without it");
            None
        }
    };
    let mut plan = tasks::build(&Robot::reference(), TaskKind::BShape, 2)
        .expect("the B-shape task")
        .plan;
    plan.run_id = 4242;
    octotwin_core::client::block_on(client.send(&plan))
        .expect("the controller answers")
        .expect("the plan accepted");
    let started = Instant::now();
    let record = loop {
        if let Some(r) = records.lock().unwrap().iter().find(|r| r.run_id == 4242) {
            break r.clone();
        }
        assert!(
            started.elapsed() < RUN_TIMEOUT,
            "no record within {RUN_TIMEOUT:?}: the bridge holds the cell"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    // The bridge has received what the twin published by the time its info comes (the states
    // queue before the query is served); the test may see a state in flight one late.
    let deadline = Instant::now() + Duration::from_secs(60);
    let (info, before, after) = loop {
        let (info, before, after) = info_between(&cell, &seen);
        if accounted(&info) - accounted(&start) + start_after >= before || Instant::now() > deadline
        {
            break (info, before, after);
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    println!(
        "run of {:.1} s simulated in {:.1} s of wall time; bridge: {} states, {} dropped, \
         {} rejected, {} joint_states",
        record.achieved_p_tot,
        started.elapsed().as_secs_f64(),
        info.states,
        info.states_dropped,
        info.rejected,
        info.joint_states
    );
    assert!(
        record.steps <= info.states,
        "{} periods in the run, {info:?}",
        record.steps
    );
    // Every state the twin published meanwhile is accounted for, and none twice: the
    // bridge's count since the start against the test's, each bounded by the counts
    // before and after the info queries (and one state in flight either way).
    let by_bridge = accounted(&info) - accounted(&start);
    let (least, most) = (before - start_after, after - start_before);
    assert!(
        (least.saturating_sub(1)..=most + 1).contains(&by_bridge),
        "the bridge accounts for {by_bridge} states, the test saw {least}–{most}"
    );
    assert_eq!(
        info.joint_states, info.states,
        "every state converted is published"
    );
}

//! Twin + controller as real processes over Zenoh: plans run end to end, records agree with
//! their samples, bad plans are refused with the robot kept still, too-fast plans trip the
//! limit monitor, and lockstep runs repeat exactly.

use octotwin_testkit as common;

use std::process::Command;

use octotwin_core::client::SubmitError;
use octotwin_core::kinematics::arm_q;
use octotwin_core::msg::{
    Constraint, LimitKind, PathTiming, Plan, PlanReply, RunOutcome, RunRecord,
};
use octotwin_core::process::sibling_binary;
use octotwin_core::tasks::{self, SAFE_SPEED, TaskKind};
use octotwin_core::{Arm, Component, JOINTS, Message, Robot};
use zenoh::Wait;

fn task_plan(kind: TaskKind, run_id: u64) -> Plan {
    let mut plan = tasks::build(&Robot::reference(), kind, 2).unwrap().plan;
    plan.run_id = run_id;
    plan
}

/// The samples CSV as rows of numbers, with its header.
fn read_csv(path: &str) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    (header, rows)
}

#[test]
fn plan_runs_end_to_end_and_its_record_matches_the_samples() {
    let cell = common::twin_and_controller("ctl-end-to-end");
    let plan = task_plan(TaskKind::BShape, 11);
    let record = cell.client().run(&plan).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    assert!((record.planned_p_tot - plan.p_tot()).abs() < 1e-9);
    assert!(record.achieved_p_tot >= record.planned_p_tot);
    assert_eq!(record.transitions.len(), plan.via.len());
    assert_eq!(record.segments.len(), plan.via.len() - 1);
    // The safe plan cruises at 30 % of S_limit, tracked closely.
    assert!(
        record.worst_velocity_ratio < SAFE_SPEED * 1.1,
        "{}",
        record.worst_velocity_ratio
    );
    assert!(record.worst_current_ratio < 1.0);
    assert!(
        record.max_error.iter().all(|e| *e < 5e-3),
        "{:?}",
        record.max_error
    );
    // Forward kinematics of the measured joints: every stroke within 1 mm of its line at
    // the safe timing, every corner (an exact stop) reached within 1 mm.
    let accuracy = record.tcp_accuracy.as_ref().expect("a Cartesian task");
    assert_eq!((accuracy.strokes.len(), accuracy.corners.len()), (9, 8));
    assert!(accuracy.worst_stroke() <= 1e-3, "{accuracy:?}");
    assert!(accuracy.worst_corner() <= 1e-3, "{accuracy:?}");
    assert!(record.tcp_path_error.unwrap().iter().all(|e| *e <= 1e-3));

    // The record on disk is the one published.
    let on_disk = std::fs::read(cell.dir.join("runs/run-000011.json")).unwrap();
    assert_eq!(RunRecord::decode(&on_disk).unwrap(), record);

    // Peaks recomputed from the CSV samples equal the record's.
    let samples = cell.dir.join(record.samples_file.as_ref().unwrap());
    let (header, rows) = read_csv(samples.to_str().unwrap());
    assert_eq!(rows.len() as u64, record.steps);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (t, i1, v1) = (col("t"), col("current1"), col("qd1"));
    let mut via_time = plan.transition_times[0];
    for (i, stats) in record.transitions.iter().enumerate() {
        if i > 0 {
            via_time += plan.segment_times[i - 1];
        }
        let half = plan.transition_times[i];
        for j in 0..JOINTS {
            let peak = rows
                .iter()
                .filter(|r| (r[t] - via_time).abs() <= half)
                .map(|r| r[i1 + j].abs())
                .fold(0.0, f64::max);
            assert_eq!(peak, stats.peak_current[j], "transition {i} joint {j}");
        }
    }
    let first_segment_end = plan.transition_times[0] + plan.segment_times[0];
    let peak_v = rows
        .iter()
        .filter(|r| r[t] >= plan.transition_times[0] && r[t] < first_segment_end)
        .map(|r| r[v1 + 1].abs())
        .fold(0.0, f64::max);
    assert_eq!(peak_v, record.segments[0].peak_velocity[1]);
}

#[test]
fn the_peg_reaches_the_bottom_of_the_hole_and_rests_there() {
    let cell = common::twin_and_controller("ctl-peg-depth");
    let plan = task_plan(TaskKind::PegInHole, 12);
    let record = cell.client().run(&plan).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    // The peg's depth from forward kinematics of the measured joints in the samples file.
    let samples = cell.dir.join(record.samples_file.as_ref().unwrap());
    let (header, rows) = read_csv(samples.to_str().unwrap());
    let q1 = header.iter().position(|h| h == "q1").unwrap();
    let robot = Robot::reference();
    for arm in Arm::BOTH {
        let height: Vec<f64> = rows
            .iter()
            .map(|r| {
                let q: [f64; JOINTS] = std::array::from_fn(|j| r[q1 + j]);
                robot.arm(arm).pose(&arm_q(&q, arm)).tcp.translation.z
            })
            .collect();
        let lowest = height.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(
            (lowest - tasks::PEG_BOTTOM).abs() <= 5e-4,
            "{arm:?}: lowest {lowest}"
        );
        // It stays within 0.5 mm of the bottom for the task's dwell.
        let at_bottom = height
            .iter()
            .filter(|z| (**z - tasks::PEG_BOTTOM).abs() <= 5e-4)
            .count();
        assert!(
            at_bottom as f64 * octotwin_core::CONTROL_PERIOD >= tasks::PEG_DWELL,
            "{arm:?}: {at_bottom} periods at the bottom"
        );
        let acc = record.tcp_accuracy.as_ref().unwrap();
        assert!((acc.lowest[arm.index()] - lowest).abs() < 1e-12);
    }
    // Inside the hole the TCP never exceeds the task's speed limit.
    for c in &plan.constraints {
        if let Constraint::MaxTcpSpeed { segment, speed } = c {
            let peak = record.segments[segment - 1].peak_tcp_speed;
            assert!(
                peak.iter().all(|v| v <= speed),
                "segment {segment}: {peak:?}"
            );
        }
    }
}

#[test]
fn invalid_plans_are_refused_with_a_reason_and_the_robot_stays_put() {
    let cell = common::twin_and_controller("ctl-invalid");
    let twin_step = || common::info::<octotwin_core::msg::TwinInfo>(&cell, Component::Twin).step;
    let before = twin_step();
    let good = task_plan(TaskKind::PegInHole, 21);
    let mut short = good.clone();
    short.segment_times[1] = 0.5 * (short.transition_times[1] + short.transition_times[2]);
    let mut outside = good.clone();
    outside.via[2][1] = 2.5; // shoulder beyond ±100°
    let mut negative = good.clone();
    negative.transition_times[0] = -0.1;
    // Task constraints: the insertion (every piece, so it stays one speed) faster than its
    // TCP speed limit, no rest at the bottom of the hole.
    let mut rushed = good.clone();
    for c in &good.constraints {
        if let Constraint::MaxTcpSpeed { segment, .. } = c {
            rushed.segment_times[segment - 1] *= 0.5;
        }
    }
    let dwell = good
        .constraints
        .iter()
        .find_map(|c| match c {
            Constraint::Stop { segment, dwell } if *dwell > 0.0 => Some(*segment),
            _ => None,
        })
        .unwrap();
    let mut restless = good.clone();
    restless.segment_times[dwell - 1] =
        restless.transition_times[dwell - 1] + restless.transition_times[dwell];
    // Timed plans: a timing that does not span the path, and one five times faster than
    // the plan's own, which crosses the dwell at the bottom of the hole in a fifth of it.
    let grid: Vec<f64> = (0..=100).map(|k| good.p_tot() * k as f64 / 100.0).collect();
    let mut speed = vec![5.0; grid.len()];
    (speed[0], speed[100]) = (0.0, 0.0);
    let timed = |s: Vec<f64>| Plan {
        timing: Some(PathTiming {
            s,
            sd: speed.clone(),
        }),
        ..good.clone()
    };
    let mistimed = timed(grid.iter().map(|s| 0.5 * s).collect());
    let hasty = timed(grid);
    let cases = [
        (short, "less than its transitions"),
        (outside, "outside"),
        (negative, "positive"),
        (rushed, "TCP speed limit"),
        (restless, "its dwell is"),
        (mistimed, "the timing's grid spans"),
        (hasty, "timed segment"),
    ];
    for (plan, why) in cases {
        match cell.client().run(&plan) {
            Err(SubmitError::Refused(reason)) => assert!(reason.contains(why), "{reason}"),
            other => panic!("{why}: {other:?}"),
        }
    }
    // Not even a plan: wrong joint count, unknown schema, garbage.
    let raw = [
        br#"{"schema":3,"run_id":5,"via":[[0,0,0],[0,0,0]],"segment_times":[1],"transition_times":[0.2,0.2]}"#.to_vec(),
        br#"{"schema":7,"run_id":6}"#.to_vec(),
        b"\x00\x01garbage".to_vec(),
    ];
    for payload in raw {
        let replies = cell
            .session
            .get(cell.keys.plan())
            .payload(payload)
            .wait()
            .unwrap();
        let reply = replies.recv().unwrap();
        let err = reply
            .result()
            .expect_err("a bad plan must be answered with an error");
        let text = String::from_utf8_lossy(&err.payload().to_bytes()).into_owned();
        assert!(text.contains("\"accepted\":false"), "{text}");
    }
    assert_eq!(twin_step(), before, "a refused plan moved the robot");
}

#[test]
fn a_too_fast_plan_trips_the_monitor_and_the_record_says_why() {
    let cell = common::twin_and_controller("ctl-trip");
    let mut end = [0.0; JOINTS];
    end[2] = 1.0; // left elbow 1 rad in 0.4 s: 2.5 rad/s against S_limit = 1.0 rad/s
    let plan = Plan {
        schema: Plan::VERSION,
        run_id: 31,
        via: vec![[0.0; JOINTS], end],
        segment_times: vec![0.4],
        transition_times: vec![0.2, 0.2],
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: "too fast".into(),
    };
    let record = cell.client().run(&plan).unwrap();
    assert_eq!(record.outcome, RunOutcome::Tripped);
    let trip = record.trip.as_ref().unwrap();
    assert_eq!(trip.joint, 2, "{trip:?}");
    assert_eq!(trip.kind, LimitKind::Velocity, "{trip:?}");
    assert!(trip.value.abs() > trip.level && (trip.level - 1.2).abs() < 1e-12);
    assert!(!record.within_limits());
    // The cell is usable again afterwards.
    let again = cell
        .client()
        .run(&task_plan(TaskKind::PegInHole, 32))
        .unwrap();
    assert_eq!(again.outcome, RunOutcome::Completed);
}

#[test]
fn lockstep_runs_repeat_exactly() {
    let cell = common::twin_and_controller("ctl-repeat");
    let mut a = cell
        .client()
        .run(&task_plan(TaskKind::PegInHole, 41))
        .unwrap();
    let mut b = cell
        .client()
        .run(&task_plan(TaskKind::PegInHole, 42))
        .unwrap();
    let csv =
        |r: &RunRecord| std::fs::read(cell.dir.join(r.samples_file.as_ref().unwrap())).unwrap();
    assert!(csv(&a) == csv(&b), "sample files differ");
    for r in [&mut a, &mut b] {
        r.run_id = 0;
        r.samples_file = None;
    }
    assert_eq!(a, b);
}

#[test]
fn the_run_command_prints_a_summary_and_the_iso_report() {
    let cell = common::twin_and_controller("ctl-run-command");
    let mut cmd = Command::new(sibling_binary("octotwin").unwrap());
    cmd.args([
        "run",
        "--task",
        "repeatability",
        "--cycles",
        "2",
        "--cell",
        &cell.name,
    ]);
    for e in &cell.local.endpoints {
        cmd.args(["-e", e]);
    }
    let stdout = common::stdout_of_success(&mut cmd);
    assert!(stdout.contains("Completed"), "{stdout}");
    assert!(stdout.contains("ISO 9283"), "{stdout}");
    assert_eq!(
        stdout.lines().filter(|l| l.contains(" P")).count(),
        10,
        "{stdout}"
    );
}

/// A client of the first wire: its plan (schema 1, no constraints, no timing), sent as the
/// bytes that client wrote, is accepted by today's controller and runs to completion.
#[test]
fn a_plan_of_the_first_wire_runs_on_todays_controller() {
    let cell = common::twin_and_controller("ctl-first-wire");
    let bytes = std::fs::read(common::repo_path("tests/fixtures/wire/Plan.v1.json")).unwrap();
    let first: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(first["schema"], 1);
    let run_id = first["run_id"].as_u64().unwrap();
    let records = cell
        .session
        .declare_subscriber(cell.keys.run_record(run_id))
        .wait()
        .unwrap();
    let replies = cell
        .session
        .get(cell.keys.plan())
        .payload(bytes)
        .timeout(std::time::Duration::from_secs(10))
        .wait()
        .unwrap();
    let reply = replies.recv().expect("the controller answers");
    let answer = PlanReply::decode(&reply.result().expect("accepted").payload().to_bytes());
    assert!(answer.as_ref().is_ok_and(|a| a.accepted), "{answer:?}");
    let sample = records
        .recv_timeout(std::time::Duration::from_secs(60))
        .unwrap()
        .expect("the run's record");
    let record = RunRecord::decode(&sample.payload().to_bytes()).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    assert_eq!(record.label, "first wire");
    assert!((record.planned_p_tot - 3.0).abs() < 1e-12);
}

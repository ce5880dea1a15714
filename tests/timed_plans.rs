//! Time-optimal (TOPP-RA) timings executed by the real controller on the lockstep twin:
//! they run within every limit with the optimiser's 5 % margin, keep the tasks' TCP speed
//! limits, dwells and exact stops, carry their bound in the record, and a path whose
//! current-only timing saturates the drives' bus runs unsaturated with the voltage-aware one.

use octotwin_testkit as common;

use std::sync::mpsc;

use octotwin_core::msg::{JointState, Plan, RunOutcome, RunRecord, StateFlags};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Message, Robot};
use octotwin_optimizer::retime::first_run_limits;
use octotwin_topp::{Limits, timed_plan};
use zenoh::Wait;

/// Grid of the timings sent in these tests (the optimiser's).
const GRID: usize = 1000;

fn run(cell: &common::TestCell, plan: &Plan) -> RunRecord {
    let record = cell.client().run(plan).expect("run");
    assert_eq!(
        record.outcome,
        RunOutcome::Completed,
        "{:?} {:?}",
        record.reason,
        record.trip
    );
    record
}

#[test]
fn time_optimal_timings_run_within_the_limits_and_keep_the_tasks() {
    let cell = common::twin_and_controller("timed-tasks");
    let robot = Robot::reference();
    for (kind, id) in [(TaskKind::BShape, 1), (TaskKind::PegInHole, 2)] {
        let mut safe = tasks::build(&robot, kind, 2).unwrap().plan;
        safe.run_id = id;
        // Planned as the optimiser plans a first run: for what the controller adds.
        let limits = first_run_limits(&robot, octotwin_core::tuning::MARGIN);
        let (plan, lambda) = timed_plan(&robot, &safe, &limits, GRID).unwrap();
        println!("{kind:?}: smoothing slowed the time-optimal profile by λ = {lambda:.4}");
        let record = run(&cell, &plan);
        println!(
            "{kind:?}: safe {:.3} s, time-optimal {:.3} s, current {:.3}, velocity {:.3}, bound {:?}, accuracy {:?}",
            safe.p_tot(),
            plan.duration(),
            record.worst_current_ratio,
            record.worst_velocity_ratio,
            record.bound,
            record
                .tcp_accuracy
                .as_ref()
                .map(|a| (a.worst_stroke(), a.worst_corner(), a.lowest))
        );
        assert!((record.planned_p_tot - plan.duration()).abs() < 1e-9);
        assert!(plan.duration() < safe.p_tot(), "{kind:?} no faster");
        // Planned at 95 % of the limits: measured within 100 %.
        assert!(record.within_limits(), "{kind:?}: {record:?}");
        assert!(record.worst_current_ratio <= 1.0 && record.worst_velocity_ratio <= 1.0);
        // The record's bound is that of this path: the executed timing can only be slower,
        // by what the smoothing and the first run's allowances cost (measured 1.6 % and
        // 2.2 %; the docs say "within 10 %").
        let bound = record.bound.expect("bound in the record");
        assert!((0.0..=0.1).contains(&bound.gap), "{bound:?}");
        let accuracy = record.tcp_accuracy.as_ref().expect("Cartesian task");
        match kind {
            TaskKind::BShape => {
                // The safe path's geometry, tracked with the rigid-body feed-forward: as
                // accurate as the safe timing (the goal there: 1 mm; measured 0.19/0.05 mm).
                assert!(accuracy.worst_stroke() <= 1e-3, "{accuracy:?}");
                assert!(accuracy.worst_corner() <= 1e-3, "{accuracy:?}");
            }
            _ => {
                // Seated: the lowest TCP within 0.5 mm of the bottom, and every TCP speed
                // limit kept (checked on the measured TCP, not the plan).
                let lowest = accuracy.lowest.iter().fold(f64::INFINITY, |m, z| m.min(*z));
                assert!(
                    (lowest - tasks::PEG_BOTTOM).abs() <= 5e-4,
                    "lowest {lowest}"
                );
                for c in &plan.constraints {
                    if let octotwin_core::msg::Constraint::MaxTcpSpeed { segment, speed } = c {
                        let peak = record.segments[segment - 1].peak_tcp_speed;
                        assert!(
                            peak.iter().all(|v| v <= speed),
                            "segment {segment}: {peak:?}"
                        );
                    }
                }
            }
        }
    }
}

/// A robot directory like the reference one with a 40 V bus.
fn low_voltage_robot(dir: &std::path::Path) -> Robot {
    std::fs::create_dir_all(dir).unwrap();
    let drives = std::fs::read_to_string(common::repo_path("robot/drives.toml")).unwrap();
    let drives = drives.replace("bus_voltage = 90.0", "bus_voltage = 40.0");
    assert!(drives.contains("bus_voltage = 40.0"));
    std::fs::write(dir.join("drives.toml"), drives).unwrap();
    std::fs::copy(
        common::repo_path("robot/octotwin.urdf"),
        dir.join("octotwin.urdf"),
    )
    .unwrap();
    Robot::load_or_reference(Some(dir)).unwrap()
}

#[test]
fn a_voltage_aware_timing_runs_where_the_current_only_one_saturates_the_bus() {
    let dir = common::scratch("timed-voltage-robot");
    let robot = low_voltage_robot(&dir);
    let robot_arg = vec!["--robot".to_string(), dir.display().to_string()];
    let controller = robot_arg.clone();
    let cell = common::start(
        "timed-voltage",
        &[
            ("octotwin-twin", robot_arg),
            ("octotwin-controller", controller),
        ],
    );
    let client = cell.client();
    for c in [
        octotwin_core::Component::Twin,
        octotwin_core::Component::Controller,
    ] {
        client
            .wait_for(c, std::time::Duration::from_secs(20))
            .unwrap();
    }
    let (tx, states) = mpsc::channel();
    let _sub = cell
        .session
        .declare_subscriber(cell.keys.twin_state())
        .callback(move |s| {
            if let Ok(state) = JointState::decode(&s.payload().to_bytes()) {
                let _ = tx.send(state);
            }
        })
        .wait()
        .unwrap();
    // The left elbow 1.5 rad out: at its velocity limit and full current the drive would need
    // about 77 V, cruising at 95 % of the velocity limit alone about 44 V.
    let home = [0.1, 0.3, -0.6, 0.4, -0.1, 0.3, -0.6, 0.4];
    let mut out = home;
    out[2] += 1.5;
    let text = serde_json::json!({ "via": [home, out] }).to_string();
    let safe = tasks::from_json(&robot, &text).unwrap().plan;
    let aware = first_run_limits(&robot, octotwin_core::tuning::MARGIN);
    let current_only = Limits {
        voltage: false,
        ..aware
    };
    let mut saturated = Vec::new();
    for (id, limits) in [(11, current_only), (12, aware)] {
        let (mut plan, _) = timed_plan(&robot, &safe, &limits, GRID).unwrap();
        plan.run_id = id;
        while states.try_recv().is_ok() {}
        let record = cell.client().run(&plan).expect("run");
        let flagged = states
            .try_iter()
            .filter(|s| s.flags.contains(StateFlags::VOLTAGE_SATURATED))
            .count();
        println!(
            "run {id}: {:.3} s, {:?}, {flagged} saturated states, current {:.3}",
            plan.duration(),
            record.outcome,
            record.worst_current_ratio
        );
        saturated.push((plan.duration(), flagged, record));
    }
    let (fast, fast_flagged, _) = &saturated[0];
    let (slow, slow_flagged, record) = &saturated[1];
    assert!(
        *fast_flagged > 0,
        "the current-only timing never saturated the bus"
    );
    assert!(slow > fast, "voltage-aware {slow} s, current-only {fast} s");
    assert_eq!(
        *slow_flagged, 0,
        "the voltage-aware timing saturated the bus"
    );
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    assert!(record.within_limits(), "{record:?}");
    assert!(record.max_error.iter().all(|e| e.is_finite()));
}

//! The time-optimal timing on embedded lockstep cells (the twin's simulation and the
//! controller in this process: deterministic):
//!
//! - its first run on every task's path — the safe one, and for the B-shape and the peg the
//!   fastest the paper rule finds — is within every limit of the run record (the optimiser's
//!   acceptance), on the nominal plant;
//! - on the paper rule's B-shape and peg its first run ends within 3 % of its record's
//!   bound;
//! - the optimiser's `topp` method ends within 3 % of the bound within 3 runs on both,
//!   every accepted run within the limits.

use std::sync::OnceLock;

use octotwin_core::msg::{Plan, RunRecord};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Robot, tuning};
use octotwin_optimizer::embedded::EmbeddedCell;
use octotwin_optimizer::node::{LoopOptions, optimize};
use octotwin_optimizer::retime::{GRID_POINTS, first_run_limits, robust_first_run_limits};
use octotwin_optimizer::runner::{Embedded, Spread, draw};
use octotwin_optimizer::tuner::{Method, Settings};
use octotwin_twin::perturb::Perturbation;

/// The goal: within 3 % of the record's bound.
const GAP: f64 = 0.03;

const QUIET: LoopOptions = LoopOptions {
    journal: None,
    resume: false,
    progress: false,
};

/// The fastest B-shape and peg the paper rule finds on the nominal plant (once per binary).
fn paper_paths() -> &'static [(TaskKind, Plan)] {
    static PATHS: OnceLock<Vec<(TaskKind, Plan)>> = OnceLock::new();
    PATHS.get_or_init(|| {
        let robot = Robot::reference();
        [TaskKind::BShape, TaskKind::PegInHole]
            .into_iter()
            .map(|kind| {
                let mut start = tasks::build(&robot, kind, 2).unwrap().plan;
                start.run_id = 1000;
                let mut cell = Embedded::nominal(&robot).unwrap();
                let settings = Settings::new(Method::Paper);
                let outcome = optimize(&mut cell, &robot, start, settings, &QUIET).unwrap();
                (kind, outcome.best.expect("an accepted plan").0)
            })
            .collect()
    })
}

fn first_run(robot: &Robot, path: &Plan) -> (Plan, RunRecord) {
    let limits = first_run_limits(robot, tuning::MARGIN);
    let (mut plan, _) = octotwin_topp::timed_plan(robot, path, &limits, GRID_POINTS).unwrap();
    plan.run_id = path.run_id + 500;
    let mut cell = EmbeddedCell::with_defaults(robot, &Perturbation::default()).unwrap();
    let record = cell.run(&plan).unwrap();
    (plan, record)
}

/// The five paths of the tests: each task's safe path and the paper rule's best paths, with
/// which they are.
fn every_path(robot: &Robot) -> Vec<(TaskKind, &'static str, Plan)> {
    let safe = [
        TaskKind::BShape,
        TaskKind::PegInHole,
        TaskKind::Repeatability,
    ]
    .map(|kind| (kind, "safe", tasks::build(robot, kind, 2).unwrap().plan));
    let paper = paper_paths()
        .iter()
        .map(|(kind, plan)| (*kind, "paper rule's", plan.clone()));
    safe.into_iter().chain(paper).collect()
}

#[test]
fn the_first_run_of_the_time_optimal_timing_is_within_the_limits_on_every_task() {
    let robot = Robot::reference();
    for (kind, which, path) in every_path(&robot) {
        let (plan, record) = first_run(&robot, &path);
        let bound = record.bound.expect("bound in the record");
        println!(
            "{kind:?}, {which} path: {:.3} s, bound {:.3} s, gap {:.1} %, current {:.3}, velocity {:.3}",
            plan.duration(),
            bound.seconds,
            100.0 * bound.gap,
            record.worst_current_ratio,
            record.worst_velocity_ratio
        );
        assert!(
            record.within_limits(),
            "{kind:?} {which}: {:?} {:?} current {} velocity {}",
            record.outcome,
            record.trip,
            record.worst_current_ratio,
            record.worst_velocity_ratio
        );
        if which == "paper rule's" {
            assert!(bound.gap <= GAP, "{kind:?}: {bound:?}");
        }
    }
}

/// The `topp` method on the paper rule's best path of `task`: within 3 % of the bound in at
/// most 3 runs, every accepted run within the limits.
fn the_topp_method_reaches_the_goal_on(task: TaskKind) {
    let robot = Robot::reference();
    for (kind, path) in paper_paths().iter().filter(|(k, _)| *k == task) {
        let mut cell = Embedded::nominal(&robot).unwrap();
        let settings = Settings {
            max_runs: 3,
            ..Settings::new(Method::Topp)
        };
        let outcome = optimize(&mut cell, &robot, path.clone(), settings, &QUIET).unwrap();
        let (plan, record) = outcome.best.as_ref().expect("an accepted run");
        let bound = record.bound.expect("bound in the record");
        println!(
            "{kind:?}: {} runs ({}), {:.3} s, gap {:.1} %",
            outcome.history.len(),
            outcome.reason,
            plan.duration(),
            100.0 * bound.gap
        );
        assert!(outcome.history.len() <= 3);
        assert!(plan.timing.is_some(), "{kind:?}: not a time-optimal timing");
        assert!(bound.gap <= GAP, "{kind:?}: {bound:?}");
        // Accepted means within every limit: the acceptance and the history agree.
        assert!(record.within_limits());
        assert!(outcome.history.iter().any(|it| it.accepted));
    }
}

#[test]
fn the_topp_method_reaches_within_3_percent_of_the_peg_bound_in_at_most_3_runs() {
    the_topp_method_reaches_the_goal_on(TaskKind::PegInHole);
}

#[test]
fn the_topp_method_reaches_within_3_percent_of_the_b_shape_bound_in_at_most_3_runs() {
    the_topp_method_reaches_the_goal_on(TaskKind::BShape);
}

/// `--robust 4`'s plants (`as-built`, seeds 1–4): the `topp` method plans its first timing on
/// them as well as on the description, and that run is within every limit on each of them.
/// (The record the robust search accepts on is the plants' mean plus three standard
/// deviations of each peak, which four plants' spread can put above a limit that none of them
/// reaches: that is the acceptance's room for plants not among the four, not a run over.)
#[test]
fn the_first_run_planned_on_the_robust_plants_is_within_the_limits_on_each() {
    let robot = Robot::reference();
    let mut cell = Embedded::drawn(&robot, Spread::AsBuilt, (4, 1), 2).unwrap();
    let plants: Vec<_> = draw(Spread::AsBuilt, (4, 1))
        .unwrap()
        .iter()
        .map(|p| octotwin_topp::Plant {
            robot: p.apply(&robot),
            extra_payload: p.payload,
        })
        .collect();
    let limits = robust_first_run_limits(&robot, tuning::MARGIN);
    for (kind, which, path) in every_path(&robot) {
        // What the method runs first on these plants ...
        let settings = Settings {
            max_runs: 1,
            ..Settings::new(Method::Topp)
        };
        let outcome = optimize(&mut cell, &robot, path.clone(), settings, &QUIET).unwrap();
        let first = &outcome.history[0];
        // ... is this timing, run here on each plant alone.
        let (mut plan, _) =
            octotwin_topp::timed_plan_on(&robot, &plants, &path, &limits, GRID_POINTS).unwrap();
        assert!(
            (plan.duration() - first.p_tot).abs() < 1e-9,
            "{kind:?} {which}"
        );
        plan.run_id = path.run_id + 700;
        let records = cell.run_each(&plan).unwrap();
        let ratios: Vec<(f64, f64)> = records
            .iter()
            .map(|r| (r.worst_current_ratio, r.worst_velocity_ratio))
            .collect();
        println!(
            "{kind:?}, {which} path on 4 as-built plants: {:.3} s, gap {:.1} %, (current, velocity) {ratios:.3?}",
            plan.duration(),
            100.0 * first.bound.map_or(f64::NAN, |b| b.gap)
        );
        for r in &records {
            assert!(r.within_limits(), "{kind:?} {which}: {ratios:?}");
        }
    }
}

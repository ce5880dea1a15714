//! Embedded evaluation and robust plans.
//!
//! - An embedded cell (the twin's simulation and the controller called in this process)
//!   gives, plan after plan, exactly the records of a lockstep cell of the real
//!   `octotwin-twin` and `octotwin-controller` processes — on the nominal plant and on a
//!   perturbed, noisy, delayed one.
//! - A plan optimised on 16 perturbed plants stays within every limit on 100 fresh ones,
//!   and costs at most 5 % of p_tot over the plan optimised on the nominal plant (which
//!   exceeds a limit on most of them).

use std::path::PathBuf;
use std::time::Duration;

use octotwin_core::client::CellClient;
use octotwin_core::msg::{Plan, RunRecord};
use octotwin_core::process::{ChildLog, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot};
use octotwin_optimizer::bench::{best, search};
use octotwin_optimizer::embedded::EmbeddedCell;
use octotwin_optimizer::runner::{Embedded, PlanRunner, Spread, cores};
use octotwin_twin::perturb::Perturbation;

use octotwin_testkit as common;

/// The scratch directory of test `name`.
fn scratch(name: &str) -> PathBuf {
    common::scratch(&format!("embedded-{name}"))
}

/// Three plans run one after the other: the B-shape's safe start, the same path at 60 % of
/// its times, and the peg-in-hole task.
fn plans(robot: &Robot) -> Vec<Plan> {
    let safe = tasks::build(robot, TaskKind::BShape, 2).unwrap().plan;
    let mut faster = safe.clone();
    faster.segment_times.iter_mut().for_each(|t| *t *= 0.6);
    faster.transition_times.iter_mut().for_each(|t| *t *= 0.6);
    let peg = tasks::build(robot, TaskKind::PegInHole, 2).unwrap().plan;
    [safe, faster, peg]
        .into_iter()
        .enumerate()
        .map(|(k, mut p)| {
            p.run_id = 7000 + k as u64;
            p
        })
        .collect()
}

/// The records of `plans` on a lockstep cell of real processes, the twin started with
/// `twin_args`.
fn distributed_records(name: &str, twin_args: Vec<String>, plans: &[Plan]) -> Vec<RunRecord> {
    let dir = scratch(name);
    let controller: Vec<String> = Vec::new();
    let local = spawn_local(
        name,
        &[
            ("octotwin-twin", twin_args),
            ("octotwin-controller", controller),
        ],
        &dir,
        ChildLog::Silent,
    )
    .unwrap();
    let args = ZenohArgs::endpoints(name, &[], &local.endpoints);
    let session = args.open(Component::Launcher).unwrap();
    let keys = args.keys().unwrap();
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    client
        .wait_for(Component::Twin, Duration::from_secs(30))
        .unwrap();
    client
        .wait_for(Component::Controller, Duration::from_secs(30))
        .unwrap();
    plans.iter().map(|p| client.run(p).unwrap()).collect()
}

/// The record as JSON without the samples file's name (the embedded cell writes none).
fn comparable(record: &RunRecord) -> serde_json::Value {
    let mut record = record.clone();
    record.samples_file = None;
    serde_json::to_value(record).unwrap()
}

fn same_records(name: &str, perturbation_toml: Option<&str>) {
    let robot = Robot::reference();
    let plans = plans(&robot);
    let (twin_args, perturbation) = match perturbation_toml {
        Some(text) => {
            let file = scratch(&format!("{name}-plant")).join("plant.toml");
            std::fs::write(&file, text).unwrap();
            let args = vec!["--perturb".to_string(), file.display().to_string()];
            (args, Perturbation::load(&file).unwrap())
        }
        None => (Vec::new(), Perturbation::default()),
    };
    let distributed = distributed_records(name, twin_args, &plans);
    let mut cell = EmbeddedCell::with_defaults(&robot, &perturbation).unwrap();
    for (plan, far) in plans.iter().zip(&distributed) {
        let near = cell.run(plan).unwrap();
        assert!(
            far.samples_file.is_some(),
            "the controller wrote no samples"
        );
        assert_eq!(
            comparable(&near),
            comparable(far),
            "run {} ({}): embedded and distributed records differ",
            plan.run_id,
            plan.label
        );
    }
}

#[test]
fn an_embedded_cell_gives_the_records_of_a_distributed_one() {
    same_records("nominal", None);
}

/// A plant unlike its description, with sensor noise (whose draws must come in the same
/// order) and a drive delay (whose queue must be cleared at the same resets).
#[test]
fn an_embedded_cell_gives_the_records_of_a_distributed_one_on_a_noisy_perturbed_plant() {
    same_records(
        "perturbed",
        Some(
            "payload = [0.3, 0.1]\ndrive_delay = 1\nnoise_seed = 11\n\
             [random]\nseed = 5\nmass = 0.1\ncoulomb = 0.3\nviscous = 0.3\nkt = 0.05\n",
        ),
    );
}

/// The fastest B-shape plan that `cell` accepts with the paper's rule (the bench's search).
fn optimised(cell: &mut dyn PlanRunner, robot: &Robot) -> Plan {
    best(&search(cell, robot).unwrap()).unwrap()
}

// Robust plans (the optimiser's `--robust 16 --spread identified`): the plan accepted on 16
// plants drawn with what identification leaves unknown must be within every limit on each
// of 100 others, at most 5 % slower than the plan accepted on the nominal plant, which is
// measured on the same 100 (its share over a limit is printed: what robustness buys).
#[test]
fn a_robust_b_shape_plan_stays_within_the_limits_on_fresh_plants() {
    let robot = Robot::reference();
    let threads = cores();
    let nominal = optimised(&mut Embedded::nominal(&robot).unwrap(), &robot);
    let mut sixteen = Embedded::drawn(&robot, Spread::Identified, (16, 1), threads).unwrap();
    let robust = optimised(&mut sixteen, &robot);
    let mut fresh = Embedded::drawn(&robot, Spread::Identified, (100, 1001), threads).unwrap();
    let over = |plan: &Plan, fresh: &mut Embedded| {
        let records = fresh.run_each(plan).unwrap();
        let worst = records
            .iter()
            .map(|r| r.worst_current_ratio.max(r.worst_velocity_ratio));
        let over = records.iter().filter(|r| !r.within_limits()).count();
        (over, worst.fold(0.0, f64::max))
    };
    let (robust_over, robust_worst) = over(&robust, &mut fresh);
    let (nominal_over, nominal_worst) = over(&nominal, &mut fresh);
    let price = robust.p_tot() / nominal.p_tot();
    eprintln!(
        "nominal p_tot {:.3} s: over a limit on {nominal_over} of 100 fresh plants (worst \
         ratio {nominal_worst:.3}); robust (K = 16) p_tot {:.3} s (×{price:.3}): over on \
         {robust_over} of 100 (worst ratio {robust_worst:.3})",
        nominal.p_tot(),
        robust.p_tot()
    );
    assert_eq!(robust_over, 0, "the robust plan exceeded a limit");
    assert!(price <= 1.05, "robust p_tot ×{price:.3} of nominal");
}

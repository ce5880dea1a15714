//! `octotwin-optimizer bench`: plans evaluated by cells embedded in this process — the speed
//! of one run, the throughput of one and two cells, and robust optimisations against the
//! nominal one — printed as an [`EmbeddedBench`] for `octotwin bench`.

use std::time::Instant;

use crate::embedded::EmbeddedCell;
use octotwin_core::msg::{EmbeddedBench, Plan, RobustBench};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{CONTROL_PERIOD, Robot};
use octotwin_twin::perturb::Perturbation;

use crate::cell::{Cell, Embedded, Spread, cores};
use crate::node::{LoopOptions, Outcome, optimize};
use crate::tuner::{Method, Settings};

/// Plants of a robust optimisation.
pub const ROBUST_PLANTS: u64 = 16;
/// Fresh plants each optimised plan is checked on.
pub const FRESH_PLANTS: u64 = 100;
/// Seed of the first fresh plant (the robust ones start at 1).
pub const FRESH_SEED: u64 = 1001;

/// Runs the embedded benchmark.
pub fn bench(robot: &Robot) -> anyhow::Result<EmbeddedBench> {
    let mut safe = tasks::build(robot, TaskKind::BShape, 2)?.plan;
    safe.run_id = 1;
    let (run_simulated_s, run_wall_s) = one_run(robot, &safe)?;
    let throughput = [throughput(robot, &safe, 1)?, throughput(robot, &safe, 2)?];
    let threads = cores();
    let nominal = search(&mut Embedded::nominal(robot)?, robot)?;
    let nominal = best(&nominal)?;
    let robust = [Spread::Identified, Spread::AsBuilt]
        .into_iter()
        .map(|spread| robust(robot, spread, &nominal, threads))
        .collect::<anyhow::Result<_>>()?;
    Ok(EmbeddedBench {
        run_simulated_s,
        run_wall_s,
        throughput,
        robust,
    })
}

/// Simulated and median wall time of five runs of `plan` on one cell, s.
fn one_run(robot: &Robot, plan: &Plan) -> anyhow::Result<(f64, f64)> {
    let mut cell = EmbeddedCell::with_defaults(robot, &Perturbation::default())?;
    let mut walls = Vec::new();
    let mut simulated = 0.0;
    for _ in 0..5 {
        let began = Instant::now();
        let record = cell.run(plan).map_err(anyhow::Error::msg)?;
        walls.push(began.elapsed().as_secs_f64());
        simulated = record.steps as f64 * CONTROL_PERIOD;
    }
    walls.sort_by(f64::total_cmp);
    Ok((simulated, walls[walls.len() / 2]))
}

/// Runs per wall second of `cells` cells, each on its own thread running `plan` 4 times.
fn throughput(robot: &Robot, plan: &Plan, cells: usize) -> anyhow::Result<f64> {
    const RUNS: usize = 4;
    let mut all: Vec<EmbeddedCell> = (0..cells)
        .map(|_| EmbeddedCell::with_defaults(robot, &Perturbation::default()))
        .collect::<anyhow::Result<_>>()?;
    let began = Instant::now();
    std::thread::scope(|scope| {
        let workers: Vec<_> = all
            .iter_mut()
            .map(|cell| scope.spawn(move || (0..RUNS).try_for_each(|_| cell.run(plan).map(drop))))
            .collect();
        workers.into_iter().try_for_each(|w| {
            w.join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p))
                .map_err(anyhow::Error::msg)
        })
    })?;
    Ok((cells * RUNS) as f64 / began.elapsed().as_secs_f64())
}

/// The paper's rule on the B-shape from its safe start, on `cell`.
pub fn search(cell: &mut dyn Cell, robot: &Robot) -> anyhow::Result<Outcome> {
    let mut start = tasks::build(robot, TaskKind::BShape, 2)?.plan;
    start.run_id = 1000;
    let options = LoopOptions {
        journal: None,
        resume: false,
        progress: false,
    };
    optimize(cell, robot, start, Settings::new(Method::Paper), &options)
}

/// The fastest accepted plan of a search, or why there is none.
pub fn best(outcome: &Outcome) -> anyhow::Result<Plan> {
    let best = outcome.best.as_ref().map(|(plan, _)| plan.clone());
    best.ok_or_else(|| anyhow::anyhow!("no accepted plan: {}", outcome.reason))
}

/// A robust search on [`ROBUST_PLANTS`] plants of `spread`, and the robust and the `nominal`
/// plan on [`FRESH_PLANTS`] fresh plants of the same spread.
fn robust(
    robot: &Robot,
    spread: Spread,
    nominal: &Plan,
    threads: usize,
) -> anyhow::Result<RobustBench> {
    let began = Instant::now();
    let mut plants = Embedded::drawn(robot, spread, (ROBUST_PLANTS, 1), threads)?;
    let outcome = search(&mut plants, robot)?;
    let wall_s = began.elapsed().as_secs_f64();
    let plan = best(&outcome)?;
    let mut fresh = Embedded::drawn(robot, spread, (FRESH_PLANTS, FRESH_SEED), threads)?;
    let mut over = |plan: &Plan| -> anyhow::Result<usize> {
        let records = fresh.run_each(plan)?;
        Ok(records.iter().filter(|r| !r.within_limits()).count())
    };
    Ok(RobustBench {
        spread: spread.name().to_string(),
        plants: ROBUST_PLANTS,
        runs: outcome.history.len(),
        wall_s,
        nominal_p_tot: nominal.p_tot(),
        robust_p_tot: plan.p_tot(),
        fresh_plants: FRESH_PLANTS as usize,
        nominal_over: over(nominal)?,
        robust_over: over(&plan)?,
    })
}

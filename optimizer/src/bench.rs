//! `octotwin-optimizer bench`: plans evaluated by cells embedded in this process — the speed
//! of one run, the throughput of one and two cells, and robust optimisations against the
//! nominal one — printed as an [`EmbeddedBench`] for `octotwin bench`.

use std::hint::black_box;
use std::time::{Duration, Instant};

use crate::embedded::{EmbeddedCell, Trace};
use octotwin_controller::lifecycle::{Finished, Lifecycle, LifecycleConfig, Output, reset_request};
use octotwin_core::bench::{EmbeddedBench, PeriodCosts, RobustBench};
use octotwin_core::msg::{JointState, Plan, StateFlags};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{CONTROL_PERIOD, Message, Robot};
use octotwin_twin::perturb::Perturbation;
use octotwin_twin::sim::{Sim, SimConfig};

use crate::node::{LoopOptions, Outcome, optimize};
use crate::runner::{Embedded, PlanRunner, Spread, cores};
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
    let (run_physics_wall_s, period) = itemise(robot, &safe, run_wall_s)?;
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
        run_physics_wall_s,
        period,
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

/// Repetitions of each timed replay (the median counts).
const REPLAYS: usize = 5;

/// The median of `REPLAYS` durations that `f` measures.
fn median(mut f: impl FnMut() -> anyhow::Result<Duration>) -> anyhow::Result<f64> {
    let mut times = (0..REPLAYS)
        .map(|_| f().map(|d| d.as_secs_f64()))
        .collect::<anyhow::Result<Vec<_>>>()?;
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// One traced run of `plan` (whose embedded wall time is `wall_s`), then each side replayed
/// alone on what passed: the twin's simulation on the run's commands (its wall time, s,
/// is the physics limit of the run), the controller on the run's states, the limit monitor
/// on the run's rows, the record from them.
fn itemise(robot: &Robot, plan: &Plan, wall_s: f64) -> anyhow::Result<(f64, PeriodCosts)> {
    let mut cell = EmbeddedCell::with_defaults(robot, &Perturbation::default())?;
    let mut trace = Trace::default();
    cell.run_traced(plan, Some(&mut trace))
        .map_err(anyhow::Error::msg)?;
    let periods = trace.commands.len().max(1) as f64;
    let physics = median(|| {
        let mut sim = Sim::perturbed(robot, &SimConfig::default(), &Perturbation::default())?;
        sim.reset(&reset_request(plan))
            .map_err(anyhow::Error::msg)?;
        let began = Instant::now();
        for cmd in &trace.commands {
            sim.command(cmd);
            sim.advance();
            black_box(sim.state());
        }
        Ok(began.elapsed())
    })?;
    let mut finished = None;
    let controller = median(|| {
        let (took, done) = control(robot, plan, &trace)?;
        finished = Some(done);
        Ok(took)
    })?;
    let finished = finished.ok_or_else(|| anyhow::anyhow!("no run replayed"))?;
    let monitor = median(|| Ok(monitor(&finished)))?;
    let record = median(|| {
        let began = Instant::now();
        black_box(finished.record());
        Ok(began.elapsed())
    })?;
    let ns = |s: f64| s * 1e9 / periods;
    Ok((
        physics,
        PeriodCosts {
            embedded_ns: ns(wall_s),
            physics_ns: ns(physics),
            controller_ns: ns(controller),
            monitor_ns: ns(monitor),
            record_ns: ns(record),
        },
    ))
}

/// The controller's lifecycle alone given the states of `trace`: its time, and the run.
fn control(robot: &Robot, plan: &Plan, trace: &Trace) -> anyhow::Result<(Duration, Finished)> {
    let mut lifecycle = Lifecycle::new(robot, &LifecycleConfig::default());
    let reset = trace
        .reset
        .clone()
        .ok_or_else(|| anyhow::anyhow!("no reset traced"))?;
    let bytes = plan.encode();
    let now = Instant::now();
    let mut finished = None;
    let began = Instant::now();
    lifecycle.admit(&bytes);
    lifecycle.outputs().for_each(drop);
    lifecycle.reset_answer(reset, now);
    for state in &trace.states {
        lifecycle.on_state(state.clone(), now);
        for output in lifecycle.outputs() {
            if let Output::Finished(f) = output {
                finished = Some(*f);
            }
        }
    }
    let took = began.elapsed();
    Ok((
        took,
        finished.ok_or_else(|| anyhow::anyhow!("the replayed run did not finish"))?,
    ))
}

/// The limit monitor alone on every row of a finished run.
fn monitor(finished: &Finished) -> Duration {
    let run = &finished.run;
    let states: Vec<JointState> = run
        .rows()
        .iter()
        .map(|r| JointState {
            schema: JointState::VERSION,
            step: 0,
            sim_time: r.t,
            q: r.q,
            qd: r.qd,
            current: r.current,
            torque: r.torque,
            flags: StateFlags::default(),
        })
        .collect();
    let began = Instant::now();
    for (row, state) in run.rows().iter().zip(&states) {
        black_box(run.monitor(row.t, state, &row.desired, &row.output));
    }
    began.elapsed()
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
pub fn search(cell: &mut dyn PlanRunner, robot: &Robot) -> anyhow::Result<Outcome> {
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

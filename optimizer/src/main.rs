//! `octotwin-optimizer`: iterative minimum-time tuning of a path (see the crate docs).

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use octotwin_core::client::{CellClient, fresh_run_id};
use octotwin_core::msg::Plan;
use octotwin_core::session::{ZenohArgs, init_logging};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot, tuning};
use octotwin_optimizer::compare;
use octotwin_optimizer::node::{
    LoopOptions, Outcome, bound_text, optimize, print_iterations, print_table,
};
use octotwin_optimizer::retime::{RetimeOptions, Retimed, retime};
use octotwin_optimizer::runner::{Distributed, Embedded, PlanRunner, Spread};
use octotwin_optimizer::tuner::{Method, Settings};
use octotwin_optimizer::workers::{self, OnWorkers, Workers};

/// Run-after-run minimum-time optimiser of the octotwin dual-arm robot.
#[derive(Parser, Debug)]
#[command(version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(flatten)]
    run: OptimizeArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Serve plan evaluations (plan × plant → run record, on embedded cells) to the
    /// optimisers of the cell, as worker `--id` of `--cell`, until stopped.
    Worker {
        #[command(flatten)]
        zenoh: ZenohArgs,
        /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot);
        /// the same as the optimisers'.
        #[arg(long)]
        robot: Option<PathBuf>,
        /// This worker's id in the cell (default: made from the process id and the time).
        #[arg(long)]
        id: Option<String>,
        /// Evaluations run at once (one per core the worker may use).
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
    /// Plans evaluated by cells embedded in this process: one B-shape run's speed, the
    /// throughput of one and two cells, robust optimisations against the nominal one (one
    /// JSON object, read by `octotwin bench`).
    Bench,
    /// Every method, and the time-optimal timing alone and corrected run after run, on the
    /// B-shaped and peg-in-hole tasks against a private lockstep twin: runs used, p_tot,
    /// bound and gap, limit margins, accuracy, trips (a Markdown table).
    Compare {
        /// Most runs per method.
        #[arg(long, default_value_t = tuning::MAX_RUNS)]
        max_runs: u32,
        /// Safety margin below the limits.
        #[arg(long, default_value_t = tuning::MARGIN)]
        margin: f64,
        /// Methods to compare (default: all).
        #[arg(long, value_enum, value_delimiter = ',')]
        methods: Vec<Method>,
        /// Run the twin with these perturbation files (`octotwin-twin --perturb`), one after
        /// another: plants that differ from the description everything else uses.
        #[arg(long, value_delimiter = ',')]
        perturb: Vec<PathBuf>,
        /// With `--perturb`: run the nominal plant too, first.
        #[arg(long)]
        nominal: bool,
        /// Run on a cell embedded in this process (the same records as a lockstep twin)
        /// instead of a private lockstep twin and controller.
        #[arg(long, conflicts_with = "workers")]
        embedded: bool,
        /// Evaluate the runs on the cell's `octotwin-optimizer worker`s (embedded cells of
        /// the same plant) instead of on a private lockstep twin, the rows side by side.
        #[arg(long)]
        workers: bool,
        /// Evaluations sent to one worker at once.
        #[arg(long, default_value_t = workers::IN_FLIGHT, requires = "workers")]
        in_flight: usize,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
}

#[derive(Args, Debug)]
struct OptimizeArgs {
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// The task to optimise.
    #[arg(long, value_enum, default_value = "b-shape", conflicts_with = "path")]
    task: TaskKind,
    /// A joint-space path file instead of a task: `{"via": [[8]…]}`.
    #[arg(long)]
    path: Option<PathBuf>,
    /// Update rule.
    #[arg(long, value_enum, default_value = "paper")]
    method: Method,
    /// Step size s (default per method: paper 0.5, sqrt 0.7, model 0.8).
    #[arg(long)]
    step: Option<f64>,
    /// Safety margin: plans aim at (1 − margin) of the current, velocity and TCP-speed
    /// limits.
    #[arg(long, default_value_t = tuning::MARGIN)]
    margin: f64,
    /// Most runs.
    #[arg(long, default_value_t = tuning::MAX_RUNS)]
    max_runs: u32,
    /// Accepted runs in a row without improvement before stopping.
    #[arg(long, default_value_t = tuning::PATIENCE)]
    patience: u32,
    /// Relative change of p_tot or tracking error that counts as an improvement.
    #[arg(long, default_value_t = tuning::TOLERANCE)]
    tolerance: f64,
    /// Stop once an accepted run is within this gap of its time-optimal bound
    /// (p_tot / bound − 1, e.g. 0.5); default: never stop on the bound.
    #[arg(long)]
    stop_at_gap: Option<f64>,
    /// Journal (JSON lines), written before each next plan is sent.
    #[arg(long, default_value = "optimizer-journal.jsonl")]
    journal: PathBuf,
    /// Continue from the journal.
    #[arg(long)]
    resume: bool,
    /// Where to write the best plan (JSON, the `{p}/plan` format).
    #[arg(long, default_value = "best-plan.json")]
    out: PathBuf,
    /// How long to wait for an absent twin or controller, s.
    #[arg(long, default_value_t = 30.0)]
    wait: f64,
    /// Run the plans in this process — the twin's simulation and the controller, called
    /// directly — on the nominal plant, instead of on a cell over Zenoh (nothing is
    /// published; for planning, never for a real robot).
    #[arg(long)]
    embedded: bool,
    /// A robust plan: run every plan embedded on this many perturbed plants and accept only
    /// plans within every limit on all of them, with room for plants not among them (the
    /// peaks taken at the plants' mean plus three standard deviations where that is higher).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..=1000))]
    robust: Option<u64>,
    /// How far the robust plants differ from the description: as built against the data
    /// sheet, or left unknown after identification.
    #[arg(long, value_enum, default_value = "as-built", requires = "robust")]
    spread: Spread,
    /// Seed of the first robust plant (the others follow).
    #[arg(long, default_value_t = 1, requires = "robust")]
    plant_seed: u64,
    /// Spread the robust evaluations over every live `octotwin-optimizer worker` of the
    /// cell (found by their liveliness tokens); in this process while none is up.
    #[arg(long, requires = "robust")]
    workers: bool,
    /// Evaluations sent to one worker at once.
    #[arg(long, default_value_t = workers::IN_FLIGHT, requires = "workers")]
    in_flight: usize,
    /// After the search, run the time-optimal (TOPP-RA) timing of the best plan's path,
    /// corrected from the measured currents (up to --max-runs runs), print it against the
    /// search and the bound, and write the faster of the two as the best plan.
    #[arg(long)]
    then_time_optimal: bool,
}

fn main() -> anyhow::Result<()> {
    let _log = init_logging();
    let cli = Cli::parse();
    if let Some(Command::Worker {
        zenoh,
        robot,
        id,
        threads,
    }) = &cli.command
    {
        return worker(zenoh, robot.as_deref(), id.clone(), *threads);
    }
    let args = cli.run;
    let robot = Robot::load_or_reference(args.robot.as_deref())?;
    anyhow::ensure!(
        (0.0..0.5).contains(&args.margin),
        "the margin must be in [0, 0.5)"
    );
    if let Some(Command::Bench) = cli.command {
        let figures = octotwin_optimizer::bench::bench(&robot)?;
        println!("{}", serde_json::to_string(&figures)?);
        return Ok(());
    }
    if let Some(Command::Compare {
        max_runs,
        margin,
        methods,
        perturb,
        nominal,
        embedded,
        workers,
        in_flight,
        zenoh,
    }) = cli.command
    {
        let session = workers
            .then(|| zenoh.open(Component::Optimizer))
            .transpose()?;
        let keys = zenoh.keys()?;
        let workers = session
            .as_ref()
            .map(|s| Workers::new(s, &keys, in_flight, workers::EVAL_TIMEOUT))
            .transpose()?;
        if let Some(w) = &workers {
            w.wait_for(1, Duration::from_secs(2));
        }
        let options = compare::CompareOptions {
            tasks: vec![TaskKind::BShape, TaskKind::PegInHole],
            // The time-optimal rows are always added (`topp` alone, `topp-corrected`).
            methods: if methods.is_empty() {
                Method::ALL
                    .into_iter()
                    .filter(|m| *m != Method::Topp)
                    .collect()
            } else {
                methods
            },
            max_runs,
            margin,
            plants: (nominal || perturb.is_empty())
                .then_some(None)
                .into_iter()
                .chain(perturb.into_iter().map(Some))
                .collect(),
            workers: workers.as_ref(),
            embedded,
        };
        let rows = compare::compare(&robot, &options)?;
        compare::print(&rows, &robot, margin);
        return Ok(());
    }
    let (outcome, retimed) = search(&args, &robot)?;
    print_table(&outcome);
    if let Some(retimed) = &retimed {
        println!("  time-optimal timing of the best path, corrected from measured currents:");
        print_iterations(&retimed.history);
        print_summary(&args, &outcome, retimed);
    }
    let best = [
        outcome.best.as_ref(),
        retimed.as_ref().and_then(|r| r.best.as_ref()),
    ]
    .into_iter()
    .flatten()
    .min_by(|a, b| a.0.duration().total_cmp(&b.0.duration()));
    if let Some((plan, _)) = best {
        std::fs::write(&args.out, serde_json::to_vec_pretty(plan)?)?;
        println!(
            "  best plan ({:.3} s) written to {}",
            plan.duration(),
            args.out.display()
        );
    }
    Ok(())
}

/// The search's first and best p_tot against the time-optimal timing of the same path, each
/// with its gap to the path's bound.
fn print_summary(args: &OptimizeArgs, outcome: &Outcome, retimed: &Retimed) {
    println!("  summary");
    println!("    safe start        {:>7.3} s", outcome.start_p_tot);
    if let Some((plan, record)) = &outcome.best {
        println!(
            "    {:<17} {:>7.3} s in {} runs{}",
            format!("{} rule", args.method.name()),
            plan.duration(),
            outcome.history.len(),
            bound_text(record)
        );
    }
    match &retimed.best {
        Some((plan, record)) => println!(
            "    {:<17} {:>7.3} s in {} runs{}",
            "time-optimal",
            plan.duration(),
            retimed.history.len(),
            bound_text(record)
        ),
        None => println!(
            "    time-optimal      no run within the limits in {} runs ({})",
            retimed.history.len(),
            retimed.reason
        ),
    }
}

/// The optimisation itself: the start plan, the tuner's settings, the cell it runs on; then,
/// with `--then-time-optimal`, the time-optimal timing of the best path on the same cell.
fn search(args: &OptimizeArgs, robot: &Robot) -> anyhow::Result<(Outcome, Option<Retimed>)> {
    let step = args.step.unwrap_or(args.method.default_step());
    anyhow::ensure!(step > 0.0 && step <= 1.0, "the step size must be in (0, 1]");
    anyhow::ensure!(
        args.stop_at_gap.is_none_or(|g| g.is_finite() && g >= 0.0),
        "the gap tolerance must be finite and not negative"
    );
    let mut start = match &args.path {
        Some(file) => tasks::from_json(robot, &std::fs::read_to_string(file)?)?.plan,
        None => {
            anyhow::ensure!(
                args.task != TaskKind::Excitation,
                "the excitation task is for identification, not for optimising: run it with \
                 `octotwin run --task excitation`"
            );
            tasks::build(robot, args.task, 2)?.plan
        }
    };
    start.run_id = fresh_run_id() * 1000;
    let settings = Settings {
        step,
        margin: args.margin,
        max_runs: args.max_runs,
        patience: args.patience,
        tolerance: args.tolerance,
        gap_tolerance: args.stop_at_gap,
        ..Settings::new(args.method)
    };
    let options = LoopOptions {
        journal: Some(&args.journal),
        resume: args.resume,
        progress: true,
    };
    match (args.embedded, args.robust) {
        (false, None) => distributed(args, robot, start, settings, &options),
        (_, Some(k)) if args.workers => {
            let plants = octotwin_optimizer::runner::draw(args.spread, (k, args.plant_seed))?;
            on_workers(args, robot, &plants, (start, settings), &options)
        }
        (_, robust) => {
            let threads = octotwin_optimizer::runner::cores();
            let mut cell = match robust {
                Some(k) => Embedded::drawn(robot, args.spread, (k, args.plant_seed), threads)?,
                None => Embedded::nominal(robot)?,
            };
            let outcome = optimize(&mut cell, robot, start, settings, &options)?;
            let retimed = then_time_optimal(args, &mut cell, robot, &outcome)?;
            Ok((outcome, retimed))
        }
    }
}

/// The time-optimal timing of the search's best path, when asked for and there is one.
fn then_time_optimal(
    args: &OptimizeArgs,
    cell: &mut dyn PlanRunner,
    robot: &Robot,
    outcome: &Outcome,
) -> anyhow::Result<Option<Retimed>> {
    let Some((best, _)) = outcome.best.as_ref().filter(|_| args.then_time_optimal) else {
        return Ok(None);
    };
    let options = RetimeOptions {
        margin: args.margin,
        max_runs: args.max_runs,
        tolerance: args.tolerance,
    };
    retime(cell, robot, best, &options).map(Some)
}

/// An evaluation worker of the cell.
fn worker(
    zenoh: &ZenohArgs,
    robot: Option<&std::path::Path>,
    id: Option<String>,
    threads: usize,
) -> anyhow::Result<()> {
    let robot = Robot::load_or_reference(robot)?;
    let keys = zenoh.keys()?;
    let session = zenoh.open(Component::Worker)?;
    let id = id.unwrap_or_else(|| format!("{}-{}", std::process::id(), fresh_run_id()));
    workers::serve(&session, &keys, &robot, &id, threads)
}

/// The optimiser's session on the cell, its keys and its liveliness token.
fn optimizer_session(
    zenoh: &ZenohArgs,
) -> anyhow::Result<(
    zenoh::Session,
    octotwin_core::Keys,
    zenoh::liveliness::LivelinessToken,
)> {
    let keys = zenoh.keys()?;
    let session = zenoh.open(Component::Optimizer)?;
    let alive = zenoh::Wait::wait(
        session
            .liveliness()
            .declare_token(keys.alive(Component::Optimizer)),
    )
    .map_err(|e| anyhow::anyhow!("liveliness token: {e}"))?;
    Ok((session, keys, alive))
}

/// The robust search with its evaluations on the cell's workers.
fn on_workers(
    args: &OptimizeArgs,
    robot: &Robot,
    plants: &[octotwin_twin::perturb::Perturbation],
    (start, settings): (Plan, Settings),
    options: &LoopOptions,
) -> anyhow::Result<(Outcome, Option<Retimed>)> {
    let (session, keys, _alive) = optimizer_session(&args.zenoh)?;
    let workers = Workers::new(&session, &keys, args.in_flight, workers::EVAL_TIMEOUT)?;
    // Workers already up are in the tokens' history; give it a moment to arrive.
    workers.wait_for(1, Duration::from_secs(2));
    let mut cell = OnWorkers::new(&workers, robot, plants)?;
    let searched = optimize(&mut cell, robot, start, settings, options).and_then(|outcome| {
        let retimed = then_time_optimal(args, &mut cell, robot, &outcome)?;
        Ok((outcome, retimed))
    });
    let t = &cell.tally;
    eprintln!(
        "evaluations: {} on workers {:?}, {} in this process, {} asked again",
        t.remote.values().sum::<usize>(),
        t.remote,
        t.local,
        t.retried
    );
    let _ = zenoh::Wait::wait(session.close());
    searched
}

/// The search on the cell over Zenoh.
fn distributed(
    args: &OptimizeArgs,
    robot: &Robot,
    start: Plan,
    settings: Settings,
    options: &LoopOptions,
) -> anyhow::Result<(Outcome, Option<Retimed>)> {
    let (session, keys, _alive) = optimizer_session(&args.zenoh)?;
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    let mut cell = Distributed {
        client: &client,
        wait: Duration::from_secs_f64(args.wait),
    };
    let searched = optimize(&mut cell, robot, start, settings, options).and_then(|outcome| {
        let retimed = then_time_optimal(args, &mut cell, robot, &outcome)?;
        Ok((outcome, retimed))
    });
    let _ = zenoh::Wait::wait(session.close());
    searched
}

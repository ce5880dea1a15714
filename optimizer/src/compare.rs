//! The comparison bench: every method on every task, and the time-optimal timing of the
//! task's safe path alone and corrected from measured currents ([`crate::retime`]), on a
//! private twin + controller started on this host in lockstep, one table. With workers
//! ([`CompareOptions::workers`]) the runs are evaluations on the cell's workers instead, the
//! rows of a task side by side (each row's runs follow one another), so that every worker
//! has work; with [`CompareOptions::embedded`] they run on a cell embedded in this process
//! (the same records as the lockstep twin's, [`crate::embedded`]). Several plants (the
//! nominal one and perturbation files) give one set of rows each, in one table.

use std::path::PathBuf;
use std::time::Duration;

use octotwin_core::client::{CellClient, fresh_run_id};
use octotwin_core::msg::{Plan, RunRecord};
use octotwin_core::process::{ChildLog, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot, tuning};

use crate::node::{LoopOptions, Outcome, optimize};
use crate::retime::{RetimeOptions, Retimed, retime};
use crate::runner::{Distributed, Embedded, PlanRunner};
use crate::tuner::{Iteration, Method, Settings};
use crate::workers::{OnWorkers, Workers};
use octotwin_twin::perturb::Perturbation;

/// One line of the comparison: an optimiser method or a time-optimal timing on one task.
pub struct Row {
    /// Task.
    pub task: TaskKind,
    /// The plant: `nominal`, or the perturbation file's stem.
    pub plant: String,
    /// Method name (`topp`: the time-optimal timing alone; `topp-corrected`: corrected from
    /// the measured currents).
    pub method: String,
    /// Executed duration of the safe start, s.
    pub start_p_tot: f64,
    /// Every run.
    pub history: Vec<Iteration>,
    /// Fastest plan within every limit and its record.
    pub best: Option<(Plan, RunRecord)>,
    /// Wall time.
    pub wall: Duration,
}

impl Row {
    fn of_outcome(task: TaskKind, o: Outcome) -> Row {
        Row {
            task,
            plant: String::new(),
            method: o.settings.method.name().into(),
            start_p_tot: o.start_p_tot,
            history: o.history,
            best: o.best,
            wall: o.wall,
        }
    }

    fn of_retimed(task: TaskKind, method: &str, start_p_tot: f64, r: Retimed) -> Row {
        Row {
            task,
            plant: String::new(),
            method: method.into(),
            start_p_tot,
            history: r.history,
            best: r.best,
            wall: r.wall,
        }
    }
}

/// What to compare, and on which plant.
pub struct CompareOptions<'w> {
    /// Tasks, in order.
    pub tasks: Vec<TaskKind>,
    /// Optimiser methods (the time-optimal rows are always added).
    pub methods: Vec<Method>,
    /// Most runs per method.
    pub max_runs: u32,
    /// Safety margin below the limits.
    pub margin: f64,
    /// The plants, in order: `None` the nominal one, a perturbation file for the twin
    /// otherwise (the plant then differs from the description the controller, the
    /// optimiser and the time-optimal timings use).
    pub plants: Vec<Option<PathBuf>>,
    /// Evaluate on these workers (embedded cells of the same plant) instead of on a private
    /// lockstep twin.
    pub workers: Option<&'w Workers>,
    /// Run on a cell embedded in this process instead of a private lockstep twin.
    pub embedded: bool,
}

/// The name of a plant in the tables: `nominal` or the perturbation file's stem.
pub fn plant_name(plant: Option<&std::path::Path>) -> String {
    plant
        .and_then(|p| p.file_stem())
        .map_or("nominal".into(), |s| s.to_string_lossy().into_owned())
}

/// Runs every method and both time-optimal timings on every task and plant and returns the
/// rows (plant-major, then task-major).
pub fn compare(robot: &Robot, options: &CompareOptions) -> anyhow::Result<Vec<Row>> {
    let mut rows = Vec::new();
    for plant in &options.plants {
        let name = plant_name(plant.as_deref());
        let mut plant_rows = compare_on(robot, options, plant.as_deref())?;
        plant_rows.iter_mut().for_each(|r| r.plant = name.clone());
        rows.extend(plant_rows);
    }
    Ok(rows)
}

/// The rows of one plant, on the cell the options ask for.
fn compare_on(
    robot: &Robot,
    options: &CompareOptions,
    plant: Option<&std::path::Path>,
) -> anyhow::Result<Vec<Row>> {
    let perturbation = || match plant {
        Some(file) => Perturbation::load(file),
        None => Ok(Perturbation::default()),
    };
    if let Some(workers) = options.workers {
        return on_workers(workers, robot, options, &perturbation()?);
    }
    if options.embedded {
        let mut cell = Embedded::new(robot, &[perturbation()?], 1)?;
        return rows_on(&mut cell, robot, options);
    }
    on_lockstep(robot, options, plant)
}

/// The rows of one plant (`perturb`: its file) on a private lockstep twin and controller.
fn on_lockstep(
    robot: &Robot,
    options: &CompareOptions,
    perturb: Option<&std::path::Path>,
) -> anyhow::Result<Vec<Row>> {
    let dir = std::env::temp_dir().join(format!("octotwin-compare-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let cell = format!("compare{}", std::process::id());
    let twin_args = match perturb {
        Some(file) => vec![
            "--perturb".into(),
            std::fs::canonicalize(file)?.display().to_string(),
        ],
        None => vec![],
    };
    let local = spawn_local(
        &cell,
        &[
            ("octotwin-twin", twin_args),
            ("octotwin-controller", vec![]),
        ],
        &dir,
        ChildLog::Silent,
    )?;
    let args = ZenohArgs::endpoints(&cell, &[], &local.endpoints);
    let session = args.open(Component::Launcher)?;
    let keys = args.keys()?;
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    let mut cell = Distributed {
        client: &client,
        wait: Duration::from_secs(20),
    };
    let rows = rows_on(&mut cell, robot, options);
    let _ = zenoh::Wait::wait(session.close());
    drop(local);
    let _ = std::fs::remove_dir_all(&dir);
    rows
}

/// Every method, then the time-optimal rows, of every task, one after another on `cell`.
fn rows_on(
    cell: &mut dyn PlanRunner,
    robot: &Robot,
    options: &CompareOptions,
) -> anyhow::Result<Vec<Row>> {
    let mut rows = Vec::new();
    for &task in &options.tasks {
        let first = rows.len();
        for &method in &options.methods {
            rows.push(method_row(cell, robot, task, method, options)?);
        }
        // The time-optimal timing of the task's safe path, and of the fastest path an
        // optimiser method found (its geometry depends on its timing).
        let safe = tasks::build(robot, task, 2)?.plan;
        let start_p_tot = safe.p_tot();
        let best = best_plan(&rows[first..]);
        for (path, plan) in [("", Some(safe)), (" on best", best)] {
            if let Some(plan) = plan {
                rows.extend(topp_rows(
                    cell,
                    robot,
                    task,
                    (&plan, start_p_tot),
                    path,
                    options,
                )?);
            }
        }
    }
    Ok(rows)
}

/// [`compare`] on `workers`: per task, the methods' rows side by side, then the time-optimal
/// rows of the safe path and of the best path found, side by side.
fn on_workers(
    workers: &Workers,
    robot: &Robot,
    options: &CompareOptions,
    plant: &Perturbation,
) -> anyhow::Result<Vec<Row>> {
    let side_by_side = |jobs: Vec<Job<'_>>| -> anyhow::Result<Vec<Row>> {
        std::thread::scope(|scope| {
            let threads: Vec<_> = jobs
                .into_iter()
                .map(|job| {
                    let plant = std::slice::from_ref(plant);
                    scope.spawn(move || job(&mut OnWorkers::new(workers, robot, plant)?))
                })
                .collect();
            let mut rows = Vec::new();
            for t in threads {
                rows.extend(t.join().unwrap_or_else(|p| std::panic::resume_unwind(p))?);
            }
            Ok(rows)
        })
    };
    let mut rows = Vec::new();
    for &task in &options.tasks {
        let methods = options.methods.iter().map(|&method| -> Job<'_> {
            Box::new(move |cell| Ok(vec![method_row(cell, robot, task, method, options)?]))
        });
        let first = rows.len();
        rows.extend(side_by_side(methods.collect())?);
        let safe = tasks::build(robot, task, 2)?.plan;
        let start_p_tot = safe.p_tot();
        let best = best_plan(&rows[first..]);
        let timings = [("", Some(safe)), (" on best", best)]
            .into_iter()
            .filter_map(|(path, plan)| {
                let plan = plan?;
                Some(Box::new(move |cell: &mut OnWorkers<'_>| {
                    topp_rows(cell, robot, task, (&plan, start_p_tot), path, options)
                }) as Job<'_>)
            });
        rows.extend(side_by_side(timings.collect())?);
    }
    Ok(rows)
}

/// Rows made on one cell of workers.
type Job<'a> = Box<dyn FnOnce(&mut OnWorkers<'_>) -> anyhow::Result<Vec<Row>> + Send + 'a>;

/// The fastest plan an optimiser row found.
fn best_plan(rows: &[Row]) -> Option<Plan> {
    rows.iter()
        .filter_map(|r| r.best.as_ref().map(|(p, _)| p))
        .min_by(|a, b| a.duration().total_cmp(&b.duration()))
        .cloned()
}

/// One optimiser method on one task from the safe start.
fn method_row(
    cell: &mut dyn PlanRunner,
    robot: &Robot,
    task: TaskKind,
    method: Method,
    options: &CompareOptions,
) -> anyhow::Result<Row> {
    let mut start = tasks::build(robot, task, 2)?.plan;
    start.run_id = fresh_run_id() * 1000;
    let settings = Settings {
        margin: options.margin,
        max_runs: options.max_runs,
        ..Settings::new(method)
    };
    let loop_options = LoopOptions {
        journal: None,
        resume: false,
        progress: false,
    };
    let outcome = optimize(cell, robot, start, settings, &loop_options)?;
    eprintln!(
        "{task:?} {}: {} runs, best p_tot {:?}",
        method.name(),
        outcome.history.len(),
        outcome.best.as_ref().map(|(p, _)| p.p_tot())
    );
    Ok(Row::of_outcome(task, outcome))
}

/// The time-optimal timing of `plan`'s path alone and corrected run after run; the rows'
/// start is the task's safe plan (`start_p_tot`), as for every row of the task.
fn topp_rows(
    cell: &mut dyn PlanRunner,
    robot: &Robot,
    task: TaskKind,
    (plan, start_p_tot): (&Plan, f64),
    path: &str,
    options: &CompareOptions,
) -> anyhow::Result<Vec<Row>> {
    let mut start = plan.clone();
    start.label = format!("{task:?}{path}");
    let mut rows = Vec::new();
    for (name, runs) in [("topp", 1), ("topp-corrected", options.max_runs)] {
        let retime_options = RetimeOptions {
            margin: options.margin,
            max_runs: runs,
            tolerance: tuning::TOLERANCE,
        };
        let retimed = retime(cell, robot, &start, &retime_options)?;
        eprintln!(
            "{task:?} {name}{path}: {} runs, best {:?}",
            retimed.history.len(),
            retimed.best.as_ref().map(|(p, _)| p.duration())
        );
        rows.push(Row::of_retimed(
            task,
            &format!("{name}{path}"),
            start_p_tot,
            retimed,
        ));
    }
    Ok(rows)
}

/// Cartesian accuracy of a record as the table shows it: worst stroke and corner error and
/// the lowest TCP height reached, in mm.
fn accuracy_cells(record: &RunRecord) -> [String; 3] {
    match &record.tcp_accuracy {
        Some(a) => [
            format!("{:.2}", a.worst_stroke() * 1e3),
            format!("{:.2}", a.worst_corner() * 1e3),
            format!(
                "{:.1}",
                a.lowest.iter().fold(f64::INFINITY, |m, z| m.min(*z)) * 1e3
            ),
        ],
        None => ["–".into(), "–".into(), "–".into()],
    }
}

/// Time-optimal bound of `plan`'s path (TOPP-RA, 1000 grid points, the optimiser's margin)
/// and the gap p_tot / bound − 1, as table cells.
fn bound_cells(robot: &Robot, plan: &Plan, margin: f64) -> [String; 2] {
    let limits = octotwin_topp::Limits {
        margin,
        ..Default::default()
    };
    match octotwin_topp::plan_bound(robot, plan, &limits, 1000) {
        Ok(b) => [
            format!("{:.3}", b.seconds),
            format!("{:.1} %", 100.0 * (plan.duration() / b.seconds - 1.0)),
        ],
        Err(e) => {
            eprintln!("no bound for {}: {e}", plan.label);
            ["–".into(), "–".into()]
        }
    }
}

/// Prints the comparison as a Markdown table, one line per task, plant and method.
pub fn print(rows: &[Row], robot: &Robot, margin: f64) {
    println!(
        "| task | plant | method | runs | start p_tot [s] | best p_tot [s] | best of any method [s] | bound [s] | gap | peak current / limit | peak velocity / limit | worst stroke [mm] | worst corner [mm] | lowest TCP [mm] | max tracking error [mrad] | runs over a limit | trips | wall [s] |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for row in rows {
        let best_any = rows
            .iter()
            .filter(|r| r.task == row.task && r.plant == row.plant)
            .filter_map(|r| r.best.as_ref().map(|(p, _)| p.duration()))
            .fold(f64::INFINITY, f64::min);
        let dash = || "–".to_string();
        let (best, [bound, gap]) = match &row.best {
            Some((p, _)) => (
                format!("{:.3}", p.duration()),
                bound_cells(robot, p, margin),
            ),
            None => (dash(), [dash(), dash()]),
        };
        let (cr, vr, [stroke, corner, lowest], tracking) = match &row.best {
            Some((_, r)) => (
                format!("{:.3}", r.worst_current_ratio),
                format!("{:.3}", r.worst_velocity_ratio),
                accuracy_cells(r),
                format!(
                    "{:.2}",
                    1e3 * r.max_error.iter().fold(0.0f64, |m, e| m.max(*e))
                ),
            ),
            None => (dash(), dash(), [dash(), dash(), dash()], dash()),
        };
        println!(
            "| {:?} | {} | {} | {} | {:.3} | {} | {:.3} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} |",
            row.task,
            row.plant,
            row.method,
            row.history.len(),
            row.start_p_tot,
            best,
            best_any,
            bound,
            gap,
            cr,
            vr,
            stroke,
            corner,
            lowest,
            tracking,
            row.history.iter().filter(|i| !i.accepted).count(),
            row.history.iter().filter(|i| i.tripped).count(),
            row.wall.as_secs_f64()
        );
    }
}

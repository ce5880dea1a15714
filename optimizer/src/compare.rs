//! The comparison bench: every method on every task, and the time-optimal timing of the
//! task's safe path alone and corrected from measured currents ([`crate::retime`]), on a
//! private twin + controller started on this host in lockstep, one table.

use std::time::Duration;

use octotwin_core::client::{CellClient, fresh_run_id};
use octotwin_core::msg::{Plan, RunRecord};
use octotwin_core::process::{ChildLog, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot, tuning};

use crate::cell::{Cell, Distributed};
use crate::node::{LoopOptions, Outcome, optimize};
use crate::retime::{RetimeOptions, Retimed, retime};
use crate::tuner::{Iteration, Method, Settings};

/// One line of the comparison: an optimiser method or a time-optimal timing on one task.
pub struct Row {
    /// Task.
    pub task: TaskKind,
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
            method: method.into(),
            start_p_tot,
            history: r.history,
            best: r.best,
            wall: r.wall,
        }
    }
}

/// What to compare, and on which plant.
pub struct CompareOptions {
    /// Tasks, in order.
    pub tasks: Vec<TaskKind>,
    /// Optimiser methods (the time-optimal rows are always added).
    pub methods: Vec<Method>,
    /// Most runs per method.
    pub max_runs: u32,
    /// Safety margin below the limits.
    pub margin: f64,
    /// A perturbation file for the twin: the plant then differs from the description the
    /// controller, the optimiser and the time-optimal timings use.
    pub perturb: Option<std::path::PathBuf>,
}

/// Runs every method and both time-optimal timings on every task and returns the rows
/// (task-major).
pub fn compare(robot: &Robot, options: &CompareOptions) -> anyhow::Result<Vec<Row>> {
    let CompareOptions {
        tasks: tasks_,
        methods,
        perturb,
        ..
    } = options;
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
    let mut rows = Vec::new();
    for &task in tasks_ {
        let first = rows.len();
        for &method in methods {
            rows.push(method_row(&mut cell, robot, task, method, options)?);
        }
        // The time-optimal timing of the task's safe path, and of the fastest path an
        // optimiser method found (its geometry depends on its timing).
        let safe = tasks::build(robot, task, 2)?.plan;
        let start_p_tot = safe.p_tot();
        let best = rows[first..]
            .iter()
            .filter_map(|r| r.best.as_ref().map(|(p, _)| p))
            .min_by(|a, b| a.duration().total_cmp(&b.duration()))
            .cloned();
        for (path, plan) in [("", Some(safe)), (" on best", best)] {
            if let Some(plan) = plan {
                rows.extend(topp_rows(
                    &mut cell,
                    robot,
                    task,
                    (&plan, start_p_tot),
                    path,
                    options,
                )?);
            }
        }
    }
    let _ = zenoh::Wait::wait(session.close());
    drop(local);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(rows)
}

/// One optimiser method on one task from the safe start.
fn method_row(
    cell: &mut dyn Cell,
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
    cell: &mut dyn Cell,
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
            format!("{:.0} %", 100.0 * (plan.duration() / b.seconds - 1.0)),
        ],
        Err(e) => {
            eprintln!("no bound for {}: {e}", plan.label);
            ["–".into(), "–".into()]
        }
    }
}

/// Prints the comparison as a Markdown table.
pub fn print(rows: &[Row], robot: &Robot, margin: f64) {
    println!(
        "| task | method | runs | start p_tot [s] | best p_tot [s] | best of any method [s] | bound [s] | gap | current margin | velocity margin | worst stroke [mm] | worst corner [mm] | lowest TCP [mm] | max tracking error [mrad] | runs over a limit | trips | wall [s] |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for row in rows {
        let best_any = rows
            .iter()
            .filter(|r| r.task == row.task)
            .filter_map(|r| r.best.as_ref().map(|(p, _)| p.duration()))
            .fold(f64::INFINITY, f64::min);
        let o = row;
        let dash = || "–".to_string();
        let (best, [bound, gap]) = match &o.best {
            Some((p, _)) => (
                format!("{:.3}", p.duration()),
                bound_cells(robot, p, margin),
            ),
            None => (dash(), [dash(), dash()]),
        };
        let (cm, vm, [stroke, corner, lowest], tracking) = match &o.best {
            Some((_, r)) => (
                format!("{:.1} %", 100.0 * (1.0 - r.worst_current_ratio)),
                format!("{:.1} %", 100.0 * (1.0 - r.worst_velocity_ratio)),
                accuracy_cells(r),
                format!(
                    "{:.2}",
                    1e3 * r.max_error.iter().fold(0.0f64, |m, e| m.max(*e))
                ),
            ),
            None => (dash(), dash(), [dash(), dash(), dash()], dash()),
        };
        println!(
            "| {:?} | {} | {} | {:.3} | {} | {:.3} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} |",
            row.task,
            o.method,
            o.history.len(),
            o.start_p_tot,
            best,
            best_any,
            bound,
            gap,
            cm,
            vm,
            stroke,
            corner,
            lowest,
            tracking,
            o.history.iter().filter(|i| !i.accepted).count(),
            o.history.iter().filter(|i| i.tripped).count(),
            o.wall.as_secs_f64()
        );
    }
}

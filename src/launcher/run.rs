//! `octotwin run`: submits one plan (a task's safe plan, a plan file, or a joint-space path
//! file) to a running controller, waits for its record and prints a summary.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use octotwin_core::client::{CellClient, fresh_run_id, read_plan};
use octotwin_core::msg::{RunOutcome, RunRecord};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, Task, TaskKind};
use octotwin_core::{Component, Robot};

/// Options of `octotwin run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// A built-in task, run with its safe slow timing.
    #[arg(long, value_enum, conflicts_with_all = ["plan", "path"])]
    pub task: Option<TaskKind>,
    /// A plan file (JSON, the `{p}/plan` format).
    #[arg(long, conflicts_with = "path")]
    pub plan: Option<PathBuf>,
    /// A joint-space path file: `{"via": [[8]…]}`, times optional.
    #[arg(long)]
    pub path: Option<PathBuf>,
    /// Cycles of the repeatability task (ISO 9283: 30).
    #[arg(long, default_value_t = 30)]
    pub cycles: usize,
    /// How long to wait for the controller to appear, s.
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
    /// Print the whole record as JSON instead of the summary.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let robot = Robot::load_or_reference(args.robot.as_deref())?;
    let mut task = match (&args.task, &args.plan, &args.path) {
        (Some(TaskKind::Excitation), _, _) => {
            let opts = octotwin_core::excitation::ExcitationOptions::default();
            let (task, e) = octotwin_core::excitation::build(&robot, &opts)?;
            // On stderr: `--json` keeps stdout for the record.
            eprintln!(
                "excitation: {} periods of {} s; condition number of the base regressor {:.1} \
                 (left), {:.1} (right); peak speed {:.2} of S_limit, nominal peak current {:.2} \
                 of D_limit",
                opts.periods,
                opts.period,
                e.condition[0],
                e.condition[1],
                e.speed_ratio,
                e.current_ratio
            );
            task
        }
        (Some(kind), _, _) => tasks::build(&robot, *kind, args.cycles)?,
        (None, Some(file), _) => Task {
            plan: read_plan(file)?,
            iso: None,
        },
        (None, None, Some(file)) => tasks::from_json(&robot, &std::fs::read_to_string(file)?)?,
        _ => anyhow::bail!("give --task, --plan or --path"),
    };
    if task.plan.run_id == 0 {
        task.plan.run_id = fresh_run_id();
    }
    let keys = args.zenoh.keys()?;
    let session = args.zenoh.open(Component::Launcher)?;
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    let wait = Duration::from_secs_f64(args.wait);
    client.wait_for(Component::Controller, wait)?;
    let record = client.run(&task.plan)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&record)?);
    } else {
        print_summary(&record);
        if let Some(layout) = &task.iso {
            print_iso(&tasks::iso9283_report(&robot, layout, &record)?);
        }
    }
    let _ = zenoh::Wait::wait(session.close());
    match record.outcome {
        RunOutcome::Completed => Ok(()),
        other => anyhow::bail!("run {} ended {other:?}", record.run_id),
    }
}

/// Prints a record's summary: outcome, times, peak ratios, errors.
pub(super) fn print_summary(r: &RunRecord) {
    let max = |v: &[f64]| v.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    println!("run {} ({}): {:?}", r.run_id, r.label, r.outcome);
    println!(
        "  p_tot planned {:.3} s, settled after {:.3} s",
        r.planned_p_tot, r.achieved_p_tot
    );
    println!(
        "  worst current ratio {:.3}, worst velocity ratio {:.3}",
        r.worst_current_ratio, r.worst_velocity_ratio
    );
    println!(
        "  max tracking error {:.5} rad, final error {:.5} rad",
        max(&r.max_error),
        max(&r.final_error)
    );
    if let Some([l, rt]) = r.tcp_path_error {
        println!("  TCP path error left {:.4} m, right {:.4} m", l, rt);
    }
    if let Some(acc) = &r.tcp_accuracy {
        println!(
            "  TCP accuracy: worst stroke {:.3} mm over {} strokes, worst corner {:.3} mm over {} corners, lowest TCP {:.4} / {:.4} m",
            acc.worst_stroke() * 1e3,
            acc.strokes.len(),
            acc.worst_corner() * 1e3,
            acc.corners.len(),
            acc.lowest[0],
            acc.lowest[1]
        );
    }
    if let Some(t) = &r.trip {
        println!(
            "  TRIP at {:.3} s: joint {} {:?} {:.3} over {:.3}",
            t.time,
            t.joint + 1,
            t.kind,
            t.value,
            t.level
        );
    }
    if let Some(reason) = &r.reason {
        println!("  reason: {reason}");
    }
}

/// Prints the ISO 9283 pose characteristics of a repeatability run.
pub(super) fn print_iso(reports: &[tasks::PoseReport]) {
    println!("ISO 9283 pose characteristics (TCP by forward kinematics of the encoders):");
    println!("  arm    pose  attempts  AP_p [mm]  RP_l [mm]");
    for p in reports {
        println!(
            "  {:<6} P{}    {:>8}  {:>9.4}  {:>9.4}",
            p.arm.name(),
            p.pose,
            p.attempts,
            p.accuracy * 1e3,
            p.repeatability * 1e3
        );
    }
}

//! `octotwin`: the launcher and one-shot commands.
//!
//! `octotwin run` submits one plan (a task's safe plan, a plan file, or a joint-space path
//! file) to a running controller, waits for its record and prints a summary.

mod launcher;

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand, ValueEnum};
use octotwin_core::client::{CellClient, fresh_run_id, read_plan};
use octotwin_core::msg::{RunOutcome, RunRecord};
use octotwin_core::process::{ChildLog, LocalCell};
use octotwin_core::session::{ZenohArgs, init_logging_with};
use octotwin_core::tasks::{self, Task, TaskKind};
use octotwin_core::{Component, Robot};

/// octotwin: distributed digital twin of an eight-joint dual-arm robot.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one plan on a running twin + controller and print its record's summary.
    Run(RunArgs),
    /// Measure loop latency, real-time jitter, physics speed, end-to-end time and scaling
    /// on this host; prints a Markdown table.
    Bench(launcher::bench::BenchOptions),
    /// Keep one CPU busy until killed: the soak's load (internal).
    #[command(hide = true)]
    Load,
    /// Echo peer of the bench's Zenoh ping-pong (internal).
    #[command(hide = true)]
    Echo {
        /// Cell name.
        #[arg(long)]
        cell: String,
        /// Endpoint to listen on.
        #[arg(long)]
        listen: String,
        /// Low-latency transport.
        #[arg(long)]
        low_latency: bool,
    },
    /// Start twin, controller, viewer and optimiser on this host, optimise a task to
    /// convergence and save the recording (`octotwin-demo.rrd`) and its report beside it.
    Demo(DemoArgs),
    /// Write an HTML report (SVG plots) of an optimisation from its runs directory and
    /// journal: track records of the first and the best run, progress, TCP paths, table.
    Report(ReportArgs),
    /// Serve a web page of every cell on the network (found by liveliness): components up,
    /// current and last run, shadow alarms, viewer links; read-only.
    Fleet(launcher::fleet::FleetArgs),
}

#[derive(Args, Debug)]
struct ReportArgs {
    /// The controller's runs directory (`run-N.json` + `run-N.csv`).
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// The optimiser's journal (JSON lines).
    #[arg(long, default_value = "optimizer-journal.jsonl")]
    journal: PathBuf,
    /// Where to write the report.
    #[arg(long, default_value = "octotwin-report.html")]
    out: PathBuf,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    robot: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct DemoArgs {
    /// Task: b-shape and peg-in-hole are optimised; repeatability runs its ISO 9283 test.
    #[arg(long, value_enum, default_value = "b-shape")]
    task: TaskKind,
    /// Optimiser method (paper: the fewest runs to the best B-shape, see the comparison).
    #[arg(long, default_value = "paper")]
    method: String,
    /// Most optimiser runs.
    #[arg(long, default_value_t = octotwin_core::tuning::MAX_RUNS)]
    max_runs: u32,
    /// Cycles of the repeatability task.
    #[arg(long, default_value_t = 30)]
    cycles: usize,
    /// Where to save the recording.
    #[arg(long, default_value = "octotwin-demo.rrd")]
    save: PathBuf,
    /// Watch live in a spawned rerun viewer instead of saving.
    #[arg(long)]
    spawn: bool,
    /// Show the components', the optimiser's and Zenoh's info logs (default: errors only,
    /// unless `RUST_LOG` is set).
    #[arg(long)]
    verbose: bool,
}

#[derive(Args, Debug)]
struct RunArgs {
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// A built-in task, run with its safe slow timing.
    #[arg(long, value_enum, conflicts_with_all = ["plan", "path"])]
    task: Option<TaskKind>,
    /// A plan file (JSON, the `{p}/plan` format).
    #[arg(long, conflicts_with = "path")]
    plan: Option<PathBuf>,
    /// A joint-space path file: `{"via": [[8]…]}`, times optional.
    #[arg(long)]
    path: Option<PathBuf>,
    /// Cycles of the repeatability task (ISO 9283: 30).
    #[arg(long, default_value_t = 30)]
    cycles: usize,
    /// How long to wait for the controller to appear, s.
    #[arg(long, default_value_t = 10.0)]
    wait: f64,
    /// Print the whole record as JSON instead of the summary.
    #[arg(long)]
    json: bool,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // The demo's output is its story: nobody's log lines unless --verbose (or RUST_LOG).
    let quiet = matches!(&cli.command, Command::Demo(a) if !a.verbose);
    let _log = init_logging_with(if quiet { "error" } else { "info" });
    match cli.command {
        Command::Run(args) => run(args),
        Command::Demo(args) => demo(args),
        Command::Report(args) => {
            let robot = Robot::load_or_reference(args.robot.as_deref())?;
            report(&args.runs, &args.journal, &robot, &args.out)
        }
        Command::Bench(options) => launcher::bench::bench(&options),
        Command::Fleet(args) => launcher::fleet::serve::run(&args),
        Command::Load => launcher::realtime::busy(),
        Command::Echo {
            cell,
            listen,
            low_latency,
        } => launcher::bench::echo(&cell, &listen, low_latency),
    }
}

/// The demo's optimiser journal, in the working directory.
const DEMO_JOURNAL: &str = "octotwin-demo-journal.jsonl";
/// The demo's best plan, in the working directory.
const DEMO_BEST_PLAN: &str = "octotwin-demo-best-plan.json";

fn demo(args: DemoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.task != TaskKind::Excitation,
        "the excitation task is for identification, not for the demo's optimisation: run it \
         with `octotwin run --task excitation`"
    );
    let cell = format!("demo{}", std::process::id());
    let dir = std::env::current_dir()?;
    let sink = if args.spawn {
        vec!["--spawn".to_string()]
    } else {
        vec!["--save".to_string(), args.save.display().to_string()]
    };
    let viewer_args = [sink, vec!["--exit-with".into(), "controller".into()]].concat();
    // Seeded sensor noise for the repeatability test, so its figures mean something; the
    // optimisation demo runs noise-free so that its convergence is reproducible.
    let twin_args = if args.task == TaskKind::Repeatability {
        vec!["--noise-seed".to_string(), "1".to_string()]
    } else {
        vec![]
    };
    let components = [
        ("octotwin-twin", twin_args),
        ("octotwin-controller", vec![]),
        ("octotwin-viewer", viewer_args),
    ];
    let log = if args.verbose {
        ChildLog::Inherit
    } else {
        ChildLog::Errors
    };
    let mut local = octotwin_core::process::spawn_local(&cell, &components, &dir, log)?;
    let zenoh = ZenohArgs::endpoints(&cell, &[], &local.endpoints);
    let keys = zenoh.keys()?;
    let session = zenoh.open(Component::Launcher)?;
    let client = CellClient {
        session: &session,
        keys: &keys,
    };
    for c in [Component::Twin, Component::Controller, Component::Viewer] {
        client.wait_for(c, Duration::from_secs(30))?;
    }
    let robot = Robot::reference();
    if args.task == TaskKind::Repeatability {
        let mut task = tasks::build(&robot, args.task, args.cycles)?;
        task.plan.run_id = fresh_run_id();
        let record = client.run(&task.plan)?;
        print_summary(&record);
        if let Some(layout) = &task.iso {
            print_iso(&tasks::iso9283_report(&robot, layout, &record)?);
        }
    } else {
        optimise_and_report(&args, &cell, &mut local, &robot)?;
    }
    // Stop the controller: the viewer (--exit-with controller) then finishes the file.
    local.stop("octotwin-controller");
    let viewer = local
        .child("octotwin-viewer")
        .ok_or_else(|| anyhow::anyhow!("the viewer was not started"))?;
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while viewer.try_wait()?.is_none() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = zenoh::Wait::wait(session.close());
    if !args.spawn {
        println!(
            "recording saved to {} (open it with `rerun {}`, rerun 0.36.3)",
            args.save.display(),
            args.save.display()
        );
    }
    if args.task != TaskKind::Repeatability {
        println!(
            "other update rules: `octotwin demo --method sqrt` or `--method model`; all of them \
             on both tasks and on perturbed plants: `octotwin-optimizer compare`"
        );
    }
    Ok(())
}

/// The demo's optimisation: the optimiser binary on the demo's cell (stopped if a component
/// of the cell exits first), then the report of its runs and journal beside the recording.
fn optimise_and_report(
    args: &DemoArgs,
    cell: &str,
    local: &mut LocalCell,
    robot: &Robot,
) -> anyhow::Result<()> {
    let task = args
        .task
        .to_possible_value()
        .map(|v| v.get_name().to_string())
        .unwrap_or_default();
    let optimizer = octotwin_core::process::sibling_binary("octotwin-optimizer")?;
    let mut cmd = std::process::Command::new(optimizer);
    cmd.args(["--cell", cell, "--task", &task, "--method", &args.method])
        .args(["--max-runs", &args.max_runs.to_string()])
        .args(["--journal", DEMO_JOURNAL, "--out", DEMO_BEST_PLAN])
        // The seed's method first, then the fastest: the time-optimal timing of its path.
        .arg("--then-time-optimal");
    for e in &local.endpoints {
        cmd.args(["-e", e]);
    }
    if !args.verbose {
        ChildLog::Errors.apply(&mut cmd);
    }
    let status = launcher::supervise::run_beside(cmd, local)?;
    anyhow::ensure!(status.success(), "the optimiser failed");
    report(
        std::path::Path::new("runs"),
        std::path::Path::new(DEMO_JOURNAL),
        robot,
        &args.save.with_extension("html"),
    )?;
    Ok(())
}

/// Writes the report, says on stderr what could not be read and prints the report's path.
fn report(
    runs: &std::path::Path,
    journal: &std::path::Path,
    robot: &Robot,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    let problems = launcher::report::write_report(runs, journal, robot, out)?;
    for p in &problems {
        eprintln!("report: {p}");
    }
    println!("report written to {}", out.display());
    Ok(())
}

fn run(args: RunArgs) -> anyhow::Result<()> {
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

fn print_summary(r: &RunRecord) {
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

fn print_iso(reports: &[tasks::PoseReport]) {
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

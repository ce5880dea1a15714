//! `octotwin demo`: twin, controller, viewer and optimiser on this host; the task
//! optimised to convergence with the seed's method, then timed time-optimally; the
//! recording and its report saved.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, ValueEnum};
use octotwin_core::client::{CellClient, fresh_run_id};
use octotwin_core::process::{ChildLog, LocalCell};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot};

use super::run::{print_iso, print_summary};

/// Options of `octotwin demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Task: b-shape and peg-in-hole are optimised; repeatability runs its ISO 9283 test.
    #[arg(long, value_enum, default_value = "b-shape")]
    pub task: TaskKind,
    /// Optimiser method (paper: the fewest runs to the best B-shape, see the comparison).
    #[arg(long, default_value = "paper")]
    pub method: String,
    /// Most optimiser runs.
    #[arg(long, default_value_t = octotwin_core::tuning::MAX_RUNS)]
    pub max_runs: u32,
    /// Cycles of the repeatability task.
    #[arg(long, default_value_t = 30)]
    pub cycles: usize,
    /// Where to save the recording.
    #[arg(long, default_value = "octotwin-demo.rrd")]
    pub save: PathBuf,
    /// Watch live in a spawned rerun viewer instead of saving.
    #[arg(long)]
    pub spawn: bool,
    /// Show the components', the optimiser's and Zenoh's info logs (default: errors only,
    /// unless `RUST_LOG` is set).
    #[arg(long)]
    pub verbose: bool,
}

/// The demo's optimiser journal, in the working directory.
const DEMO_JOURNAL: &str = "octotwin-demo-journal.jsonl";
/// The demo's best plan, in the working directory.
const DEMO_BEST_PLAN: &str = "octotwin-demo-best-plan.json";

pub fn demo(args: DemoArgs) -> anyhow::Result<()> {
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
    let status = super::supervise::run_beside(cmd, local)?;
    anyhow::ensure!(status.success(), "the optimiser failed");
    super::report::write_and_say(
        std::path::Path::new("runs"),
        std::path::Path::new(DEMO_JOURNAL),
        robot,
        &args.save.with_extension("html"),
    )?;
    Ok(())
}

//! `octotwin`: the launcher's command line. Each subcommand is implemented in a module of
//! [`launcher`].

mod launcher;

use clap::{Parser, Subcommand};
use octotwin_core::Robot;
use octotwin_core::session::init_logging_with;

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
    Run(launcher::run::RunArgs),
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
    Demo(launcher::demo::DemoArgs),
    /// Write an HTML report (SVG plots) of an optimisation from its runs directory and
    /// journal: track records of the first and the best run, progress, TCP paths, table.
    Report(launcher::report::ReportArgs),
    /// Serve a web page of every cell on the network (found by liveliness): components up,
    /// current and last run, shadow alarms, viewer links; read-only.
    Fleet(launcher::fleet::FleetArgs),
    /// Run a Zenoh router (the workspace's zenoh, in router mode) from a JSON5
    /// configuration file of `zenohd`'s format, with its authentication and access control.
    Router(launcher::router::RouterArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // The demo's output is its story: nobody's log lines unless --verbose (or RUST_LOG).
    let quiet = matches!(&cli.command, Command::Demo(a) if !a.verbose);
    let _log = init_logging_with(if quiet { "error" } else { "info" });
    match cli.command {
        Command::Run(args) => launcher::run::run(args),
        Command::Demo(args) => launcher::demo::demo(args),
        Command::Report(args) => {
            let robot = Robot::load_or_reference(args.robot.as_deref())?;
            launcher::report::write_and_say(&args.runs, &args.journal, &robot, &args.out)
        }
        Command::Bench(options) => launcher::bench::bench(&options),
        Command::Fleet(args) => launcher::fleet::serve::run(&args),
        Command::Router(args) => launcher::router::run(&args),
        Command::Load => launcher::realtime_bench::busy(),
        Command::Echo {
            cell,
            listen,
            low_latency,
        } => launcher::bench::echo(&cell, &listen, low_latency),
    }
}

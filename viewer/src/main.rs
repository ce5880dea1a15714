//! `octotwin-viewer`: the rerun bridge (see the crate docs).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use octotwin::session::{ZenohArgs, init_logging};
use octotwin::{Component, Robot};
use octotwin_viewer::bridge::Bridge;

/// Rerun bridge of an octotwin cell: 3D arms and track records, live or to `.rrd`.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Save the recording to this `.rrd` file.
    #[arg(long)]
    save: Option<PathBuf>,
    /// Spawn a local rerun viewer (needs the `rerun` binary on PATH).
    #[arg(long)]
    spawn: bool,
    /// Stream to a remote viewer, e.g. `rerun+http://10.0.0.9:9876/proxy`.
    #[arg(long = "viewer-url")]
    viewer_url: Option<String>,
    /// Control period of the twin, s.
    #[arg(long, default_value_t = octotwin::CONTROL_PERIOD)]
    period: f64,
    /// Stop (and finish the file) when this component's liveliness token disappears.
    #[arg(long, value_enum)]
    exit_with: Option<ExitWith>,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum ExitWith {
    Optimizer,
    Controller,
    Twin,
}

fn main() -> anyhow::Result<()> {
    let _log = init_logging();
    let cli = Cli::parse();
    let robot = Robot::load_or_reference(cli.robot.as_deref())?;
    let builder = rerun::RecordingStreamBuilder::new("octotwin");
    let rec = match (&cli.save, cli.spawn, &cli.viewer_url) {
        (Some(path), false, None) => builder.save(path)?,
        (None, true, None) => builder.spawn()?,
        (None, false, Some(url)) => builder.connect_grpc_opts(url.clone())?,
        (None, false, None) => {
            anyhow::bail!("choose a sink: --save FILE.rrd, --spawn or --viewer-url URL")
        }
        _ => anyhow::bail!("choose one sink: --save, --spawn or --viewer-url"),
    };
    let bridge = Bridge::new(rec, &robot, cli.period)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))?;
    }
    let keys = cli.zenoh.keys()?;
    let session = cli.zenoh.open(Component::Viewer)?;
    let exit_with = cli.exit_with.map(|e| match e {
        ExitWith::Optimizer => Component::Optimizer,
        ExitWith::Controller => Component::Controller,
        ExitWith::Twin => Component::Twin,
    });
    let stats = octotwin_viewer::node::run(&session, &keys, &robot, bridge, stop, exit_with)?;
    tracing::info!(?stats, "viewer stopped");
    if stats.dropped > 0 {
        tracing::warn!(
            "{} messages were dropped: the recording has gaps",
            stats.dropped
        );
    }
    let _ = zenoh::Wait::wait(session.close());
    Ok(())
}

//! `octotwin-viewer`: the rerun bridge (see the crate docs).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use octotwin_core::session::{ZenohArgs, init_logging};
use octotwin_core::{Component, Robot};
use octotwin_viewer::bag::McapRecorder;
use octotwin_viewer::bridge::Bridge;
use octotwin_viewer::node::Sinks;
use octotwin_viewer::web::{QueuedSink, WebArgs, WebViewer};
use rerun::sink::LogSink;

/// Rerun bridge of an octotwin cell: 3D arms and track records, live or to `.rrd`, and its
/// MCAP recorder (a ROS 2 bag).
#[derive(Parser, Debug)]
#[command(version, about)]
// One rerun sink, or --serve-web with --save, and --save-mcap with any or alone: checked by
// clap before any server starts.
#[command(group(clap::ArgGroup::new("sink").required(true).multiple(true)
    .args(["save", "spawn", "viewer_url", "serve_web", "save_mcap"])))]
struct Cli {
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Save the recording to this `.rrd` file.
    #[arg(long)]
    save: Option<PathBuf>,
    /// Record the cell to this MCAP file (ROS 2 profile: `/joint_states`, `/tf`,
    /// `/robot_description`, `/octotwin/setpoint`, `/octotwin/alarms`, and plans, run records
    /// and optimiser status as JSON), alone or beside a rerun sink.
    #[arg(long = "save-mcap")]
    save_mcap: Option<PathBuf>,
    /// Spawn a local rerun viewer (needs the `rerun` binary on PATH).
    #[arg(long, conflicts_with_all = ["save", "viewer_url", "serve_web"])]
    spawn: bool,
    /// Stream to a remote viewer, e.g. `rerun+http://10.0.0.9:9876/proxy`.
    #[arg(long = "viewer-url", conflicts_with_all = ["save", "serve_web"])]
    viewer_url: Option<String>,
    #[command(flatten)]
    web: WebArgs,
    /// Control period of the twin, s.
    #[arg(long, default_value_t = octotwin_core::CONTROL_PERIOD)]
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
    let (page, stream) = cli.web.start()?.unzip();
    let web = page
        .as_ref()
        .zip(stream.as_ref())
        .map(|(p, s): (&WebViewer, _)| octotwin_viewer::node::WebStatus {
            url: p.url.clone(),
            dropped: s.dropped.clone(),
        });
    if let Some(web) = &web {
        tracing::info!(
            url = web.url,
            "web viewer served: open this address in a browser"
        );
    }
    let rerun = recording(&cli, stream)?
        .map(|rec| Bridge::new(rec, &robot, cli.period))
        .transpose()?;
    let mcap = match &cli.save_mcap {
        Some(path) => {
            let urdf = Robot::urdf_or_reference(cli.robot.as_deref())?;
            Some(McapRecorder::create(path, &robot, &urdf)?)
        }
        None => None,
    };
    let sinks = Sinks {
        rerun,
        mcap,
        period: cli.period,
    };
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
    let stats = octotwin_viewer::node::run(
        &session,
        &keys,
        &robot,
        sinks,
        octotwin_viewer::node::Options {
            stop,
            exit_with,
            web,
        },
    )?;
    tracing::info!(?stats, "viewer stopped");
    if stats.dropped > 0 {
        tracing::warn!(
            "{} messages were dropped: the recording has gaps",
            stats.dropped
        );
    }
    let _ = zenoh::Wait::wait(session.close());
    drop(page);
    Ok(())
}

/// The recording stream into the chosen rerun sinks: a file, a spawned or remote viewer, the
/// served web viewer, or the web viewer and a file together; none with `--save-mcap` alone.
fn recording(cli: &Cli, web: Option<QueuedSink>) -> anyhow::Result<Option<rerun::RecordingStream>> {
    let builder = rerun::RecordingStreamBuilder::new("octotwin");
    Ok(Some(match (&cli.save, cli.spawn, &cli.viewer_url, web) {
        (None, false, None, None) if cli.save_mcap.is_some() => return Ok(None),
        (Some(path), false, None, None) => builder.save(path)?,
        (None, true, None, None) => builder.spawn()?,
        (None, false, Some(url), None) => builder.connect_grpc_opts(url.clone())?,
        (None, false, None, Some(web)) => {
            builder.set_sinks(vec![Box::new(web) as Box<dyn LogSink>])?
        }
        (Some(path), false, None, Some(web)) => {
            let file: Box<dyn LogSink> = Box::new(rerun::sink::FileSink::new(path)?);
            builder.set_sinks(vec![file, Box::new(web)])?
        }
        // Refused by the argument group and conflicts above, before any server started.
        _ => anyhow::bail!(
            "choose one sink: --save, --spawn, --viewer-url or --serve-web (--serve-web can \
             go with --save)"
        ),
    }))
}

//! `octotwin-controller`: trajectory generator + joint controllers (see the crate docs).

use std::path::PathBuf;

use clap::Parser;
use octotwin_controller::lifecycle::LifecycleConfig;
use octotwin_controller::node::{self, NodeConfig};
use octotwin_controller::run::RunConfig;
use octotwin_controller::stream::StreamConfig;
use octotwin_core::session::{ZenohArgs, init_logging};
use octotwin_core::{Component, Robot};

/// Trajectory generator and joint controllers of the octotwin dual-arm robot.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    zenoh: ZenohArgs,
    #[command(flatten)]
    realtime_args: octotwin_core::realtime::RealtimeArgs,
    /// The cell runs on the wall clock (a real-time twin, or a robot): take the real-time
    /// measures (SCHED_FIFO, locked memory) where the host permits.
    #[arg(long)]
    realtime: bool,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Joint-controller bandwidth (triple pole), Hz.
    #[arg(long, default_value_t = LifecycleConfig::default().bandwidth_hz)]
    bandwidth: f64,
    /// Turn off the gravity feed-forward.
    #[arg(long)]
    no_gravity_ff: bool,
    /// Velocity and current trip at this factor over their limits.
    #[arg(long, default_value_t = RunConfig::default().trip_factor)]
    trip_factor: f64,
    /// Following-error trip, rad.
    #[arg(long, default_value_t = RunConfig::default().following_limit)]
    following_limit: f64,
    /// Control period of the twin, s.
    #[arg(long, default_value_t = octotwin_core::CONTROL_PERIOD)]
    period: f64,
    /// Where run records (JSON) and samples (CSV) are written.
    #[arg(long, default_value_os_t = NodeConfig::default().runs_dir)]
    runs_dir: PathBuf,
    /// Stop a run on these shadow-twin alarm classes (comma-separated: collision,
    /// payload_change, friction_change, encoder_jump, model_lost, drive_fault).
    #[arg(long, value_delimiter = ',', value_name = "CLASSES")]
    stop_on: Vec<octotwin_core::msg::AlarmClass>,
    /// A streaming run is aborted (drives off, brakes on) when no setpoint comes for this
    /// long, s.
    #[arg(long, default_value_t = StreamConfig::default().timeout)]
    stream_timeout: f64,
}

fn main() -> anyhow::Result<()> {
    let _log = init_logging();
    let cli = Cli::parse();
    anyhow::ensure!(
        cli.bandwidth > 0.0 && cli.period > 0.0,
        "bandwidth and period must be positive"
    );
    anyhow::ensure!(cli.trip_factor >= 1.0, "the trip factor must be ≥ 1");
    anyhow::ensure!(
        cli.stream_timeout > 0.0 && cli.stream_timeout.is_finite(),
        "the stream timeout must be positive"
    );
    let robot = Robot::load_or_reference(cli.robot.as_deref())?;
    let keys = cli.zenoh.keys()?;
    let realtime = cli.realtime_args.apply(cli.realtime)?;
    let config = NodeConfig {
        lifecycle: LifecycleConfig {
            bandwidth_hz: cli.bandwidth,
            gravity_ff: !cli.no_gravity_ff,
            run: RunConfig {
                period: cli.period,
                trip_factor: cli.trip_factor,
                following_limit: cli.following_limit,
                ..RunConfig::default()
            },
            stop_on: cli.stop_on,
            stream: StreamConfig {
                timeout: cli.stream_timeout,
                ..StreamConfig::default()
            },
            ..LifecycleConfig::default()
        },
        runs_dir: cli.runs_dir,
        realtime,
    };
    let session = cli.zenoh.open(Component::Controller)?;
    config.realtime.enter_loop()?;
    let result = node::run(&session, &keys, &robot, &config);
    let _ = zenoh::Wait::wait(session.close());
    result
}

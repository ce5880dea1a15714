//! `octotwin-ros2`: the cell on ROS 2 over rmw_zenoh (see the crate docs).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use clap::Parser;
use octotwin_core::session::{ZenohArgs, init_logging};
use octotwin_core::{Component, Robot};
use octotwin_ros2::node::{Options, Ros2Config};
use octotwin_ros2::rmw::{check_namespace, check_node_name};

/// ROS 2 bridge of an octotwin cell: the twin's joint states, TF and robot description as an
/// rmw_zenoh node.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Directory with `octotwin.urdf` and `drives.toml` (default: the reference robot).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Publish at most this many states per second of the twin's time (default: every state).
    #[arg(long, value_parser = positive_rate)]
    rate: Option<f64>,
    /// ROS domain id (the first chunk of every ROS key).
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    domain: u32,
    /// ROS namespace of the node; its topics are relative to it.
    #[arg(long, default_value = "/", value_parser = namespace)]
    namespace: String,
    /// ROS node name.
    #[arg(long, default_value = "octotwin_ros2", value_parser = node_name)]
    node: String,
    /// Nice value of the bridge's thread, which serves commands, goals and queries (0: the
    /// default priority; the states are published from Zenoh's callbacks, which keep
    /// theirs). Above zero it takes only the CPU the cell leaves; commands and goals then
    /// wait for CPU, so not for a cell that ros2_control drives on a busy host (the
    /// stream's watchdog is 0.1 s).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(i32).range(0..=19))]
    nice: i32,
}

fn positive_rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(r) if r.is_finite() && r > 0.0 => Ok(r),
        _ => Err(format!("`{s}` is not a positive rate in Hz")),
    }
}

fn namespace(s: &str) -> Result<String, String> {
    check_namespace(s).map(|()| s.to_string()).map_err(|e| e.0)
}

fn node_name(s: &str) -> Result<String, String> {
    check_node_name(s).map(|()| s.to_string()).map_err(|e| e.0)
}

fn main() -> anyhow::Result<()> {
    let _log = init_logging();
    let cli = Cli::parse();
    let robot = Robot::load_or_reference(cli.robot.as_deref())?;
    let urdf = match &cli.robot {
        Some(dir) => {
            let path = dir.join(octotwin_core::robot::URDF_FILE);
            std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?
        }
        None => Robot::reference_texts().0.to_string(),
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))?;
    }
    let keys = cli.zenoh.keys()?;
    let session = cli.zenoh.open(Component::Ros2)?;
    let options = Options {
        config: Ros2Config {
            domain: cli.domain,
            namespace: cli.namespace,
            node: cli.node,
            rate_hz: cli.rate,
        },
        urdf,
        stop,
        nice: cli.nice,
    };
    let info = octotwin_ros2::node::run(&session, &keys, &robot, options)?;
    tracing::info!(?info, "ROS 2 bridge stopped");
    let _ = zenoh::Wait::wait(session.close());
    Ok(())
}

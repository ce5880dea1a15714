//! Zenoh session setup shared by every binary: the common flags (as in Zenoh's examples),
//! the configuration they build, and logging.
//!
//! With no flags at all, processes on one host find each other without multicast: each
//! component listens on its own loopback port (`LOCAL_PORT_BASE` + its index, or a random
//! port when that one is taken) and connects to the ports of all the others; Zenoh's gossip
//! then joins any further peers. Multicast scouting stays off unless a config file turns it
//! on, so cells on a shared factory network never meet by accident. Across hosts, give
//! `-l`/`-e` endpoints or connect everything to a `zenohd` router (`-e tcp/ROUTER:7447`).

use std::path::PathBuf;

use anyhow::{Context, anyhow};
use zenoh::{Config, Session, Wait};

use crate::keys::{Component, Keys};

/// First of the well-known loopback ports used when no endpoint is given.
pub const LOCAL_PORT_BASE: u16 = 7451;

/// Zenoh session mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Peer-to-peer (default).
    Peer,
    /// Client of a router.
    Client,
    /// Router (rarely wanted for a component).
    Router,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// The common network flags of every octotwin binary.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh configuration file (JSON5); the flags below are applied on top of it.
    #[arg(short = 'c', long = "config", env = "OCTOTWIN_ZENOH_CONFIG")]
    pub config: Option<PathBuf>,
    /// Session mode.
    #[arg(short = 'm', long, value_enum)]
    pub mode: Option<Mode>,
    /// Endpoint to connect to, e.g. `tcp/10.0.0.5:7447` (repeatable).
    #[arg(short = 'e', long = "connect")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. `tcp/0.0.0.0:7451` (repeatable).
    #[arg(short = 'l', long = "listen")]
    pub listen: Vec<String>,
    /// Ask for Zenoh's low-latency unicast transport (QoS off). Used when the peer wants it
    /// too; it cannot fragment, so only for twin ↔ controller links, never for sessions that
    /// carry run records (optimiser, viewer).
    #[arg(long, env = "OCTOTWIN_LOW_LATENCY")]
    pub low_latency: bool,
    /// Robot cell name: the key prefix is `octotwin/{cell}`.
    #[arg(long, env = "OCTOTWIN_CELL", default_value = crate::keys::DEFAULT_CELL)]
    pub cell: String,
}

/// Loopback endpoint of a component in the no-flag setup.
pub fn local_endpoint(component: Component) -> String {
    let index = Component::ALL
        .iter()
        .position(|c| *c == component)
        .unwrap_or(0);
    format!("tcp/127.0.0.1:{}", LOCAL_PORT_BASE + index as u16)
}

impl ZenohArgs {
    /// Args for an explicit set of endpoints (used by launchers and tests).
    pub fn endpoints(cell: &str, listen: &[String], connect: &[String]) -> ZenohArgs {
        ZenohArgs {
            cell: cell.into(),
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            ..ZenohArgs::default()
        }
    }

    /// The key space of the selected cell.
    pub fn keys(&self) -> anyhow::Result<Keys> {
        Keys::new(&self.cell)
    }

    /// True when no file or endpoint was given: the one-host loopback setup applies.
    fn local_defaults(&self) -> bool {
        self.config.is_none()
            && self.connect.is_empty()
            && self.listen.is_empty()
            && matches!(self.mode, None | Some(Mode::Peer))
    }

    /// Builds the Zenoh configuration for `component`; `own_port` chooses, in the no-flag
    /// setup, between the component's well-known port and a random one.
    pub fn zenoh_config(&self, component: Component, own_port: bool) -> anyhow::Result<Config> {
        let mut config = match &self.config {
            Some(path) => Config::from_file(path)
                .map_err(|e| anyhow!("{e}"))
                .with_context(|| format!("reading Zenoh config {}", path.display()))?,
            None => {
                let mut c = Config::default();
                insert(&mut c, "scouting/multicast/enabled", "false")?;
                c
            }
        };
        if self.low_latency {
            insert(&mut config, "transport/unicast/lowlatency", "true")?;
            insert(&mut config, "transport/unicast/qos/enabled", "false")?;
        }
        if let Some(mode) = self.mode {
            insert(&mut config, "mode", &format!("\"{}\"", mode.name()))?;
        }
        let (listen, connect) = if self.local_defaults() {
            let listen = if own_port {
                local_endpoint(component)
            } else {
                "tcp/127.0.0.1:0".to_string()
            };
            let others = Component::ALL
                .iter()
                .filter(|c| **c != component)
                .map(|c| local_endpoint(*c))
                .collect();
            (vec![listen], others)
        } else {
            (self.listen.clone(), self.connect.clone())
        };
        if !listen.is_empty() {
            insert(
                &mut config,
                "listen/endpoints",
                &serde_json::to_string(&listen)?,
            )?;
        }
        if !connect.is_empty() {
            insert(
                &mut config,
                "connect/endpoints",
                &serde_json::to_string(&connect)?,
            )?;
        }
        Ok(config)
    }

    /// Opens the session of `component` (blocking).
    pub fn open(&self, component: Component) -> anyhow::Result<Session> {
        let first = zenoh::open(self.zenoh_config(component, true)?).wait();
        match first {
            Ok(session) => Ok(session),
            // The well-known port is taken (a second process of the same kind): any port
            // will do, the connections to the others' ports still join the network.
            Err(e) if self.local_defaults() => {
                tracing::debug!(
                    "{} port busy ({e}), listening on a random port",
                    component.name()
                );
                zenoh::open(self.zenoh_config(component, false)?)
                    .wait()
                    .map_err(|e| anyhow!("opening Zenoh session: {e}"))
            }
            Err(e) => Err(anyhow!("opening Zenoh session: {e}")),
        }
    }
}

fn insert(config: &mut Config, key: &str, value: &str) -> anyhow::Result<()> {
    config
        .insert_json5(key, value)
        .map_err(|e| anyhow!("Zenoh config {key} = {value}: {e}"))
}

/// Publishes one message in its wire encoding on `key` (low-rate messages; a failed put is
/// logged, the caller carries on).
pub fn publish<T: crate::Message>(session: &Session, key: &str, msg: &T) {
    if let Err(e) = session
        .put(key, msg.encode())
        .encoding(T::encoding())
        .wait()
    {
        tracing::warn!("publishing {} on {key}: {e}", T::KIND);
    }
}

/// Answers a query with a message in its wire encoding (a failed reply is logged: the
/// asker times out, nothing else breaks).
pub fn reply<T: crate::Message>(query: &zenoh::query::Query, msg: &T) {
    let sent = query
        .reply(query.key_expr().clone(), msg.encode())
        .encoding(T::encoding())
        .wait();
    if let Err(e) = sent {
        tracing::warn!("replying to {}: {e}", query.key_expr());
    }
}

/// Answers an `info` query of `component` with its configuration and the robot's joints.
pub fn reply_info(
    query: &zenoh::query::Query,
    component: Component,
    keys: &Keys,
    robot: &crate::Robot,
    config: &impl serde::Serialize,
) {
    let config = match serde_json::to_value(config) {
        Ok(config) => config,
        Err(e) => {
            tracing::warn!("{component:?} info does not serialise: {e}");
            serde_json::Value::Null
        }
    };
    let info = crate::msg::ComponentInfo::new(component.name(), keys.prefix(), robot, config);
    reply(query, &info);
}

/// Answers a query with an error carrying a message (e.g. a refusal with its reason).
pub fn reply_err<T: crate::Message>(query: &zenoh::query::Query, msg: &T) {
    if let Err(e) = query.reply_err(msg.encode()).encoding(T::encoding()).wait() {
        tracing::warn!("replying to {}: {e}", query.key_expr());
    }
}

/// Name of the logging thread of [`init_logging`].
pub const LOGGING_THREAD: &str = "logger";

/// Logging to stderr, filtered by `RUST_LOG` (default `info`).
///
/// Lines are written to stderr by a logging thread of their own ([`LOGGING_THREAD`], started
/// before any real-time measure, so it keeps the normal policy), so a loop that logs (a
/// watchdog stop, a refused command) never blocks on the terminal or a pipe; when that
/// thread falls behind, lines are dropped rather than the loop held. Keep the returned guard
/// until the process ends: dropping it flushes what is queued.
#[must_use = "dropping the guard stops the logging thread"]
pub fn init_logging() -> tracing_appender::non_blocking::WorkerGuard {
    init_logging_with("info")
}

/// [`init_logging`] with `default` as the filter when `RUST_LOG` is not set.
#[must_use = "dropping the guard stops the logging thread"]
pub fn init_logging_with(default: &str) -> tracing_appender::non_blocking::WorkerGuard {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let (writer, guard) = tracing_appender::non_blocking::NonBlockingBuilder::default()
        .thread_name(LOGGING_THREAD)
        .finish(std::io::stderr());
    // A second initialisation (tests) is harmless.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .try_init();
    guard
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_endpoints_replace_the_local_defaults() {
        let args = ZenohArgs::endpoints("c", &["tcp/127.0.0.1:9".into()], &[]);
        assert!(!args.local_defaults());
        let cfg = args.zenoh_config(Component::Twin, true).unwrap();
        let text = format!("{cfg}");
        assert!(text.contains("tcp/127.0.0.1:9"), "{text}");
        assert!(!text.contains(&local_endpoint(Component::Controller)));
        let local = ZenohArgs {
            cell: "c".into(),
            ..ZenohArgs::default()
        };
        let text = format!("{}", local.zenoh_config(Component::Twin, true).unwrap());
        assert!(text.contains(&local_endpoint(Component::Twin)));
        assert!(text.contains(&local_endpoint(Component::Controller)));
    }
}

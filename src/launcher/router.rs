//! `octotwin router`: a Zenoh router made of the workspace's own zenoh crate, read from the
//! JSON5 configuration `zenohd` reads (listen and connect endpoints, user/password or TLS
//! authentication, access control, …), so a deployment's routers cost no build of their
//! own. The session is opened in router mode whatever the file says and runs until the
//! process is stopped.

use std::path::PathBuf;

use anyhow::{Context, anyhow};
use zenoh::{Config, Wait};

/// Options of `octotwin router`.
#[derive(clap::Args, Debug)]
pub struct RouterArgs {
    /// The router's Zenoh configuration file (JSON5, as for `zenohd -c`).
    #[arg(short = 'c', long = "config")]
    pub config: PathBuf,
    /// Endpoint to listen on, replacing the file's (repeatable).
    #[arg(short = 'l', long = "listen")]
    pub listen: Vec<String>,
    /// Endpoint to connect to (another router), replacing the file's (repeatable).
    #[arg(short = 'e', long = "connect")]
    pub connect: Vec<String>,
}

/// The configuration of `args`: the file, in router mode, with the endpoints of the flags.
pub fn config(args: &RouterArgs) -> anyhow::Result<Config> {
    let mut config = Config::from_file(&args.config)
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| format!("reading Zenoh config {}", args.config.display()))?;
    let mut set = |key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| anyhow!("Zenoh config {key} = {value}: {e}"))
    };
    set("mode", "\"router\"".into())?;
    for (key, endpoints) in [
        ("listen/endpoints", &args.listen),
        ("connect/endpoints", &args.connect),
    ] {
        if !endpoints.is_empty() {
            set(key, serde_json::to_string(endpoints)?)?;
        }
    }
    Ok(config)
}

/// Runs the router until the process is stopped.
pub fn run(args: &RouterArgs) -> anyhow::Result<()> {
    let session = zenoh::open(config(args)?)
        .wait()
        .map_err(|e| anyhow!("opening the router: {e}"))?;
    tracing::info!(zid = %session.zid(), config = %args.config.display(), "router up");
    loop {
        std::thread::park();
    }
}

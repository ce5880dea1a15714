//! Shared set-up of the single-host integration tests: real binaries on explicit loopback
//! endpoints (so parallel tests never meet), and a client session joined to them.

#![allow(dead_code)] // each test file uses its own subset

use std::path::PathBuf;
use std::time::Duration;

use octotwin_core::process::{ChildLog, LocalCell, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::{Component, Keys};
use zenoh::Session;

/// A cell of real processes for one test.
pub struct Cell {
    /// Running component processes, by binary (killed on drop).
    pub local: LocalCell,
    /// The test's own session, connected to every component.
    pub session: Session,
    /// The cell's keys.
    pub keys: Keys,
    /// The cell name.
    pub name: String,
    /// Scratch directory of this cell (runs, logs).
    pub dir: PathBuf,
}

/// A fresh scratch directory under the target directory.
pub fn scratch(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target directory")
        .join("test-scratch")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch directory");
    dir
}

/// Starts `components` (binary name, extra args) on their own loopback ports and a test
/// session connected to all of them.
pub fn start(name: &str, components: &[(&str, Vec<String>)]) -> Cell {
    let dir = scratch(name);
    let local = spawn_local(name, components, &dir, ChildLog::Inherit).expect("spawn components");
    let args = ZenohArgs::endpoints(name, &[], &local.endpoints);
    let session = args.open(Component::Launcher).expect("test session");
    let keys = args.keys().expect("keys");
    Cell {
        local,
        session,
        keys,
        name: name.into(),
        dir,
    }
}

/// Twin + controller with default options; the controller writes runs into the scratch dir.
pub fn twin_and_controller(name: &str) -> Cell {
    let cell = start(
        name,
        &[("octotwin-twin", vec![]), ("octotwin-controller", vec![])],
    );
    let client = cell.client();
    client
        .wait_for(Component::Twin, Duration::from_secs(20))
        .expect("twin up");
    client
        .wait_for(Component::Controller, Duration::from_secs(20))
        .expect("controller up");
    cell
}

impl Cell {
    /// A plan client on the test session.
    pub fn client(&self) -> octotwin_core::client::CellClient<'_> {
        octotwin_core::client::CellClient {
            session: &self.session,
            keys: &self.keys,
        }
    }
}

/// The twin's counters, read from its `info` queryable.
pub fn twin_stats(session: &Session, keys: &Keys) -> octotwin_core::msg::TwinStats {
    let client = octotwin_core::client::CellClient { session, keys };
    client
        .info::<octotwin_core::msg::TwinInfo>(Component::Twin)
        .expect("the twin's info")
        .stats
}

/// `component`'s typed info (its `config`), from the test session.
pub fn info<T: serde::de::DeserializeOwned>(cell: &Cell, component: Component) -> T {
    cell.client()
        .info(component)
        .unwrap_or_else(|e| panic!("{component:?} info: {e:#}"))
}

/// `rel` inside this repository. The directory comes from the environment cargo sets when it
/// runs a test (a test binary built in another checkout sharing the target directory would
/// otherwise carry that checkout's path), with the compile-time value as fallback.
pub fn repo_path(rel: &str) -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
        .join(rel)
}

/// Runs `cmd` to the end and returns its stdout; fails the test with stdout and stderr if
/// it did not succeed.
pub fn stdout_of_success(cmd: &mut std::process::Command) -> String {
    let out = cmd.output().expect("the command starts");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// Debian's Chromium on PATH, or why it cannot start (browser tests say SKIPPED with it).
pub fn chromium() -> Result<&'static str, String> {
    let mut why = Vec::new();
    for name in ["chromium", "chromium-browser"] {
        match std::process::Command::new(name).arg("--version").output() {
            Ok(out) if out.status.success() => return Ok(name),
            Ok(out) => why.push(format!("{name}: {}", String::from_utf8_lossy(&out.stderr))),
            Err(e) => why.push(format!("{name}: {e}")),
        }
    }
    Err(why.join("; "))
}

/// Whether the tests rewrite what they check the docs against (`OCTOTWIN_BLESS=1`, as for the
/// JSON schemas of `tests/wire.rs`).
pub fn blessing() -> bool {
    std::env::var_os("OCTOTWIN_BLESS").is_some_and(|v| v == "1")
}

/// A picture a test made in its scratch directory, copied to `docs/{name}` of this repository
/// when blessing, so that the docs show what the code now shows; without `OCTOTWIN_BLESS=1`
/// nothing is written outside the scratch directory. The repository is the nearest directory
/// above the crate's (the root's or a member's) that holds `Cargo.lock`.
pub fn bless_picture(made: &std::path::Path, name: &str) {
    if !blessing() {
        return;
    }
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    let root = manifest
        .ancestors()
        .find(|d| d.join("Cargo.lock").is_file())
        .expect("the repository holds Cargo.lock");
    let to = root.join("docs").join(name);
    std::fs::copy(made, &to)
        .unwrap_or_else(|e| panic!("{} -> {}: {e}", made.display(), to.display()));
    eprintln!("blessed: {} from {}", to.display(), made.display());
}

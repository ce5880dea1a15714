//! octotwin's test support, a dev-dependency of every package with integration tests:
//! cells of real binaries on explicit loopback endpoints (so parallel tests never meet) with
//! a client session joined to them, scratch directories, and the helpers the tests share
//! (Python packages, the browser, golden pictures, files).

#![warn(missing_docs)]

pub mod netns;
pub mod routers;

use std::path::PathBuf;
use std::time::Duration;

use octotwin_core::process::{ChildLog, LocalCell, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::{Component, Keys};
use zenoh::Session;

/// A cell of real processes for one test.
pub struct TestCell {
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
pub fn start(name: &str, components: &[(&str, Vec<String>)]) -> TestCell {
    let dir = scratch(name);
    let local = spawn_local(name, components, &dir, ChildLog::Inherit).expect("spawn components");
    let args = ZenohArgs::endpoints(name, &[], &local.endpoints);
    let session = args.open(Component::Launcher).expect("test session");
    let keys = args.keys().expect("keys");
    TestCell {
        local,
        session,
        keys,
        name: name.into(),
        dir,
    }
}

/// Twin + controller with default options; the controller writes runs into the scratch dir.
pub fn twin_and_controller(name: &str) -> TestCell {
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

impl TestCell {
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
pub fn info<T: serde::de::DeserializeOwned>(cell: &TestCell, component: Component) -> T {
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

/// The real-time tests of one test file take turns: two 1 kHz twins and controllers at once
/// overload the 2-core machine the tests were written on.
static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Waits for this test file's real-time turn (see [`REALTIME`]).
pub fn realtime_turn() -> std::sync::MutexGuard<'static, ()> {
    REALTIME
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A run that holds the peg-in-hole task's second pose for `seconds`: no motion, so a slow
/// debug-build controller skipping states cannot trip the limit monitor before the fault a
/// test injects.
pub fn hold_plan(run_id: u64, seconds: f64) -> octotwin_core::msg::Plan {
    let robot = octotwin_core::Robot::reference();
    let mut plan =
        octotwin_core::tasks::build(&robot, octotwin_core::tasks::TaskKind::PegInHole, 3)
            .expect("the peg-in-hole task")
            .plan;
    let pose = plan.via[1];
    plan.run_id = run_id;
    plan.via = vec![pose, pose];
    plan.segment_times = vec![seconds];
    plan.transition_times = vec![0.2, 0.2];
    plan.tcp_path = None;
    plan.constraints = Vec::new();
    plan.timing = None;
    plan
}

/// The twin's states as the test's session receives them (undecodable ones fail the test).
pub fn state_stream(
    cell: &TestCell,
) -> (
    std::sync::mpsc::Receiver<octotwin_core::msg::JointState>,
    zenoh::pubsub::Subscriber<()>,
) {
    use octotwin_core::Message;
    use zenoh::Wait;
    let (tx, rx) = std::sync::mpsc::channel();
    let sub = cell
        .session
        .declare_subscriber(cell.keys.twin_state())
        .callback(move |s| {
            let state = octotwin_core::msg::JointState::decode(&s.payload().to_bytes());
            let _ = tx.send(state.expect("a state the twin published decodes"));
        })
        .wait()
        .expect("state subscriber");
    (rx, sub)
}

/// The shadow twin's alarms as `session` receives them on `keys`' alarm key (undecodable
/// ones are left out).
pub fn alarm_stream(
    session: &Session,
    keys: &Keys,
) -> (
    std::sync::mpsc::Receiver<octotwin_core::msg::ShadowAlarm>,
    zenoh::pubsub::Subscriber<()>,
) {
    use octotwin_core::Message;
    use zenoh::Wait;
    let (tx, rx) = std::sync::mpsc::channel();
    let sub = session
        .declare_subscriber(keys.shadow_alarm())
        .callback(move |s| {
            if let Ok(a) = octotwin_core::msg::ShadowAlarm::decode(&s.payload().to_bytes()) {
                let _ = tx.send(a);
            }
        })
        .wait()
        .expect("alarm subscriber");
    (rx, sub)
}

/// Sends `plan` and checks that the controller accepted it, without waiting for its record.
pub fn submit(cell: &TestCell, plan: &octotwin_core::msg::Plan) {
    send_plan(&cell.session, &cell.keys, plan);
}

/// Sends `plan` from `session` to `keys`' controller and checks that it accepted it, without
/// waiting for its record.
pub fn send_plan(session: &Session, keys: &Keys, plan: &octotwin_core::msg::Plan) {
    use octotwin_core::Message;
    use zenoh::Wait;
    let replies = session
        .get(keys.plan())
        .payload(plan.encode())
        .wait()
        .expect("plan query");
    let reply = replies.recv().expect("an answer to the plan");
    assert!(reply.result().is_ok(), "plan refused");
}

/// Waits (at most 10 s) for a state with the drives on; a protective stop before it fails
/// the test.
pub fn await_enabled(states: &std::sync::mpsc::Receiver<octotwin_core::msg::JointState>) {
    use octotwin_core::msg::StateFlags;
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    loop {
        let s = states
            .recv_timeout(Duration::from_secs(2))
            .expect("state stream");
        assert!(
            !s.flags.contains(StateFlags::PROTECTIVE_STOP),
            "stopped before the fault: {:?}",
            s.flags
        );
        if s.flags.contains(StateFlags::ENABLED) {
            return;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the run never enabled the drives"
        );
    }
}

/// The versions of the PyPI distributions `dists` (space-separated) when python3 imports
/// every one of `modules`; else why not, with the command `install` that would fix it (the
/// tests that need them say SKIPPED with it).
pub fn python_with(modules: &[&str], dists: &[&str], install: &str) -> Result<String, String> {
    let versions: Vec<String> = dists.iter().map(|d| format!("m.version('{d}')")).collect();
    let script = format!(
        "import {}, importlib.metadata as m; print({})",
        modules.join(", "),
        if versions.is_empty() {
            "''".to_string()
        } else {
            versions.join(", ")
        }
    );
    let out = std::process::Command::new("python3")
        .args(["-c", &script])
        .output()
        .map_err(|e| format!("python3 does not start ({e})"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
    } else {
        Err(format!(
            "`import {}` fails in python3 ({}); install with `{install}`",
            modules.join(", "),
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or_default()
        ))
    }
}

/// Copies the files of `from` (not its subdirectories) into `to`, which it creates.
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
    }
}

/// Run records as they arrive, in arrival order.
pub type Records = std::sync::Arc<std::sync::Mutex<Vec<octotwin_core::msg::RunRecord>>>;

/// Every run record the cell publishes from now on (keep the subscriber alive).
pub fn record_runs(cell: &TestCell) -> (Records, zenoh::pubsub::Subscriber<()>) {
    use octotwin_core::Message;
    use zenoh::Wait;
    let records: Records = std::sync::Arc::default();
    let seen = records.clone();
    let sub = cell
        .session
        .declare_subscriber(cell.keys.run_records())
        .callback(move |s| {
            if let Ok(r) = octotwin_core::msg::RunRecord::decode(&s.payload().to_bytes()) {
                seen.lock().unwrap().push(r);
            }
        })
        .wait()
        .expect("record subscriber");
    (records, sub)
}

/// A GET of `path` over HTTP/1.0 from `http`: (status, body).
pub fn http_get(http: std::net::SocketAddr, path: &str) -> std::io::Result<(u16, String)> {
    use std::io::{Read, Write};
    let mut stream =
        std::net::TcpStream::connect_timeout(&http, std::time::Duration::from_secs(2))?;
    stream.set_read_timeout(Some(std::time::Duration::from_secs(5)))?;
    write!(stream, "GET {path} HTTP/1.0\r\nHost: {http}\r\n\r\n")?;
    let mut text = String::new();
    stream.read_to_string(&mut text)?;
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    Ok((status, body.to_string()))
}

/// Runs `deploy/tls/make-certs.sh OUT ROLES…` (openssl): a CA and a key and certificate
/// per role in `OUT/<role>/`.
pub fn make_certs(out: &std::path::Path, roles: &[&str]) {
    let status = std::process::Command::new(repo_path("deploy/tls/make-certs.sh"))
        .arg(out)
        .args(roles)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("deploy/tls/make-certs.sh runs (needs openssl)");
    assert!(status.success(), "make-certs.sh failed");
}

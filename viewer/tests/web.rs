//! The served web viewer (`--serve-web`) of a real cell: the page is served and reported, a
//! stream client that joins 10 s into a run still receives the run from its first state, and
//! headless Chromium renders the arms (its screenshot differs from an empty viewer's).

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use octotwin_core::client::CellClient;
use octotwin_core::msg::{Plan, RunOutcome};
use octotwin_core::process::{ChildLog, LocalCell, free_loopback_port, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot};
use octotwin_viewer::bridge::{LEFT_ARM_COLOR, RIGHT_ARM_COLOR};

#[path = "../../tests/common/mod.rs"]
mod common;
use common::scratch;

/// The served viewer's ports.
struct Ports {
    web: u16,
    grpc: u16,
}

/// A twin (with `twin_args`), a controller and a served viewer.
fn start(name: &str, dir: &Path, ports: &Ports, twin_args: &[&str]) -> LocalCell {
    let viewer = [
        "--serve-web".to_string(),
        format!("127.0.0.1:{}", ports.web),
        "--grpc-port".into(),
        ports.grpc.to_string(),
        "--memory-limit".into(),
        "256MB".into(),
    ];
    spawn_local(
        name,
        &[
            (
                "octotwin-twin",
                twin_args.iter().map(|a| a.to_string()).collect(),
            ),
            (
                "octotwin-controller",
                twin_args.iter().take(1).map(|a| a.to_string()).collect(),
            ),
            ("octotwin-viewer", viewer.to_vec()),
        ],
        dir,
        ChildLog::Inherit,
    )
    .unwrap()
}

/// An HTTP/1.0 GET on loopback: (status line, body).
fn http_get(port: u16, path: &str) -> (String, Vec<u8>) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    write!(s, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n").unwrap();
    let mut bytes = Vec::new();
    s.read_to_end(&mut bytes).unwrap();
    let split = bytes
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP header");
    let head = String::from_utf8_lossy(&bytes[..split]).into_owned();
    let status = head.lines().next().unwrap_or_default().to_string();
    (status, bytes[split + 4..].to_vec())
}

/// The peg-in-hole task slowed down to last about `seconds`.
fn slow_plan(run_id: u64, seconds: f64) -> Plan {
    let mut plan = tasks::build(&Robot::reference(), TaskKind::PegInHole, 2)
        .unwrap()
        .plan;
    plan.run_id = run_id;
    let scale = seconds / plan.p_tot();
    plan.segment_times.iter_mut().for_each(|t| *t *= scale);
    plan.transition_times.iter_mut().for_each(|t| *t *= scale);
    plan.timing = None;
    plan
}

/// One test at a time: a real-time run and a software-rendered browser on a 2-core host
/// would each starve the other.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A served cell, up and answering.
struct Served {
    local: LocalCell,
    session: zenoh::Session,
    keys: octotwin_core::Keys,
    ports: Ports,
    dir: PathBuf,
}

impl Served {
    /// `twin_args` starting with `--realtime` make the controller real-time too.
    fn start(name: &str, twin_args: &[&str]) -> Served {
        let dir = scratch(name);
        let ports = Ports {
            web: free_loopback_port().unwrap(),
            grpc: free_loopback_port().unwrap(),
        };
        let local = start(name, &dir, &ports, twin_args);
        let args = ZenohArgs::endpoints(name, &[], &local.endpoints);
        let session = args.open(Component::Launcher).unwrap();
        let keys = args.keys().unwrap();
        let served = Served {
            local,
            session,
            keys,
            ports,
            dir,
        };
        for c in [Component::Twin, Component::Controller, Component::Viewer] {
            served
                .client()
                .wait_for(c, Duration::from_secs(30))
                .unwrap();
        }
        served
    }

    fn client(&self) -> CellClient<'_> {
        CellClient {
            session: &self.session,
            keys: &self.keys,
        }
    }
}

#[test]
fn a_stream_client_that_joins_10_s_into_a_run_receives_it_from_its_first_state() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // A real-time twin, so that the run lasts its planned 14 s; its watchdog widened for the
    // debug build on a loaded host (as in tests/faults.rs).
    let cell = Served::start("viewer-web-late", &["--realtime", "--watchdog", "200"]);
    let (ports, client) = (&cell.ports, cell.client());
    let url = viewer_info(&cell)
        .web_viewer_url
        .expect("web_viewer_url in the viewer's info");
    let stream = format!(
        "rerun%2Bhttp%3A%2F%2F127%2E0%2E0%2E1%3A{}%2Fproxy",
        ports.grpc
    );
    assert_eq!(url, format!("http://127.0.0.1:{}/?url={stream}", ports.web));
    let (status, page) = http_get(ports.web, "/");
    assert!(status.contains("200"), "{status}");
    assert!(String::from_utf8_lossy(&page).contains("re_viewer"));

    // A client that never reads (a frozen browser tab) for the whole run: rerun's server
    // waits for it; the viewer must neither lose messages nor hang at its end.
    let stalled = stream_client(ports.grpc);
    let plan = slow_plan(7, 14.0);
    let record = std::thread::scope(|s| {
        let run = s.spawn(|| client.run(&plan));
        std::thread::sleep(Duration::from_secs(10));
        // Oldest first: the history within the memory limit comes before the live data.
        let got = late_client(ports.grpc, 7);
        let (Some(earliest), Some(start)) = (got.earliest_state, got.run_start) else {
            panic!("the late client received {got:?}");
        };
        assert!(
            earliest <= start,
            "the late client's earliest state at {earliest} ns, the run started at {start} ns"
        );
        run.join().unwrap().unwrap()
    });
    assert_eq!(record.outcome, RunOutcome::Completed, "{record:?}");
    let info = viewer_info(&cell);
    println!("viewer after the run with a stalled client: {info:?}");
    assert_eq!(info.stats.dropped, 0, "{info:?}");
    // Stopped as an operator stops it, the viewer finishes and exits while the stalled
    // client is still connected.
    let mut local = cell.local;
    let viewer = local.child("octotwin-viewer").unwrap();
    let term = Command::new("kill")
        .args(["-TERM", &viewer.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(status) = viewer.try_wait().unwrap() {
            break status;
        }
        assert!(
            Instant::now() < deadline,
            "the viewer did not exit within 30 s of SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(status.success(), "the viewer exited with {status}");
    drop(stalled);
}

/// A stream client as rerun's own viewer connects: (its runtime, its receiver), to be kept
/// while it is read (or, for a stalled client, not read).
fn stream_client(grpc_port: u16) -> (tokio::runtime::Runtime, re_log_channel::LogReceiver) {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let handle = re_async::AsyncRuntimeHandle::new_native(runtime.handle().clone());
    let uri: re_uri::ProxyUri = format!("rerun+http://127.0.0.1:{grpc_port}/proxy")
        .parse()
        .unwrap();
    let rx = re_grpc_client::read::stream(&handle, uri);
    (runtime, rx)
}

#[test]
fn headless_chromium_shows_both_arms_in_the_served_viewer() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let cell = Served::start("viewer-web-browser", &[]);
    let mut plan = tasks::build(&Robot::reference(), TaskKind::PegInHole, 2)
        .unwrap()
        .plan;
    plan.run_id = 8;
    let record = cell.client().run(&plan).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed, "{record:?}");
    let url = viewer_info(&cell).web_viewer_url.unwrap();
    browser_renders_the_arms(&cell.dir, &url, cell.ports.web);
    // A browser that reads slowly costs the stream data, never the viewer's own queue.
    let info = viewer_info(&cell);
    println!("viewer after the browser: {info:?}");
    assert_eq!(info.stats.dropped, 0, "{info:?}");
    drop(cell.local);
}

/// The viewer's info's `config`.
fn viewer_info(cell: &Served) -> octotwin_core::msg::ViewerInfo {
    cell.client().info(Component::Viewer).unwrap()
}

/// What a stream client received of the run: the earliest state and the run's start, both
/// on `sim_time`, ns.
#[derive(Debug, Default)]
struct Received {
    earliest_state: Option<i64>,
    run_start: Option<i64>,
}

/// Joins the served stream as rerun's own viewer does and reads it for up to 30 s: the
/// earliest state it receives (`track/left_1/position/actual`, every state of the twin) and
/// the start of run `run_id` (`sim_time − run_time` of its run-relative series).
fn late_client(grpc_port: u16, run_id: u64) -> Received {
    let (_runtime, rx) = stream_client(grpc_port);
    let run_series = format!("track/left_1/position/run/{run_id}");
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut got = Received::default();
    while Instant::now() < deadline && (got.earliest_state.is_none() || got.run_start.is_none()) {
        let Ok(msg) = rx.recv_timeout(Duration::from_millis(500)) else {
            continue;
        };
        let re_log_channel::SmartMessagePayload::Msg(re_log_channel::DataSourceMessage::LogMsg(
            re_log_types::LogMsg::ArrowMsg(_, arrow),
        )) = msg.payload
        else {
            continue;
        };
        let chunk = re_chunk::Chunk::from_arrow_msg(&arrow).unwrap();
        let times = |name: &str| -> Vec<i64> {
            chunk
                .timelines()
                .iter()
                .find(|(t, _)| t.as_str() == name)
                .map(|(_, c)| c.times_raw().to_vec())
                .unwrap_or_default()
        };
        let entity = chunk.entity_path().to_string();
        let entity = entity.trim_start_matches('/');
        if entity == "track/left_1/position/actual" {
            let first = times("sim_time").into_iter().min();
            got.earliest_state = got.earliest_state.into_iter().chain(first).min();
        } else if entity == run_series {
            let (sim, run) = (times("sim_time"), times("run_time"));
            got.run_start = got
                .run_start
                .or(sim.first().zip(run.first()).map(|(s, r)| s - r));
        }
    }
    got
}

/// Headless Chromium (software WebGL) on the served page, connected and empty: the
/// connected one shows both arms' colours, the empty one (rerun's welcome page) does not.
fn browser_renders_the_arms(dir: &Path, url: &str, web_port: u16) {
    let mut browser = match Browser::launch(&dir.join("profile")) {
        Ok(b) => b,
        Err(why) => {
            eprintln!("SKIPPED (browser part): chromium cannot start ({why})");
            return;
        }
    };
    // The 42 MB Wasm loads and compiles, the stream replays: poll until the arms are drawn.
    browser.open(&format!("{url}&renderer=webgl"));
    // At 1400×900 the 3D view is about 450×90 pixels; an arm covers 500–1400 of them.
    let drawn = |s: &Shot, _| s.arms.0 > ARM_PIXELS && s.arms.1 > ARM_PIXELS;
    let connected = browser.wait_for(Duration::from_secs(120), drawn);
    std::fs::write(dir.join("served.png"), &connected.png).unwrap();
    browser.open(&format!("http://127.0.0.1:{web_port}/?renderer=webgl"));
    // Rerun's welcome page, once shown for 10 s.
    let shown = |_: &Shot, light_for| light_for > Duration::from_secs(10);
    let empty = browser.wait_for(Duration::from_secs(120), shown);
    std::fs::write(dir.join("empty.png"), &empty.png).unwrap();
    let ((left, right), (left0, right0)) = (connected.arms, empty.arms);
    println!("arm pixels: connected {left} left, {right} right; empty viewer {left0}, {right0}");
    // The empty viewer's few (its selection, the software-rasterizer warning) are UI.
    assert!(
        left > ARM_PIXELS && right > ARM_PIXELS && left > 5 * left0 && right > 5 * right0,
        "arm pixels: connected {left} left, {right} right; empty viewer {left0}, {right0}"
    );
}

/// Pixels of an arm's colour that show it drawn.
const ARM_PIXELS: usize = 300;

/// A screenshot and its arm pixels.
struct Shot {
    png: Vec<u8>,
    arms: (usize, usize),
}

/// Headless Chromium driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`:
/// JSON messages ended by NUL, commands on the child's fd 3, answers on its fd 4).
struct Browser {
    child: std::process::Child,
    to: std::io::PipeWriter,
    from: std::io::BufReader<std::io::PipeReader>,
    next_id: u64,
    target: Option<String>,
    session: Option<String>,
}

impl Browser {
    fn launch(profile: &Path) -> std::io::Result<Browser> {
        use std::os::fd::AsRawFd;
        use std::os::unix::process::CommandExt;
        let (child_in, to) = std::io::pipe()?;
        let (from, child_out) = std::io::pipe()?;
        let (r, w) = (child_in.as_raw_fd(), child_out.as_raw_fd());
        // Under a time limit: a page that never draws must not hang the test. In a process
        // group of its own, so that the end of the test kills chromium's processes too.
        let mut cmd = Command::new("timeout");
        cmd.process_group(0);
        cmd.args([
            "300",
            "chromium",
            "--headless",
            "--no-sandbox",
            "--disable-dev-shm-usage",
        ])
        .args(["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        .args(["--window-size=1400,900", "--remote-debugging-pipe"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
        // SAFETY: only async-signal-safe calls (fcntl, dup2) between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                // Moved above 4 first, so that neither end overwrites the other.
                let (r, w) = (
                    libc::fcntl(r, libc::F_DUPFD_CLOEXEC, 10),
                    libc::fcntl(w, libc::F_DUPFD_CLOEXEC, 10),
                );
                if r < 0 || w < 0 || libc::dup2(r, 3) < 0 || libc::dup2(w, 4) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd.spawn()?;
        drop((child_in, child_out));
        let mut browser = Browser {
            child,
            to,
            from: std::io::BufReader::new(from),
            next_id: 0,
            target: None,
            session: None,
        };
        browser.call("Browser.getVersion", serde_json::json!({}))?;
        Ok(browser)
    }

    /// Sends a command (to the attached page, once there is one) and returns its result.
    fn call(
        &mut self,
        method: &str,
        params: serde_json::Value,
    ) -> std::io::Result<serde_json::Value> {
        use std::io::BufRead;
        self.next_id += 1;
        let mut msg = serde_json::json!({"id": self.next_id, "method": method, "params": params});
        if let Some(session) = &self.session {
            msg["sessionId"] = session.clone().into();
        }
        self.to.write_all(msg.to_string().as_bytes())?;
        self.to.write_all(b"\0")?;
        loop {
            let mut buf = Vec::new();
            if self.from.read_until(0, &mut buf)? == 0 {
                return Err(std::io::Error::other("chromium closed its pipe"));
            }
            buf.pop();
            let answer: serde_json::Value = serde_json::from_slice(&buf)?;
            if answer["id"] == self.next_id {
                if let Some(e) = answer.get("error") {
                    return Err(std::io::Error::other(format!("{method}: {e}")));
                }
                return Ok(answer["result"].clone());
            }
        }
    }

    /// Opens `url` in a new tab, the one later commands go to (closing the previous one).
    fn open(&mut self, url: &str) {
        self.session = None;
        if let Some(target) = self.target.take() {
            let _ = self.call(
                "Target.closeTarget",
                serde_json::json!({"targetId": target}),
            );
        }
        let target = self
            .call("Target.createTarget", serde_json::json!({"url": url}))
            .unwrap();
        self.target = target["targetId"].as_str().map(String::from);
        let params = serde_json::json!({"targetId": target["targetId"], "flatten": true});
        let attached = self.call("Target.attachToTarget", params).unwrap();
        self.session = attached["sessionId"].as_str().map(String::from);
    }

    fn screenshot(&mut self) -> Shot {
        use base64::Engine;
        let shot = self
            .call(
                "Page.captureScreenshot",
                serde_json::json!({"format": "png"}),
            )
            .unwrap();
        let png = base64::engine::general_purpose::STANDARD
            .decode(shot["data"].as_str().unwrap_or_default())
            .unwrap();
        let arms = arm_pixels(&png);
        Shot { png, arms }
    }

    /// Screenshots every 2 s until `done(shot, how long the page has been light)` or
    /// `timeout`: the last one. (Rerun's loading screen is dark, its pages light.)
    fn wait_for(&mut self, timeout: Duration, done: impl Fn(&Shot, Duration) -> bool) -> Shot {
        let deadline = Instant::now() + timeout;
        let mut light_since: Option<Instant> = None;
        loop {
            let shot = self.screenshot();
            if brightness(&shot.png) > 128.0 {
                light_since.get_or_insert_with(Instant::now);
            } else {
                light_since = None;
            }
            let light_for = light_since.map_or(Duration::ZERO, |t| t.elapsed());
            if done(&shot, light_for) || Instant::now() > deadline {
                return shot;
            }
            std::thread::sleep(Duration::from_secs(2));
        }
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if let Ok(pid) = i32::try_from(self.child.id()) {
            // SAFETY: a plain signal to the process group started above.
            unsafe { libc::kill(-pid, libc::SIGKILL) };
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// RGB pixels of a PNG.
fn rgb(png: &[u8]) -> Vec<[u8; 3]> {
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    let channels = info.color_type.samples();
    pixels[..info.buffer_size()]
        .chunks(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect()
}

/// Mean brightness (0–255).
fn brightness(png: &[u8]) -> f64 {
    let px = rgb(png);
    let sum: f64 = px
        .iter()
        .map(|p| p.iter().map(|&c| f64::from(c)).sum::<f64>() / 3.0)
        .sum();
    sum / px.len().max(1) as f64
}

/// Pixels of the left arm's blue and the right arm's orange (any shade) in a PNG.
fn arm_pixels(png: &[u8]) -> (usize, usize) {
    let shade_of = |p: &[u8; 3], c: [u8; 3]| {
        // The same colour under the 3D view's lighting: scaled by 0.4–1.2.
        let k: f64 = p.iter().map(|&v| f64::from(v)).sum();
        let kc: f64 = c.iter().map(|&v| f64::from(v)).sum();
        let s = k / kc;
        (0.4..1.2).contains(&s)
            && (0..3).all(|i| (f64::from(p[i]) - s * f64::from(c[i])).abs() < 18.0)
    };
    let px = rgb(png);
    let rgb_of = |c: u32| {
        let [r, g, b, _] = c.to_be_bytes();
        [r, g, b]
    };
    let left = px
        .iter()
        .filter(|p| shade_of(p, rgb_of(LEFT_ARM_COLOR)))
        .count();
    let right = px
        .iter()
        .filter(|p| shade_of(p, rgb_of(RIGHT_ARM_COLOR)))
        .count();
    (left, right)
}

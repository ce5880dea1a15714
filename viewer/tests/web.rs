//! The served web viewer (`--serve-web`) of a real cell: the page is served and reported, a
//! stream client that joins 10 s into a run still receives the run from its first state,
//! headless Chromium renders the arms (its screenshot differs from an empty viewer's), and a
//! collision the shadow twin caught is shown on the arm. With `OCTOTWIN_BLESS=1` the
//! screenshots become the docs' `web-viewer.png` and `shadow.png`.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use octotwin_core::client::CellClient;
use octotwin_core::msg::{AlarmClass, Plan, RunOutcome};
use octotwin_core::process::{ChildLog, LocalCell, free_loopback_port, spawn_local};
use octotwin_core::session::ZenohArgs;
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Robot};
use octotwin_viewer::bridge::{ALARM_COLOR, LEFT_ARM_COLOR, RIGHT_ARM_COLOR};

use common::{bless_picture, scratch};
use octotwin_testkit as common;

/// The served viewer's ports.
struct Ports {
    web: u16,
    grpc: u16,
}

/// A twin (with `twin_args`), a controller (real-time when the twin is), a shadow twin if
/// `shadow`, and a served viewer.
fn start(name: &str, dir: &Path, ports: &Ports, twin_args: &[&str], shadow: bool) -> LocalCell {
    let strings = |args: &[&str]| args.iter().map(|a| a.to_string()).collect::<Vec<_>>();
    let realtime: Vec<&str> = twin_args
        .iter()
        .copied()
        .filter(|a| *a == "--realtime")
        .collect();
    let mut processes = vec![
        ("octotwin-twin", strings(twin_args)),
        ("octotwin-controller", strings(&realtime)),
    ];
    if shadow {
        processes.push(("octotwin-twin", strings(&["--shadow"])));
    }
    let viewer = [
        "--serve-web".to_string(),
        format!("127.0.0.1:{}", ports.web),
        "--grpc-port".into(),
        ports.grpc.to_string(),
        "--memory-limit".into(),
        "256MB".into(),
    ];
    processes.push(("octotwin-viewer", viewer.to_vec()));
    spawn_local(name, &processes, dir, ChildLog::Inherit).unwrap()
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
    /// `--realtime` in `twin_args` makes the controller real-time too; `shadow` adds a
    /// shadow twin.
    fn start(name: &str, twin_args: &[&str], shadow: bool) -> Served {
        let dir = scratch(name);
        let ports = Ports {
            web: free_loopback_port().unwrap(),
            grpc: free_loopback_port().unwrap(),
        };
        let local = start(name, &dir, &ports, twin_args, shadow);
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
        let shadow = shadow.then_some(Component::Shadow);
        for c in [Component::Twin, Component::Controller, Component::Viewer]
            .into_iter()
            .chain(shadow)
        {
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
    let cell = Served::start(
        "viewer-web-late",
        &["--realtime", "--watchdog", "200"],
        false,
    );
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
    let cell = Served::start("viewer-web-browser", &[], false);
    let mut plan = tasks::build(&Robot::reference(), TaskKind::PegInHole, 2)
        .unwrap()
        .plan;
    plan.run_id = 8;
    let record = cell.client().run(&plan).unwrap();
    assert_eq!(record.outcome, RunOutcome::Completed, "{record:?}");
    let url = viewer_info(&cell).web_viewer_url.unwrap();
    browser_renders_the_arms(&cell.dir, &url, cell.ports.web);
    bless_picture(&cell.dir.join("served.png"), "web-viewer.png");
    // A browser that reads slowly costs the stream data, never the viewer's own queue.
    let info = viewer_info(&cell);
    println!("viewer after the browser: {info:?}");
    assert_eq!(info.stats.dropped, 0, "{info:?}");
    drop(cell.local);
}

#[test]
fn headless_chromium_shows_a_collision_the_shadow_caught_on_the_arm() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // 30 N·m on the left elbow (joint 2) from 0.3 s into the run, unknown to the controller
    // and the shadow (tests/shadow.rs checks the detection): early, because a software-
    // rendered browser replays the run slowly and the picture must reach the alarm.
    let twin = ["--noise-seed", "1", "--fault", "torque:2:0.3:30"];
    let cell = Served::start("viewer-web-shadow", &twin, true);
    let (alarms, _sub) = common::alarm_stream(&cell.session, &cell.keys);
    let record = cell.client().run(&elbow_nudge(9)).unwrap();
    let alarm = alarms
        .recv_timeout(Duration::from_secs(10))
        .expect("the shadow's alarm");
    println!("run {:?}, first alarm {alarm:?}", record.outcome);
    assert_eq!((alarm.class, alarm.joint), (AlarmClass::Collision, 2));
    let url = viewer_info(&cell).web_viewer_url.unwrap();
    let mut browser = match Browser::launch(&cell.dir.join("profile")) {
        Ok(b) => b,
        Err(why) => {
            eprintln!("SKIPPED (browser part): chromium cannot start ({why})");
            return;
        }
    };
    browser.open(&format!("{url}&renderer=webgl"));
    let drawn =
        |s: &Shot, _| s.arms.0 > ARM_PIXELS && s.arms.1 > ARM_PIXELS && s.marker > MARKER_PIXELS;
    let shot = browser.settled(Duration::from_secs(120), drawn);
    let png = cell.dir.join("shadow.png");
    std::fs::write(&png, &shot.png).unwrap();
    let ((left, right), marker) = (shot.arms, shot.marker);
    println!("arm pixels {left} left, {right} right; alarm marker {marker}");
    assert!(
        left > ARM_PIXELS && right > ARM_PIXELS && marker > MARKER_PIXELS,
        "arm pixels {left} left, {right} right; alarm marker {marker}"
    );
    bless_picture(&png, "shadow.png");
    let info = viewer_info(&cell);
    assert_eq!(info.stats.dropped, 0, "{info:?}");
}

/// A short plan: from the B-shape's start pose, the left elbow 0.1 rad out and back
/// (p_tot 1.8 s).
fn elbow_nudge(run_id: u64) -> Plan {
    let start = tasks::build(&Robot::reference(), TaskKind::BShape, 2)
        .unwrap()
        .plan;
    let rest = start.via[0];
    let mut out = rest;
    out[2] += 0.1;
    Plan {
        run_id,
        via: vec![rest, out, rest],
        segment_times: vec![0.7, 0.7],
        transition_times: vec![0.2, 0.3, 0.2],
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: "elbow nudge".into(),
        ..start
    }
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
    // The 42 MB Wasm loads and compiles, the stream replays: poll until the arms are drawn
    // and the replay is over (they stand still).
    browser.open(&format!("{url}&renderer=webgl"));
    let drawn = |s: &Shot, _| s.arms.0 > ARM_PIXELS && s.arms.1 > ARM_PIXELS;
    let connected = browser.settled(Duration::from_secs(120), drawn);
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

/// Longest wait for a replay to end once the page shows what a test waits for (a software-
/// rendered browser on a busy host replays a run slower than it ran).
const SETTLE: Duration = Duration::from_secs(60);

/// Pixels of an arm's colour that show it drawn.
const ARM_PIXELS: usize = 300;
/// Pixels of the alarm's red in the 3D view that show the alarm marker drawn.
const MARKER_PIXELS: usize = 100;

/// A screenshot, its arm pixels and its alarm marker's.
struct Shot {
    png: Vec<u8>,
    arms: (usize, usize),
    marker: usize,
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
            "420",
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
        let px = rgb(&png);
        let arms = (
            shades(&px, LEFT_ARM_COLOR, 1.0),
            shades(&px, RIGHT_ARM_COLOR, 1.0),
        );
        // The live tab's left three fifths: the 3D view (the plots right of it draw their
        // limits in the same red).
        let marker = shades(&px, ALARM_COLOR, 0.55);
        Shot { png, arms, marker }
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

impl Browser {
    /// [`Browser::wait_for`] `done`, then screenshots every 3 s until one equals the one
    /// before (the replay is over, the page stands still), for at most [`SETTLE`]: the last.
    fn settled(&mut self, timeout: Duration, done: impl Fn(&Shot, Duration) -> bool) -> Shot {
        let mut shot = self.wait_for(timeout, done);
        let deadline = Instant::now() + SETTLE;
        while Instant::now() < deadline {
            std::thread::sleep(Duration::from_secs(3));
            let next = self.screenshot();
            if next.png == shot.png {
                return next;
            }
            shot = next;
        }
        shot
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

/// Width and RGB pixels of a PNG.
fn rgb(png: &[u8]) -> (usize, Vec<[u8; 3]>) {
    let decoder = png::Decoder::new(std::io::Cursor::new(png));
    let mut reader = decoder.read_info().unwrap();
    let mut pixels = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut pixels).unwrap();
    let channels = info.color_type.samples();
    let px = pixels[..info.buffer_size()]
        .chunks(channels)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    (info.width as usize, px)
}

/// Mean brightness (0–255).
fn brightness(png: &[u8]) -> f64 {
    let (_, px) = rgb(png);
    let sum: f64 = px
        .iter()
        .map(|p| p.iter().map(|&c| f64::from(c)).sum::<f64>() / 3.0)
        .sum();
    sum / px.len().max(1) as f64
}

/// Pixels of `colour` (RGBA, any shade) in the left `left` of the width of `(width, px)`.
fn shades(&(width, ref px): &(usize, Vec<[u8; 3]>), colour: u32, left: f64) -> usize {
    let [r, g, b, _] = colour.to_be_bytes();
    let c = [r, g, b].map(f64::from);
    let kc: f64 = c.iter().sum();
    let shade_of = |p: &[u8; 3]| {
        // The same colour under the 3D view's lighting: scaled by 0.4–1.2.
        let s = p.iter().map(|&v| f64::from(v)).sum::<f64>() / kc;
        (0.4..1.2).contains(&s) && (0..3).all(|i| (f64::from(p[i]) - s * c[i]).abs() < 18.0)
    };
    let x_max = (left * width as f64) as usize;
    px.iter()
        .enumerate()
        .filter(|(i, p)| i % width.max(1) < x_max && shade_of(p))
        .count()
}

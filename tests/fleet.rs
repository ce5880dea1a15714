//! `octotwin fleet` over real cells: three cells of real twins and controllers (one runs a
//! short plan; one also has a stand-in viewer that reports a web page and a stand-in shadow
//! that raises an alarm), read through `/fleet.json` and in headless Chromium (SKIPPED where
//! chromium cannot start), a killed twin shown down within 2 s; and a mutual-TLS cell
//! watched with the viewer's certificate and configuration.

use octotwin_testkit as common;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use octotwin_core::msg::{AlarmClass, Plan, ShadowAlarm};
use octotwin_core::process::{ChildGuard, free_loopback_port, sibling_binary};
use octotwin_core::session::ZenohArgs;
use octotwin_core::{Component, JOINTS, Keys, Message, Robot};
use serde_json::Value;
use zenoh::Wait;

/// The web page address the stand-in viewer reports.
const WEB_VIEWER_URL: &str = "http://127.0.0.1:9/?url=rerun%2Bhttp://127.0.0.1:9/proxy";
/// How soon a vanished component must show as down (the goal).
const SHOWN_DOWN_WITHIN: Duration = Duration::from_secs(2);

/// The two tests run one after the other: each runs a lockstep plan on debug builds, and the
/// other's start-up (a dozen processes meeting by gossip, Chromium) can stall it on 2 cores.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A short plan: the left elbow 0.1 rad out and back to rest, p_tot 1.6 s.
fn nudge(run_id: u64) -> Plan {
    let mut end = [0.0; JOINTS];
    end[2] = 0.1;
    Plan {
        schema: Plan::VERSION,
        run_id,
        via: vec![[0.0; JOINTS], end],
        segment_times: vec![1.0],
        transition_times: vec![0.3, 0.3],
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: "fleet nudge".into(),
    }
}

/// A running `octotwin fleet` and its HTTP address.
struct Fleet {
    _child: ChildGuard,
    http: SocketAddr,
}

/// Starts `octotwin fleet` in `dir` with `zenoh` arguments, and waits for its HTTP server.
fn start_fleet(dir: &Path, zenoh: &[String]) -> Fleet {
    let http: SocketAddr = format!("127.0.0.1:{}", free_loopback_port().unwrap())
        .parse()
        .unwrap();
    let child = Command::new(sibling_binary("octotwin").unwrap())
        .arg("fleet")
        .args(["--http", &http.to_string()])
        .args(zenoh)
        .current_dir(dir)
        .stdout(Stdio::null())
        .spawn()
        .expect("octotwin fleet starts");
    let fleet = Fleet {
        _child: ChildGuard(child),
        http,
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    while common::http_get(http, "/fleet.json").is_err() {
        assert!(
            Instant::now() < deadline,
            "the fleet's HTTP server never answered"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    fleet
}

/// `/fleet.json`, parsed.
fn fleet_json(http: SocketAddr) -> Value {
    let (status, body) = common::http_get(http, "/fleet.json").expect("fleet.json");
    assert_eq!(status, 200, "{body}");
    serde_json::from_str(&body).expect("fleet.json is JSON")
}

/// Polls `/fleet.json` every 20 ms until `ok` holds, up to `timeout`; the last table either way.
fn wait_for(
    http: SocketAddr,
    timeout: Duration,
    ok: impl Fn(&Value) -> bool,
) -> Result<Value, Value> {
    let deadline = Instant::now() + timeout;
    loop {
        let fleet = fleet_json(http);
        if ok(&fleet) {
            return Ok(fleet);
        }
        if Instant::now() >= deadline {
            return Err(fleet);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The row of cell `name`.
fn cell<'a>(fleet: &'a Value, name: &str) -> &'a Value {
    let cells = fleet["cells"].as_array().map_or(&[][..], Vec::as_slice);
    cells
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or(&Value::Null)
}

/// The presence of `component` in cell `name`.
fn presence<'a>(fleet: &'a Value, name: &str, component: &str) -> &'a str {
    cell(fleet, name)["components"][component]
        .as_str()
        .unwrap_or("")
}

/// A stand-in for a cell's viewer (its token and an `info` that reports a web page) and
/// shadow twin (its token; the test publishes its alarms), on a session the fleet connects to.
struct StandIns {
    session: zenoh::Session,
    keys: Keys,
    endpoint: String,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    _info: zenoh::query::Queryable<()>,
}

fn stand_ins(cell: &str) -> StandIns {
    let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
    let args = ZenohArgs::endpoints(cell, std::slice::from_ref(&endpoint), &[]);
    let (session, keys) = (args.open(Component::Viewer).unwrap(), args.keys().unwrap());
    let token = |c| {
        session
            .liveliness()
            .declare_token(keys.alive(c))
            .wait()
            .unwrap()
    };
    let tokens = vec![token(Component::Viewer), token(Component::Shadow)];
    let (info_keys, robot) = (keys.clone(), Robot::reference());
    let info = session
        .declare_queryable(keys.info(Component::Viewer))
        .callback(move |query| {
            let config = octotwin_core::msg::ViewerInfo {
                stats: Default::default(),
                web_viewer_url: Some(WEB_VIEWER_URL.into()),
                web_stream_dropped: Some(0),
            };
            octotwin_core::session::reply_info(
                &query,
                Component::Viewer,
                &info_keys,
                &robot,
                &config,
            );
        })
        .wait()
        .unwrap();
    StandIns {
        session,
        keys,
        endpoint,
        _tokens: tokens,
        _info: info,
    }
}

/// Headless Chromium on the fleet page, with a profile of its own.
struct Browser {
    program: &'static str,
    profile: PathBuf,
    url: String,
}

impl Browser {
    /// Chromium on the page of the fleet at `http`, or why it cannot start.
    fn new(dir: &Path, http: SocketAddr) -> Result<Browser, String> {
        Ok(Browser {
            program: common::chromium()?,
            profile: dir.join("profile"),
            url: format!("http://{http}/"),
        })
    }

    /// Runs the page for 3 s of virtual time with `args`; its stdout. The page must log
    /// nothing to the console.
    fn run(&self, args: &[&str]) -> String {
        let out = Command::new(self.program)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--enable-logging=stderr",
            ])
            .args([
                "--v=0",
                "--window-size=1440,260",
                "--virtual-time-budget=3000",
            ])
            .arg(format!("--user-data-dir={}", self.profile.display()))
            .args(args)
            .arg(&self.url)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "chromium failed: {stderr}");
        let console: Vec<&str> = stderr.lines().filter(|l| l.contains("CONSOLE")).collect();
        assert!(console.is_empty(), "console messages: {console:?}");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// The DOM once the page's script has run.
    fn dump(&self) -> String {
        self.run(&["--dump-dom"])
    }

    /// A screenshot of the page into `png`.
    fn screenshot(&self, png: &Path) {
        self.run(&[&format!("--screenshot={}", png.display())]);
        let size = std::fs::metadata(png).map_or(0, |m| m.len());
        assert!(size > 10_000, "screenshot of {size} bytes");
    }
}

/// The value of attribute `name` in the first tag of `text`.
fn attr<'a>(text: &'a str, name: &str) -> Option<&'a str> {
    let tag = &text[..text.find('>')?];
    let from = tag.find(&format!(" {name}=\""))? + name.len() + 3;
    Some(&tag[from..from + tag[from..].find('"')?])
}

/// The row of cell `name` in a dumped DOM, from `<tr` to `</tr>`.
fn dom_row<'a>(dom: &'a str, name: &str) -> Option<&'a str> {
    let row = &dom[dom.find(&format!("<tr data-cell=\"{name}\""))?..];
    Some(&row[..row.find("</tr>")?])
}

/// The `data-state` of `component` in cell `name`'s row of a dumped DOM.
fn dom_state<'a>(dom: &'a str, name: &str, component: &str) -> Option<&'a str> {
    let row = dom_row(dom, name)?;
    let mut cells = row.match_indices("<td ").map(|(i, _)| &row[i..]);
    let td = cells.find(|td| attr(td, "data-component") == Some(component))?;
    attr(td, "data-state")
}

/// Asserts that the page, as Chromium ran it, shows every cell with `expected` states.
fn assert_page_shows(dom: &str, expected: &[(&str, [&str; 5])]) {
    assert!(dom.contains("3 cells"), "summary not drawn: {dom}");
    for (name, states) in expected {
        for (component, state) in ["twin", "controller", "optimizer", "viewer", "shadow"]
            .iter()
            .zip(states)
        {
            assert_eq!(
                dom_state(dom, name, component),
                Some(*state),
                "{name} {component} in the page: {dom}"
            );
        }
    }
}

/// Three cells of twin + controller, stand-ins for the third's viewer and shadow, and a fleet
/// connected to all of them (with its scratch directory).
fn three_cells_and_a_fleet(names: [&str; 3]) -> (Vec<common::TestCell>, StandIns, Fleet, PathBuf) {
    let cells: Vec<common::TestCell> = names.map(common::twin_and_controller).into();
    let extras = stand_ins(names[2]);
    let dir = common::scratch("fleet");
    // Nobody connects to the fleet: any port (a free one picked now could be taken by the
    // time it starts).
    let mut zenoh = vec!["-l".to_string(), "tcp/127.0.0.1:0".into()];
    let endpoints = cells.iter().flat_map(|c| &c.local.endpoints);
    for endpoint in endpoints.chain([&extras.endpoint]) {
        zenoh.extend(["-e".into(), endpoint.clone()]);
    }
    let fleet = start_fleet(&dir, &zenoh);
    let (page, json) = (
        common::http_get(fleet.http, "/").unwrap(),
        common::http_get(fleet.http, "/fleet.json?x=1"),
    );
    assert_eq!((page.0, json.unwrap().0), (200, 200));
    assert!(page.1.contains("<script>"));
    assert_eq!(common::http_get(fleet.http, "/nothing").unwrap().0, 404);
    (cells, extras, fleet, dir)
}

/// (a) Every cell with its components, the stand-in viewer's web page address.
fn assert_listed(http: SocketAddr, names: [&str; 3]) {
    let all_up = |f: &Value| {
        let up = |n: &str, c: &str| presence(f, n, c) == "up";
        names.iter().all(|n| up(n, "twin") && up(n, "controller"))
            && up(names[2], "viewer")
            && cell(f, names[2])["viewer_url"] == WEB_VIEWER_URL
    };
    let table = wait_for(http, Duration::from_secs(20), all_up)
        .unwrap_or_else(|f| panic!("not every cell up: {f:#}"));
    assert_eq!(table["cells"].as_array().unwrap().len(), 3, "{table:#}");
    for name in names {
        let c = cell(&table, name);
        let extra = if name == names[2] { "up" } else { "absent" };
        let want = serde_json::json!({"twin": "up", "controller": "up", "optimizer": "absent",
                                      "viewer": extra, "shadow": extra});
        assert_eq!(c["components"], want, "{name}");
        assert_eq!(c["run"], Value::Null, "{name}");
    }
    assert_eq!(cell(&table, names[0])["viewer_url"], Value::Null);
}

/// One alarm of the stand-in shadow and one unreadable status: counted, nothing breaks.
fn assert_alarm_and_rejection(http: SocketAddr, extras: &StandIns, name: &str) {
    let alarm = ShadowAlarm {
        schema: ShadowAlarm::VERSION,
        class: AlarmClass::Collision,
        joint: 6,
        step: 812,
        sim_time: 0.812,
        value: 31.5,
        threshold: 12.0,
        refined: false,
    };
    let put = |key: String, payload: Vec<u8>| extras.session.put(key, payload).wait().unwrap();
    put(extras.keys.shadow_alarm(), alarm.encode());
    put(extras.keys.controller_status(), b"{\"schema\":".to_vec());
    let table = wait_for(http, Duration::from_secs(5), |f| {
        cell(f, name)["alarms"]["count"] == 1 && f["rejected"] == 1
    })
    .unwrap_or_else(|f| panic!("alarm or rejection not seen: {f:#}"));
    assert_eq!(cell(&table, name)["alarms"]["last"]["class"], "collision");
}

/// A short run in `c`: the fleet shows its record's p_tot and outcome, then the cell idle.
fn assert_run_shown(http: SocketAddr, c: &common::TestCell) {
    let record = c.client().run(&nudge(41)).expect("the nudge runs");
    assert!((record.planned_p_tot - 1.6).abs() < 1e-12);
    let done = |f: &Value| cell(f, &c.name)["last_run"]["run_id"] == 41;
    let table = wait_for(http, Duration::from_secs(5), done)
        .unwrap_or_else(|f| panic!("the run's record not shown: {f:#}"));
    let last = &cell(&table, &c.name)["last_run"];
    assert_eq!(last["outcome"], "completed", "{last}");
    assert_eq!(last["planned_p_tot"].as_f64(), Some(record.planned_p_tot));
    assert_eq!(last["achieved_p_tot"].as_f64(), Some(record.achieved_p_tot));
    assert_eq!(last["trip"], Value::Null);
    let idle = wait_for(http, Duration::from_secs(5), |f| {
        cell(f, &c.name)["last_event"]["event"] == "completed"
    });
    assert!(idle.is_ok_and(|f| cell(&f, &c.name)["run"].is_null()));
}

/// (b) The page as Chromium runs it: every row with its states, the run, the link, the alarm.
fn assert_page(browser: &Browser, names: [&str; 3]) {
    let dom = browser.dump();
    let plain = ["up", "up", "absent", "absent", "absent"];
    let full = ["up", "up", "absent", "up", "up"];
    assert_page_shows(
        &dom,
        &[(names[0], plain), (names[1], plain), (names[2], full)],
    );
    let row_a = dom_row(&dom, names[0]).unwrap();
    assert!(
        row_a.contains("run 41 completed") && row_a.contains("p_tot 1.600 s"),
        "{row_a}"
    );
    let row_c = dom_row(&dom, names[2]).unwrap();
    assert!(
        row_c.contains("open viewer") && row_c.contains("collision right_3"),
        "{row_c}"
    );
}

/// Kills `c`'s twin and returns how long until `/fleet.json` showed it down (at most
/// [`SHOWN_DOWN_WITHIN`]), and the table then.
fn kill_twin(http: SocketAddr, c: &mut common::TestCell) -> (Duration, Value) {
    assert!(c.local.stop("octotwin-twin"));
    let killed = Instant::now();
    let down = wait_for(http, SHOWN_DOWN_WITHIN, |f| {
        presence(f, &c.name, "twin") == "down"
    });
    let after = killed.elapsed();
    let table = down.unwrap_or_else(|f| panic!("twin not down after {after:?}: {f:#}"));
    assert!(after <= SHOWN_DOWN_WITHIN, "{after:?}");
    (after, table)
}

#[test]
fn the_fleet_lists_three_cells_and_shows_a_killed_twin_down_within_2_s() {
    let _serial = serial();
    let names = ["fleet-a", "fleet-b", "fleet-c"];
    let (mut cells, extras, fleet, dir) = three_cells_and_a_fleet(names);
    assert_listed(fleet.http, names);
    assert_alarm_and_rejection(fleet.http, &extras, names[2]);
    assert_run_shown(fleet.http, &cells[0]);
    let browser = Browser::new(&dir, fleet.http);
    match &browser {
        Ok(b) => assert_page(b, names),
        Err(why) => eprintln!("SKIPPED: chromium cannot start ({why}): the page in a browser"),
    }

    let (after, table) = kill_twin(fleet.http, &mut cells[1]);
    eprintln!(
        "fleet: the killed twin of {} shown down {:.0} ms after the kill",
        names[1],
        after.as_secs_f64() * 1e3
    );
    assert_eq!(presence(&table, names[1], "controller"), "up");
    assert_eq!(presence(&table, names[0], "twin"), "up");
    if let Ok(b) = &browser {
        assert_eq!(dom_state(&b.dump(), names[1], "twin"), Some("down"));
        let png = dir.join("fleet.png");
        b.screenshot(&png);
        eprintln!("fleet: screenshot of the page in {}", png.display());
        common::bless_picture(&png, "fleet.png");
    }
}

/// Certificates of the TLS deployment's roles under `dir/pki`, each role's copied to
/// `dir/ROLE/certs` (its working directory).
fn tls_certificates(dir: &Path, deploy: &Path) {
    let roles = [
        "twin=127.0.0.1",
        "controller=127.0.0.1",
        "viewer=127.0.0.1",
        "operator",
    ];
    let status = Command::new(deploy.join("make-certs.sh"))
        .arg(dir.join("pki"))
        .args(roles)
        .stdout(Stdio::null())
        .status()
        .expect("deploy/tls/make-certs.sh runs (needs openssl)");
    assert!(status.success(), "make-certs.sh failed");
    for role in roles.map(|r| r.split('=').next().unwrap_or(r)) {
        common::copy_dir(&dir.join("pki").join(role), &dir.join(role).join("certs"));
    }
}

/// `command` (a binary and its subcommand, if any) of cell `cell` with the TLS deployment's
/// config for `role` and `args`, in `dir/ROLE`.
fn tls_process(dir: &Path, cell: &str, role: &str, command: &[&str], args: &[&str]) -> Command {
    let config = common::repo_path("deploy/tls").join(format!("{role}.json5"));
    let mut cmd = Command::new(sibling_binary(command[0]).unwrap());
    cmd.args(&command[1..])
        .arg("-c")
        .arg(config)
        .args(["--cell", cell])
        .args(args)
        .current_dir(dir.join(role));
    cmd
}

#[test]
fn the_fleet_watches_a_mutual_tls_cell_with_the_viewers_role() {
    let _serial = serial();
    let (dir, name) = (common::scratch("fleet-tls"), "fleet-tls");
    tls_certificates(&dir, &common::repo_path("deploy/tls"));
    let endpoint = || format!("tls/127.0.0.1:{}", free_loopback_port().unwrap());
    let (twin, controller) = (endpoint(), endpoint());
    let spawn = |role, binary, args: &[&str]| {
        ChildGuard(
            tls_process(&dir, name, role, &[binary], args)
                .spawn()
                .unwrap(),
        )
    };
    let _twin = spawn("twin", "octotwin-twin", &["-l", &twin]);
    let args = ["-e", &twin, "-l", &controller];
    let _controller = spawn("controller", "octotwin-controller", &args);
    // The fleet with the viewer's certificate and configuration (listening elsewhere than a
    // viewer on the same host would: nobody connects to it here, so on any port).
    let viewer = common::repo_path("deploy/tls/viewer.json5")
        .display()
        .to_string();
    let zenoh = [
        "-c",
        &viewer,
        "-l",
        "tls/127.0.0.1:0",
        "-e",
        &twin,
        "-e",
        &controller,
    ];
    let fleet = start_fleet(&dir.join("viewer"), &zenoh.map(String::from));
    let up =
        |f: &Value| presence(f, name, "twin") == "up" && presence(f, name, "controller") == "up";
    wait_for(fleet.http, Duration::from_secs(30), up)
        .unwrap_or_else(|f| panic!("TLS cell not seen: {f:#}"));

    // An operator's run: the fleet sees its status and record through the controller's ACL.
    let plan = dir.join("operator/nudge.json");
    std::fs::write(&plan, nudge(51).encode()).unwrap();
    let plan = plan.display().to_string();
    let args = [
        "-e",
        &twin,
        "-e",
        &controller,
        "--wait",
        "30",
        "--plan",
        &plan,
    ];
    let mut run = tls_process(&dir, name, "operator", &["octotwin", "run"], &args);
    common::stdout_of_success(&mut run);
    let done = |f: &Value| cell_run(f, name) == Some(51);
    let table = wait_for(fleet.http, Duration::from_secs(10), done)
        .unwrap_or_else(|f| panic!("the TLS run not shown: {f:#}"));
    assert_eq!(cell(&table, name)["last_run"]["outcome"], "completed");
    assert_eq!(cell(&table, name)["last_event"]["event"], "completed");
    assert_eq!(table["rejected"], 0);
}

/// The run id of cell `name`'s last record.
fn cell_run(fleet: &Value, name: &str) -> Option<u64> {
    cell(fleet, name)["last_run"]["run_id"].as_u64()
}

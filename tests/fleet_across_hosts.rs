//! A factory of cells across hosts (network namespaces on one machine): four cell networks,
//! each a host with its router (`octotwin router`, `deploy/routers/router.json5` listing the
//! network's own cells) and 4 lockstep cells of real twins and controllers, and a central
//! host with its router, the fleet page, two evaluation workers and this test. The routers
//! mesh over mutual TLS through the central one.
//!
//! - Every cell runs a long lockstep plan (sent with the optimiser service's role); the
//!   fleet page lists all 16 cells, twin and controller up, within 2 s of its start.
//! - A robust optimisation runs its evaluations on the two workers while the cells run.
//! - Cell A's credentials cannot command cell B (another network's): a command put on B's
//!   key never arrives, the same put on A's does.
//! - Killing one network's router marks its 4 cells down on the fleet page and only those:
//!   the 12 others stay up and keep stepping; when it restarts its cells come back and each
//!   runs a plan to completion again.
//!
//! Where the machine cannot make namespaces (not root, no iproute2), the test says SKIPPED.

use octotwin_testkit as common;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::netns::Lan;
use common::routers::{self, FORGED_STEP, commands_seen, forged_command};
use octotwin_core::client::CellClient;
use octotwin_core::msg::{RunOutcome, TwinInfo};
use octotwin_core::process::{ChildGuard, free_loopback_port, sibling_binary};
use octotwin_core::{Component, Keys};
use serde_json::Value;
use zenoh::{Config, Session, Wait};

/// The cell networks, and the cells on each.
const NETWORKS: [&str; 4] = ["net1", "net2", "net3", "net4"];
const CELLS_PER_NETWORK: usize = 4;
/// The central host.
const CENTRAL: &str = "central";
/// The key space of the evaluation workers.
const FARM: &str = "farm";
/// The clients' port and the routers' mesh port on every router (deploy/routers/router.json5).
const CLIENT_PORT: u16 = 7447;
const MESH_PORT: u16 = 7448;
/// How long a router that joined the mesh is given before its clients declare anything.
const MESH_SETTLES: Duration = Duration::from_secs(1);
/// How soon the fleet page must list every cell (the goal).
const LISTED_WITHIN: Duration = Duration::from_secs(2);
/// Liveness: 40 debug-build processes start on a 2-core machine.
const UP: Duration = Duration::from_secs(180);
/// Sim time of the long runs, s: longer than the test lasts, whatever the machine's speed.
const LONG_RUN: f64 = 1000.0;

fn cell_names(network: &str) -> Vec<String> {
    (1..=CELLS_PER_NETWORK)
        .map(|j| format!("{network}c{j}"))
        .collect()
}

/// The factory: its hosts, its scratch directory, its routers and cells.
struct Factory {
    lan: Lan,
    dir: PathBuf,
    routers: BTreeMap<String, ChildGuard>,
    _cells: Vec<ChildGuard>,
}

impl Factory {
    fn router_endpoint(&self, host: &str) -> String {
        format!("tcp/{}:{CLIENT_PORT}", self.lan.address(host))
    }

    /// The client configuration of `role` on `host`'s router.
    fn client_config(&self, host: &str, role: &str) -> PathBuf {
        routers::client_config(&self.dir, &self.router_endpoint(host), role)
    }

    /// Starts `host`'s router (a cell network's connects to the central one over TLS).
    fn start_router(&mut self, host: &str) {
        let dir = self.dir.join(format!("router-{host}"));
        let mut cmd = self.lan.command(host, sibling_binary("octotwin").unwrap());
        cmd.args(["router", "-c"]).arg(dir.join("router.json5"));
        if host != CENTRAL {
            cmd.args([
                "-e",
                &format!("tls/{}:{MESH_PORT}", self.lan.address(CENTRAL)),
            ]);
        }
        let child = cmd.current_dir(&dir).spawn().expect("router starts");
        self.routers.insert(host.into(), ChildGuard(child));
        let addr: SocketAddr = format!("{}:{CLIENT_PORT}", self.lan.address(host))
            .parse()
            .unwrap();
        let router = self.routers.get_mut(host).unwrap();
        router
            .await_listening(addr, UP)
            .unwrap_or_else(|e| panic!("{host}'s router: {e:#}"));
    }

    /// `binary` of `cell` on `host`, a client of its router as role `{cell}-{component}`.
    fn spawn_component(&self, host: &str, binary: &str, cell: &str, component: &str) -> ChildGuard {
        let config = self.client_config(host, &format!("{cell}-{component}"));
        let dir = self.dir.join(format!("{cell}-{component}"));
        std::fs::create_dir_all(&dir).unwrap();
        let child = self
            .lan
            .command(host, sibling_binary(binary).unwrap())
            .arg("-c")
            .arg(config)
            .args(["--cell", cell])
            .current_dir(dir)
            .spawn()
            .expect("component starts");
        ChildGuard(child)
    }

    /// A session of `role` on `host`'s router (this test runs on the central host).
    fn session(&self, host: &str, role: &str) -> Session {
        let config = Config::from_file(self.client_config(host, role)).unwrap();
        zenoh::open(config).wait().expect("session")
    }
}

/// Hosts, certificates, credentials and router configurations; this thread moves onto the
/// central host.
fn build_factory() -> Factory {
    let tag = 100 + (std::process::id() % 100) as u8;
    let hosts: Vec<&str> = NETWORKS.iter().copied().chain([CENTRAL]).collect();
    let lan = Lan::new(tag, &hosts);
    let dir = common::scratch("fleet-across-hosts");
    let addresses: Vec<String> = hosts.iter().map(|h| lan.address(h)).collect();
    common::make_certs(
        &dir.join("pki"),
        &[&format!("router={}", addresses.join(","))],
    );
    let all_cells: Vec<String> = NETWORKS.iter().flat_map(|n| cell_names(n)).collect();
    for host in &hosts {
        let router_dir = dir.join(format!("router-{host}"));
        common::copy_dir(&dir.join("pki/router"), &router_dir.join("certs"));
        routers::credentials(&router_dir, &all_cells);
        let own = if *host == CENTRAL {
            Vec::new()
        } else {
            cell_names(host)
        };
        routers::router_config(&router_dir, &own);
    }
    lan.enter(CENTRAL);
    Factory {
        lan,
        dir,
        routers: BTreeMap::new(),
        _cells: Vec::new(),
    }
}

/// Starts `octotwin fleet` on the central host as role `fleet`; its HTTP address.
fn start_fleet(factory: &Factory) -> (ChildGuard, SocketAddr) {
    let http: SocketAddr = format!("127.0.0.1:{}", free_loopback_port().unwrap())
        .parse()
        .unwrap();
    let child = Command::new(sibling_binary("octotwin").unwrap())
        .args(["fleet", "--http", &http.to_string(), "-c"])
        .arg(factory.client_config(CENTRAL, "fleet"))
        .current_dir(&factory.dir)
        .stdout(Stdio::null())
        .spawn()
        .expect("octotwin fleet starts");
    (ChildGuard(child), http)
}

/// `/fleet.json`'s presence of twin and controller per cell name, if the page answers.
fn presence(http: SocketAddr) -> Option<BTreeMap<String, (String, String)>> {
    let (status, body) = common::http_get(http, "/fleet.json").ok()?;
    let table: Value = serde_json::from_str(&body).ok().filter(|_| status == 200)?;
    let cells = table["cells"].as_array()?;
    Some(
        cells
            .iter()
            .map(|c| {
                let of = |k: &str| c["components"][k].as_str().unwrap_or("?").to_string();
                (
                    c["name"].as_str().unwrap_or("?").to_string(),
                    (of("twin"), of("controller")),
                )
            })
            .collect(),
    )
}

/// Whether every cell of `cells` shows twin and controller as `state` in `table`.
fn all_are(table: &BTreeMap<String, (String, String)>, cells: &[String], state: &str) -> bool {
    cells
        .iter()
        .all(|c| table.get(c).is_some_and(|(t, k)| t == state && k == state))
}

/// Polls the fleet page every 20 ms until `ok` holds for its table (checking `always` on
/// every table on the way), up to `timeout`; how long it took.
fn poll_fleet(
    http: SocketAddr,
    timeout: Duration,
    ok: impl Fn(&BTreeMap<String, (String, String)>) -> bool,
    always: impl Fn(&BTreeMap<String, (String, String)>),
) -> Result<Duration, String> {
    let start = Instant::now();
    let mut last = None;
    while start.elapsed() < timeout {
        if let Some(table) = presence(http) {
            always(&table);
            if ok(&table) {
                return Ok(start.elapsed());
            }
            last = Some(table);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Err(format!("{last:?}"))
}

/// The twin's integrated steps of each of `cells` (every one must answer its `info`).
fn steps(session: &Session, cells: &[String]) -> BTreeMap<String, u64> {
    cells
        .iter()
        .map(|cell| {
            let keys = Keys::new(cell).unwrap();
            let info: TwinInfo = CellClient {
                session,
                keys: &keys,
            }
            .info(Component::Twin)
            .unwrap_or_else(|e| panic!("{cell}'s twin did not answer its info: {e:#}"));
            (cell.clone(), info.stats.steps)
        })
        .collect()
}

/// `octotwin-optimizer` on the central host: a robust search (2 plants) on the farm's
/// workers; returns the child, whose stderr carries its tally.
fn start_optimiser(factory: &Factory) -> std::process::Child {
    Command::new(sibling_binary("octotwin-optimizer").unwrap())
        .args(["--task", "peg-in-hole", "--robust", "2", "--max-runs", "2"])
        .args(["--out", "best.json", "--journal", "journal.jsonl"])
        .args(["--workers", "--cell", FARM, "-c"])
        .arg(factory.client_config(CENTRAL, "optimizer"))
        .current_dir(&factory.dir)
        .stderr(Stdio::piped())
        .spawn()
        .expect("the optimiser starts")
}

/// Starts the two workers of the farm on the central host.
fn start_workers(factory: &Factory) -> Vec<ChildGuard> {
    ["w1", "w2"]
        .iter()
        .map(|id| {
            let child = Command::new(sibling_binary("octotwin-optimizer").unwrap())
                .args(["worker", "--cell", FARM, "--id", id, "--threads", "1", "-c"])
                .arg(factory.client_config(CENTRAL, "worker"))
                .current_dir(&factory.dir)
                .spawn()
                .expect("a worker starts");
            ChildGuard(child)
        })
        .collect()
}

fn check_acl(factory: &Factory, watcher: &Session) {
    let (a, b) = (
        cell_names(NETWORKS[0])[0].clone(),
        cell_names(NETWORKS[1])[0].clone(),
    );
    let intruder = factory.session(NETWORKS[0], &format!("{a}-controller"));
    let put = |cell: &str| {
        let keys = Keys::new(cell).unwrap();
        let intruder = &intruder;
        move || {
            intruder
                .put(keys.command(), forged_command())
                .wait()
                .expect("a put is sent (the router drops what the role may not send)")
        }
    };
    let on_b = commands_seen(watcher, &Keys::new(&b).unwrap(), put(&b));
    assert!(
        !on_b.contains(&FORGED_STEP),
        "cell {a}'s credentials commanded cell {b}"
    );
    assert!(
        !on_b.is_empty(),
        "cell {b}'s own commands never reached the central host"
    );
    let on_a = commands_seen(watcher, &Keys::new(&a).unwrap(), put(&a));
    assert!(
        on_a.contains(&FORGED_STEP),
        "the put on cell {a} never came"
    );
}

/// Waits for the optimiser and checks that its evaluations ran on the workers.
fn check_optimiser(optimiser: std::process::Child) {
    let out = optimiser.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the optimiser failed: {stderr}");
    let tally = stderr
        .lines()
        .find(|l| l.starts_with("evaluations:"))
        .unwrap_or_else(|| panic!("no tally: {stderr}"));
    eprintln!("{tally}");
    assert!(
        tally.contains(" 0 in this process") && !tally.starts_with("evaluations: 0 "),
        "the evaluations did not run on the workers: {tally}"
    );
}

#[test]
fn sixteen_cells_on_four_networks_behind_routers() {
    if let Err(why) = common::netns::available() {
        eprintln!("SKIPPED the fleet across hosts: network namespaces unavailable here ({why})");
        return;
    }
    let mut factory = build_factory();
    // One network at a time: its router joins the mesh and settles before its cells
    // declare anything, and its cells are seen from the central host before the next
    // network starts. (A cell router of zenoh 1.10.2 panicked once, in a `.ci/run`, when four
    // routers and 32 clients joined at once: "Received router declaration with unknown
    // routing context id", then `assertion failed: self.owns(ctx.src_face)` in
    // `hat/peer/queries.rs` — declarations that outran the routers' link state.)
    factory.start_router(CENTRAL);
    let watcher = factory.session(CENTRAL, "fleet");
    for network in NETWORKS {
        factory.start_router(network);
        std::thread::sleep(MESH_SETTLES);
        for cell in cell_names(network) {
            for (binary, component) in [
                ("octotwin-twin", "twin"),
                ("octotwin-controller", "controller"),
            ] {
                let child = factory.spawn_component(network, binary, &cell, component);
                factory._cells.push(child);
            }
        }
        for cell in cell_names(network) {
            let keys = Keys::new(&cell).unwrap();
            let client = CellClient {
                session: &watcher,
                keys: &keys,
            };
            for c in [Component::Twin, Component::Controller] {
                client
                    .wait_for(c, UP)
                    .unwrap_or_else(|e| panic!("{cell} {c:?} never up across the mesh: {e:?}"));
            }
        }
    }
    let cells: Vec<String> = NETWORKS.iter().flat_map(|n| cell_names(n)).collect();

    let planner = factory.session(CENTRAL, "optimizer");
    for (k, cell) in cells.iter().enumerate() {
        let plan = common::hold_plan(100 + k as u64, LONG_RUN);
        common::send_plan(&planner, &Keys::new(cell).unwrap(), &plan);
    }

    let (_fleet, http) = start_fleet(&factory);
    let answered = Instant::now() + UP;
    while presence(http).is_none() {
        assert!(Instant::now() < answered, "the fleet page never answered");
        std::thread::sleep(Duration::from_millis(20));
    }
    let listed = poll_fleet(http, LISTED_WITHIN, |t| all_are(t, &cells, "up"), |_| {})
        .unwrap_or_else(|last| panic!("16 cells not listed up within {LISTED_WITHIN:?}: {last}"));
    eprintln!("the fleet page listed the 16 cells up {listed:?} after its first answer");

    let _workers = start_workers(&factory);
    let optimiser = start_optimiser(&factory);
    check_acl(&factory, &watcher);
    check_optimiser(optimiser);

    let (down, alive): (Vec<String>, Vec<String>) = cells
        .iter()
        .cloned()
        .partition(|c| c.starts_with(NETWORKS[1]));
    let earlier = (Instant::now(), steps(&watcher, &alive));
    std::thread::sleep(Duration::from_secs(2));
    let before = (Instant::now(), steps(&watcher, &cells));
    factory.routers.remove(NETWORKS[1]); // SIGKILL: the network loses its router
    let others_up = |t: &BTreeMap<String, (String, String)>| {
        assert!(
            all_are(t, &alive, "up"),
            "a cell of another network went down: {t:?}"
        );
    };
    let marked = poll_fleet(http, UP, |t| all_are(t, &down, "down"), others_up)
        .unwrap_or_else(|last| panic!("{}'s cells never shown down: {last}", NETWORKS[1]));
    std::thread::sleep(Duration::from_secs(2));
    let during = (Instant::now(), steps(&watcher, &alive));
    for cell in &alive {
        let (b, d) = (before.1[cell], during.1[cell]);
        assert!(
            d > b,
            "{cell} stopped stepping while {} was down",
            NETWORKS[1]
        );
    }
    let rate = |(t0, s0): &(Instant, BTreeMap<String, u64>),
                (t1, s1): &(Instant, BTreeMap<String, u64>)| {
        let n: u64 = alive.iter().map(|c| s1[c] - s0[c]).sum();
        n as f64 / (*t1 - *t0).as_secs_f64() / alive.len() as f64
    };
    eprintln!(
        "{}'s router killed: its cells shown down after {marked:?}; the 12 others stepped \
         {:.0} steps/s each meanwhile, {:.0} steps/s before",
        NETWORKS[1],
        rate(&before, &during),
        rate(&earlier, &before)
    );

    factory.start_router(NETWORKS[1]);
    // Its clients reconnect as soon as it listens: they do not wait for MESH_SETTLES.
    let back = poll_fleet(http, UP, |t| all_are(t, &down, "up"), others_up)
        .unwrap_or_else(|last| panic!("{}'s cells never came back: {last}", NETWORKS[1]));
    std::thread::scope(|scope| {
        for (k, cell) in down.iter().enumerate() {
            let planner = &planner;
            scope.spawn(move || {
                let keys = Keys::new(cell).unwrap();
                let client = CellClient {
                    session: planner,
                    keys: &keys,
                };
                // The tokens come back before the controller's plan queryable has crossed
                // the mesh: a plan finds no controller for a moment (a liveness bound).
                let deadline = Instant::now() + UP;
                let mut attempt = 0;
                let record = loop {
                    attempt += 1;
                    let plan = common::hold_plan(200 + 10 * attempt + k as u64, 0.5);
                    match client.run(&plan) {
                        Ok(record) => break record,
                        Err(e) if Instant::now() < deadline => {
                            eprintln!("{cell}'s plan after the restart, again: {e:?}");
                            std::thread::sleep(Duration::from_millis(500));
                        }
                        Err(e) => panic!("{cell}'s plan after the restart: {e:?}"),
                    }
                };
                assert_eq!(record.outcome, RunOutcome::Completed, "{cell}");
            });
        }
    });
    eprintln!(
        "{}'s router restarted: its cells up again after {back:?}",
        NETWORKS[1]
    );
}

//! The two secure deployments of `deploy/`, with the real twin and controller binaries:
//! `usrpwd/` (user/password authentication) and `tls/` (mutual TLS, certificates made by
//! `deploy/tls/make-certs.sh` for this test), each with its access-control lists. In both: a
//! peer without credentials (or with wrong ones) cannot connect; an authenticated viewer may
//! watch but its commands and plans are dropped; the optimiser's plan runs, so plans,
//! commands, states and records pass where they should. Under TLS the optimiser also ignores
//! a record forged by the viewer.

use octotwin_testkit as common;

use std::path::PathBuf;
use std::process::Command;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use octotwin_core::client::CellClient;
use octotwin_core::msg::{JointCommand, JointState, RunOutcome, RunRecord};
use octotwin_core::process::{ChildGuard, free_loopback_port, sibling_binary};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, JOINTS, Keys, Message, Robot};
use zenoh::{Config, Session, Wait};

fn deploy(rel: &str) -> PathBuf {
    common::repo_path("deploy").join(rel)
}

/// Who a test peer claims to be.
#[derive(Clone, Copy)]
enum Peer {
    /// No credentials at all.
    Nobody,
    /// Credentials of a role the cell does not trust: a wrong password, or a certificate
    /// named `controller` but signed by another CA.
    Impostor,
    /// A role with valid credentials.
    Role(&'static str),
}

/// One deployment under test: its folder, link scheme and where its secrets are.
struct Deployment {
    name: &'static str,
    scheme: &'static str,
    dir: PathBuf,
}

impl Deployment {
    /// Prepares the working directories `twin/` and `controller/` with their secrets.
    fn new(name: &'static str) -> Deployment {
        let dir = common::scratch(&format!("security-{name}"));
        for role in ["twin", "controller"] {
            std::fs::create_dir_all(dir.join(role)).unwrap();
        }
        let scheme = match name {
            "usrpwd" => {
                for role in ["twin", "controller", "viewer"] {
                    std::fs::create_dir_all(dir.join(role)).unwrap();
                    std::fs::copy(
                        deploy(&format!("usrpwd/{role}.credentials.example.txt")),
                        dir.join(role).join("credentials.txt"),
                    )
                    .unwrap();
                }
                "tcp"
            }
            _ => {
                let make = common::make_certs;
                make(
                    &dir.join("pki"),
                    &[
                        "twin=127.0.0.1",
                        "controller=127.0.0.1",
                        "optimizer",
                        "viewer=127.0.0.1",
                    ],
                );
                make(&dir.join("rogue-pki"), &["controller"]);
                for role in ["twin", "controller"] {
                    common::copy_dir(&dir.join("pki").join(role), &dir.join(role).join("certs"));
                }
                "tls"
            }
        };
        Deployment { name, scheme, dir }
    }

    fn endpoint(&self) -> String {
        format!(
            "{}/127.0.0.1:{}",
            self.scheme,
            free_loopback_port().unwrap()
        )
    }

    /// Starts `binary` with the deployment's config for `role` in `role`'s directory.
    fn spawn(&self, binary: &str, role: &str, args: &[&str]) -> ChildGuard {
        ChildGuard(
            Command::new(sibling_binary(binary).unwrap())
                .arg("-c")
                .arg(deploy(&format!("{}/{role}.json5", self.name)))
                .args(["--cell", self.name])
                .args(args)
                .current_dir(self.dir.join(role))
                .spawn()
                .unwrap(),
        )
    }

    /// A test session as `peer` with that role's config (an operator's for the impostors),
    /// connected to `connect`, listening on `listen` if given.
    fn session(&self, peer: Peer, connect: &[&str], listen: Option<&str>) -> Session {
        let file = match peer {
            Peer::Role(r) => r,
            Peer::Nobody | Peer::Impostor => "operator",
        };
        let path = |p: Option<PathBuf>| {
            p.map_or("null".into(), |p| format!("{:?}", p.display().to_string()))
        };
        let settings: Vec<(&str, String)> = match self.name {
            "usrpwd" => {
                let (user, password) = match peer {
                    Peer::Nobody => ("null".into(), "null".into()),
                    Peer::Impostor => ("\"controller\"".into(), "\"guessed\"".into()),
                    Peer::Role(r) => (format!("\"{r}\""), format!("\"{r}-secret\"")),
                };
                let dictionary = self.dir.join("viewer/credentials.txt");
                vec![
                    ("transport/auth/usrpwd/user", user),
                    ("transport/auth/usrpwd/password", password),
                    (
                        "transport/auth/usrpwd/dictionary_file",
                        path(Some(dictionary)),
                    ),
                ]
            }
            _ => {
                let ca = self.dir.join("pki/ca/ca.pem");
                let certs = match peer {
                    Peer::Nobody => None,
                    Peer::Impostor => Some(self.dir.join("rogue-pki/controller")),
                    Peer::Role(r) => Some(self.dir.join("pki").join(r)),
                };
                let cert = path(certs.as_ref().map(|c| c.join("node.pem")));
                let key = path(certs.as_ref().map(|c| c.join("node-key.pem")));
                vec![
                    ("transport/link/tls/root_ca_certificate", path(Some(ca))),
                    (
                        "transport/link/tls/enable_mtls",
                        certs.is_some().to_string(),
                    ),
                    ("transport/link/tls/connect_certificate", cert.clone()),
                    ("transport/link/tls/connect_private_key", key.clone()),
                    ("transport/link/tls/listen_certificate", cert),
                    ("transport/link/tls/listen_private_key", key),
                ]
            }
        };
        let mut config = Config::from_file(deploy(&format!("{}/{file}.json5", self.name))).unwrap();
        for (key, value) in settings {
            config.insert_json5(key, &value).unwrap();
        }
        let json = |e: &[&str]| serde_json::to_string(e).unwrap();
        config
            .insert_json5("connect/endpoints", &json(connect))
            .unwrap();
        config
            .insert_json5(
                "listen/endpoints",
                &json(&listen.into_iter().collect::<Vec<_>>()),
            )
            .unwrap();
        zenoh::open(config).wait().unwrap()
    }
}

/// The number of peers `s` is connected to once it reaches `want`, or after `secs` s.
fn peers(s: &Session, want: usize, secs: u64) -> usize {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        let n = s.info().peers_zid().wait().count();
        if n >= want || Instant::now() >= deadline {
            return n;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn twin_steps(s: &Session, keys: &Keys) -> u64 {
    common::twin_stats(s, keys).steps
}

fn the_cell_obeys_only_its_roles(name: &'static str) {
    let deployment = Deployment::new(name);
    let (twin_ep, controller_ep) = (deployment.endpoint(), deployment.endpoint());
    let _twin = deployment.spawn("octotwin-twin", "twin", &["-l", &twin_ep]);
    let _controller = deployment.spawn(
        "octotwin-controller",
        "controller",
        &["-e", &twin_ep, "-l", &controller_ep],
    );
    let keys = Keys::new(name).unwrap();
    let both = [twin_ep.as_str(), controller_ep.as_str()];

    // A viewer may watch the twin, but its commands and plans are dropped. (It listens, as
    // in the deployment, so that the optimiser below connects to it.)
    let viewer_ep = deployment.endpoint();
    let viewer = deployment.session(Peer::Role("viewer"), &both, Some(&viewer_ep));
    assert_eq!(
        peers(&viewer, 2, 30),
        2,
        "{name}: the viewer did not connect"
    );
    let (tx, states) = mpsc::channel();
    let _sub = viewer
        .declare_subscriber(keys.twin_state())
        .callback(move |x| {
            let _ = tx.send(JointState::decode(&x.payload().to_bytes()).unwrap());
        })
        .wait()
        .unwrap();
    let first = states
        .recv_timeout(Duration::from_secs(10))
        .expect("the viewer sees states");

    // Both components are up: without valid credentials nobody connects to either.
    for (peer, what) in [
        (Peer::Nobody, "without credentials"),
        (Peer::Impostor, "with forged credentials"),
    ] {
        let s = deployment.session(peer, &both, None);
        assert_eq!(peers(&s, 1, 3), 0, "{name}: a peer {what} connected");
    }

    for _ in 0..20 {
        let cmd = JointCommand {
            schema: JointCommand::VERSION,
            step: first.step,
            current: [0.0; JOINTS],
            enable: false,
        };
        viewer.put(keys.command(), cmd.encode()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(
        twin_steps(&viewer, &keys),
        0,
        "{name}: the twin obeyed a viewer"
    );
    let mut plan = tasks::build(&Robot::reference(), TaskKind::PegInHole, 3)
        .unwrap()
        .plan;
    plan.run_id = 7;
    let replies = viewer
        .get(keys.plan())
        .payload(plan.encode())
        .timeout(Duration::from_secs(3))
        .wait()
        .unwrap();
    assert!(
        replies.recv().is_err(),
        "{name}: the controller answered a viewer's plan"
    );
    viewer.put(keys.plan(), plan.encode()).wait().unwrap();

    // The optimiser's plans run: they pass the controller's ACL, the controller's commands
    // the twin's, the twin's states the controller's, the records the optimiser's.
    let optimizer = deployment.session(
        Peer::Role("optimizer"),
        &[&twin_ep, &controller_ep, &viewer_ep],
        None,
    );
    assert_eq!(
        peers(&optimizer, 3, 30),
        3,
        "{name}: the optimiser did not connect"
    );
    let client = CellClient {
        session: &optimizer,
        keys: &keys,
    };
    // Liveliness passes the optimiser's ACL (and the controller's token follows its
    // queryables, so the plan query has a route).
    for component in [Component::Twin, Component::Controller] {
        client
            .wait_for(component, Duration::from_secs(30))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    plan.run_id = 8;
    let genuine = client.run(&plan).expect("the optimiser's plan runs");
    assert_eq!(
        genuine.outcome,
        RunOutcome::Completed,
        "{name}: {genuine:?}"
    );
    let stats = common::twin_stats(&viewer, &keys);
    assert!(stats.steps > 1000);
    // The run began with the controller's reset query and the twin's answer (without them
    // the controller would have crept to the start pose instead).
    assert_eq!(stats.resets, 1, "{name}: {stats:?}");
    let on_disk = |id: u64| {
        let path = deployment
            .dir
            .join(format!("controller/runs/run-{id:06}.json"));
        RunRecord::decode(&std::fs::read(path).unwrap()).unwrap()
    };
    assert!(
        !deployment
            .dir
            .join("controller/runs/run-000007.json")
            .exists(),
        "{name}: the viewer's plan ran"
    );
    assert_eq!(genuine, on_disk(8));

    // Under TLS the optimiser takes records from the controller only: a viewer forging
    // the next run's record (a run that seems to take no time) is not believed. With
    // user/password the optimiser cannot tell who is on the links it opened (docs/security.md).
    if name == "tls" {
        plan.run_id = 9;
        let forged = RunRecord {
            run_id: 9,
            achieved_p_tot: 0.001,
            ..genuine.clone()
        };
        let stop = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|scope| {
            scope.spawn(|| {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    viewer
                        .put(keys.run_record(9), forged.encode())
                        .wait()
                        .unwrap();
                    std::thread::sleep(Duration::from_millis(5));
                }
            });
            let record = client.run(&plan);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            let record = record.expect("run 9");
            assert_ne!(
                record.achieved_p_tot, forged.achieved_p_tot,
                "a forged record was believed"
            );
            assert_eq!(record, on_disk(9));
        });
    }
}

#[test]
fn usrpwd_cell_obeys_only_its_roles() {
    the_cell_obeys_only_its_roles("usrpwd");
}

#[test]
fn mutual_tls_cell_obeys_only_its_roles() {
    the_cell_obeys_only_its_roles("tls");
}

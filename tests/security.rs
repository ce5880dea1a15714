//! The secure deployment of `deploy/secure/`: user/password authentication and the twin's
//! access-control list, with the real twin binary. A peer without credentials cannot
//! connect; an authenticated peer that may watch may not command; the controller may.

mod common;

use std::sync::mpsc;
use std::time::{Duration, Instant};

use octotwin::msg::{ComponentInfo, JointCommand, JointState};
use octotwin::process::{ChildGuard, free_loopback_port, sibling_binary};
use octotwin::{Component, JOINTS, Keys, Message, SCHEMA_VERSION};
use zenoh::{Config, Session, Wait};

const SECURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/secure");

fn session(endpoint: &str, user: Option<(&str, &str)>) -> Session {
    let mut config = Config::from_file(format!("{SECURE}/controller.json5")).unwrap();
    config
        .insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
        .unwrap();
    config
        .insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")
        .unwrap();
    match user {
        Some((u, p)) => {
            config
                .insert_json5("transport/auth/usrpwd/user", &format!("\"{u}\""))
                .unwrap();
            config
                .insert_json5("transport/auth/usrpwd/password", &format!("\"{p}\""))
                .unwrap();
        }
        None => {
            config
                .insert_json5("transport/auth/usrpwd/user", "null")
                .unwrap();
            config
                .insert_json5("transport/auth/usrpwd/password", "null")
                .unwrap();
        }
    }
    zenoh::open(config).wait().unwrap()
}

fn connected(s: &Session) -> bool {
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline {
        if s.info().peers_zid().wait().next().is_some() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

fn states(s: &Session, keys: &Keys) -> (mpsc::Receiver<JointState>, zenoh::pubsub::Subscriber<()>) {
    let (tx, rx) = mpsc::channel();
    let sub = s
        .declare_subscriber(keys.twin_state())
        .callback(move |x| {
            let _ = tx.send(JointState::decode(&x.payload().to_bytes()).unwrap());
        })
        .wait()
        .unwrap();
    (rx, sub)
}

fn twin_steps(s: &Session, keys: &Keys) -> u64 {
    let replies = s.get(keys.info(Component::Twin)).wait().unwrap();
    let sample = replies.recv().unwrap().into_result().unwrap();
    let info = ComponentInfo::decode(&sample.payload().to_bytes()).unwrap();
    info.config["stats"]["steps"].as_u64().unwrap()
}

fn command(s: &Session, keys: &Keys, step: u64) {
    let cmd = JointCommand {
        schema: SCHEMA_VERSION,
        step,
        current: [0.0; JOINTS],
        enable: false,
    };
    s.put(keys.command(), cmd.encode()).wait().unwrap();
}

#[test]
fn only_the_authenticated_controller_may_command_the_twin() {
    let dir = common::scratch("security");
    std::fs::copy(
        format!("{SECURE}/credentials.example.txt"),
        dir.join("credentials.txt"),
    )
    .unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
    let _twin = ChildGuard(
        std::process::Command::new(sibling_binary("octotwin-twin").unwrap())
            .args([
                "-c",
                &format!("{SECURE}/twin.json5"),
                "-l",
                &endpoint,
                "--cell",
                "secure",
            ])
            .current_dir(&dir)
            .spawn()
            .unwrap(),
    );
    let keys = Keys::new("secure").unwrap();

    // No credentials: the twin refuses the connection.
    let nobody = session(&endpoint, None);
    assert!(!connected(&nobody), "a peer without credentials connected");
    let wrong = session(&endpoint, Some(("viewer", "guessed")));
    assert!(!connected(&wrong), "a peer with a wrong password connected");

    // A viewer may watch and ask, but its commands are dropped by the ACL.
    let viewer = session(&endpoint, Some(("viewer", "viewer-secret")));
    assert!(connected(&viewer));
    let (rx, _sub) = states(&viewer, &keys);
    let first = rx
        .recv_timeout(Duration::from_secs(10))
        .expect("the viewer sees states");
    for _ in 0..20 {
        command(&viewer, &keys, first.step);
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(twin_steps(&viewer, &keys), 0, "the twin obeyed a viewer");

    // The controller's command for the pending step advances the twin.
    let controller = session(&endpoint, Some(("controller", "controller-secret")));
    assert!(connected(&controller));
    std::thread::sleep(Duration::from_millis(300));
    command(&controller, &keys, first.step);
    let deadline = Instant::now() + Duration::from_secs(5);
    while twin_steps(&controller, &keys) == 0 {
        assert!(
            Instant::now() < deadline,
            "the controller's command did not reach the twin"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

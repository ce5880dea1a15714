//! A plant network behind `octotwin router` (`deploy/routers/`: the workspace's zenoh in
//! router mode, user/password authentication, per-cell access control), with the real twin
//! and controller binaries of two cells as its clients. Cell A's credentials reach cell A
//! and nothing of cell B: a command put on B's command key never arrives there (the same
//! command on A's key does), and a plan sent to B's controller gets no answer (the same plan
//! sent to A's runs); the optimiser service's plan to B runs, and the fleet page's role may
//! watch both cells. A ROS 2 host reaches cell A's bridge (its topics both ways) and not the
//! twin's command key.

use octotwin_testkit as common;

use common::routers::{FORGED_STEP, commands_seen, forged_command};

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::mpsc;
use std::time::Duration;

use octotwin_core::client::{CellClient, SubmitError};
use octotwin_core::msg::RunOutcome;
use octotwin_core::process::{ChildGuard, free_loopback_port, sibling_binary};
use octotwin_core::tasks::{self, TaskKind};
use octotwin_core::{Component, Keys, Robot};
use zenoh::{Config, Session, Wait};

/// The network: its router's endpoint and the scratch directory with the role configs.
struct Network {
    endpoint: String,
    dir: PathBuf,
}

impl Network {
    /// The client config of `role` (the template with the role's user and password).
    fn config_file(&self, role: &str) -> PathBuf {
        common::routers::client_config(&self.dir, &self.endpoint, role)
    }

    /// `binary` of cell `cell` as role `{cell}-{component}`.
    fn spawn(&self, binary: &str, cell: &str, component: &str) -> ChildGuard {
        let config = self.config_file(&format!("{cell}-{component}"));
        let dir = self.dir.join(format!("{cell}-{component}"));
        std::fs::create_dir_all(&dir).unwrap();
        ChildGuard(
            Command::new(sibling_binary(binary).unwrap())
                .arg("-c")
                .arg(config)
                .args(["--cell", cell])
                .current_dir(dir)
                .spawn()
                .unwrap(),
        )
    }

    /// A test session with `role`'s credentials.
    fn session(&self, role: &str) -> Session {
        let config = Config::from_file(self.config_file(role)).unwrap();
        zenoh::open(config).wait().unwrap()
    }
}

/// Starts the router of `deploy/routers/router.json5` in `dir` (with the example
/// credentials) on a fresh loopback port.
fn router(dir: &Path) -> (ChildGuard, String) {
    std::fs::copy(
        common::repo_path("deploy/routers/credentials.example.txt"),
        dir.join("credentials.txt"),
    )
    .unwrap();
    let port = free_loopback_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = ChildGuard(
        Command::new(env!("CARGO_BIN_EXE_octotwin"))
            .args(["router", "-c"])
            .arg(common::repo_path("deploy/routers/router.json5"))
            .args(["-l", &endpoint])
            .current_dir(dir)
            .spawn()
            .unwrap(),
    );
    // A client gives up at once when its router is not there yet.
    router
        .await_listening(([127, 0, 0, 1], port).into(), Duration::from_secs(30))
        .unwrap();
    (router, endpoint)
}

#[test]
fn cell_a_credentials_cannot_command_cell_b() {
    let dir = common::scratch("routers-acl");
    let (_router, endpoint) = router(&dir);
    let net = Network { endpoint, dir };
    let _cells: Vec<ChildGuard> = ["cella", "cellb"]
        .iter()
        .flat_map(|cell| {
            [
                net.spawn("octotwin-twin", cell, "twin"),
                net.spawn("octotwin-controller", cell, "controller"),
            ]
        })
        .collect();
    let (a, b) = (Keys::new("cella").unwrap(), Keys::new("cellb").unwrap());
    let fleet = net.session("fleet");
    for keys in [&a, &b] {
        let client = CellClient {
            session: &fleet,
            keys,
        };
        for c in [Component::Twin, Component::Controller] {
            client
                .wait_for(c, Duration::from_secs(30))
                .expect("the fleet role sees both cells");
        }
    }
    let intruder = net.session("cella-controller");
    let put = |keys: &Keys| {
        intruder
            .put(keys.command(), forged_command())
            .wait()
            .expect("a put is sent (the router drops what the role may not send)")
    };
    let on_b = commands_seen(&fleet, &b, || put(&b));
    assert!(
        !on_b.contains(&FORGED_STEP),
        "cell A's credentials commanded cell B"
    );
    let on_a = commands_seen(&fleet, &a, || put(&a));
    assert!(on_a.contains(&FORGED_STEP), "the put on cell A never came");
    let robot = Robot::reference();
    // The task's first stroke alone: a short run, so that it ends in good time behind the
    // router on a loaded machine.
    let mut plan = tasks::build(&robot, TaskKind::PegInHole, 2).unwrap().plan;
    plan.via.truncate(2);
    plan.segment_times.truncate(1);
    plan.transition_times.truncate(2);
    (plan.tcp_path, plan.constraints) = (None, Vec::new());
    let submit = |session: &Session, keys: &Keys, run_id: u64| {
        let mut plan = plan.clone();
        plan.run_id = run_id;
        CellClient { session, keys }.run(&plan)
    };
    match submit(&intruder, &b, 4243) {
        Err(SubmitError::Unavailable(_)) => {}
        other => panic!("cell A's plan to cell B: {other:?}"),
    }
    let own = submit(&intruder, &a, 4244).expect("cell A's plan to cell A runs");
    assert_eq!(own.outcome, RunOutcome::Completed);
    let optimizer = net.session("optimizer");
    let service = submit(&optimizer, &b, 4245).expect("the optimiser's plan to cell B runs");
    assert_eq!(service.outcome, RunOutcome::Completed);
}

/// A ROS 2 host's role (`ros-host`) and cell A's bridge (`cella-ros2`) behind the router: the
/// host gets the bridge's `/joint_states`, its trajectory reaches the bridge (counted in its
/// info), and its put on the twin's command key never arrives.
#[test]
fn a_ros_host_reaches_the_bridge_and_not_the_twin() {
    use octotwin_ros2::msgs::JointTrajectory;
    use octotwin_ros2::node::Ros2Info;
    use octotwin_ros2::rmw::{Attachment, DEFAULT_QOS, TopicInfo};

    let dir = common::scratch("routers-ros2");
    let (_router, endpoint) = router(&dir);
    let net = Network { endpoint, dir };
    let _cell = [
        net.spawn("octotwin-twin", "cella", "twin"),
        net.spawn("octotwin-controller", "cella", "controller"),
        net.spawn("octotwin-ros2", "cella", "ros2"),
    ];
    let a = Keys::new("cella").unwrap();
    let fleet = net.session("fleet");
    let client = CellClient {
        session: &fleet,
        keys: &a,
    };
    for c in [Component::Twin, Component::Controller, Component::Ros2] {
        client
            .wait_for(c, Duration::from_secs(30))
            .expect("the cell and its bridge up behind the router");
    }
    let host = net.session("ros-host");
    let (tx, rx) = mpsc::channel();
    let _states = host
        .declare_subscriber("0/joint_states/**")
        .callback(move |s| {
            let _ = tx.send(s.payload().to_bytes().len());
        })
        .wait()
        .unwrap();
    rx.recv_timeout(Duration::from_secs(30))
        .expect("the ROS host gets /joint_states through the router");
    let before: Ros2Info = client.info(Component::Ros2).unwrap();
    let key =
        TopicInfo::of::<JointTrajectory>("/octotwin/joint_trajectory", DEFAULT_QOS).key_expr(0);
    let attachment = Attachment {
        sequence_number: 1,
        source_timestamp: 1,
        gid: [5; 16],
    };
    // Malformed on purpose: refused by the bridge, so it only shows that the put arrived.
    host.put(key, vec![0u8; 3])
        .attachment(attachment.encode().to_vec())
        .wait()
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let info: Ros2Info = client.info(Component::Ros2).unwrap();
        if info.trajectories > before.trajectories {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the ROS host's trajectory never reached the bridge"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let on_a = commands_seen(&fleet, &a, || {
        host.put(a.command(), forged_command())
            .wait()
            .expect("a put is sent (the router drops what the role may not send)")
    });
    assert!(
        !on_a.contains(&FORGED_STEP),
        "the ROS host's role commanded the twin"
    );
}

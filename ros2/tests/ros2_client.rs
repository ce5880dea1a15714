//! A lockstep cell (twin, controller) with `octotwin-ros2`, read by an independent ROS 2
//! client on Zenoh (`tests/python/ros2_client.py`: eclipse-zenoh and rosbags, written from
//! rmw_zenoh's rules): what it printed is checked against the states the twin published.
//! Says SKIPPED when python3 lacks eclipse-zenoh or rosbags.

use octotwin_testkit as common;

use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use octotwin_core::kinematics::arm_q;
use octotwin_core::msg::{self, Plan, RunOutcome};
use octotwin_core::{Arm, Component, JOINTS, Message, Robot};
use octotwin_ros2::action::FjtGoal;
use octotwin_ros2::msgs::{
    Duration as RosDuration, JointState, JointTrajectory, JointTrajectoryPoint, RosMessage,
    StringMsg, TfMessage, Time,
};
use octotwin_ros2::node::Ros2Info;
use octotwin_ros2::rmw::{Attachment, DEFAULT_QOS, TopicInfo};
use serde_json::Value;
use zenoh::Wait;

const CLIENT: &str = "tests/python/ros2_client.py";

/// Why python3 cannot run the client here, if it cannot.
fn python_ready() -> Result<String, String> {
    common::python_with(
        &["zenoh", "zenoh.ext", "rosbags"],
        &["eclipse-zenoh", "rosbags"],
        "python3 -m pip install eclipse-zenoh==1.10.2 rosbags==0.11.9",
    )
}

/// Runs the client with `args` against the cell's endpoints, killed after `timeout`: its
/// JSON lines.
fn run_client(cell: &common::TestCell, args: &[String], timeout: Duration) -> Vec<Value> {
    let mut cmd = Command::new("python3");
    cmd.arg(CLIENT).args(args);
    for e in &cell.local.endpoints {
        cmd.args(["-e", e]);
    }
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 starts");
    let mut stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = stdout.read_to_string(&mut text);
        text
    });
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let text = reader.join().unwrap();
    let mut err = String::new();
    let _ = child.stderr.take().unwrap().read_to_string(&mut err);
    assert!(
        status.is_some_and(|s| s.success()),
        "the client failed ({status:?})\n{text}\n{err}"
    );
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

/// A plan through a pose with a different angle on every joint, back to rest.
fn moving_plan(run_id: u64) -> Plan {
    let pose = [0.3, 0.4, -0.5, 0.25, -0.3, -0.4, 0.5, -0.25];
    Plan {
        schema: Plan::VERSION,
        run_id,
        via: vec![[0.0; JOINTS], pose, [0.0; JOINTS]],
        segment_times: vec![1.5, 1.5],
        transition_times: vec![0.3, 0.3, 0.3],
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: "ros2 bridge test".into(),
    }
}

/// Every twin state the test session sees, by its ROS stamp.
type States = Arc<Mutex<BTreeMap<Time, msg::JointState>>>;

fn record_states(cell: &common::TestCell) -> (States, zenoh::pubsub::Subscriber<()>) {
    let states: States = Arc::default();
    let seen = states.clone();
    let sub = cell
        .session
        .declare_subscriber(cell.keys.twin_state())
        .callback(move |s| {
            if let Ok(state) = msg::JointState::decode(&s.payload().to_bytes()) {
                let stamp = Time::from_secs(state.sim_time).unwrap();
                seen.lock().unwrap().insert(stamp, state);
            }
        })
        .wait()
        .expect("state subscriber");
    (states, sub)
}

/// How many times each stamp came: on the twin's single states, and on `/joint_states` as
/// the test session receives it from the bridge.
type StampCounts = Arc<Mutex<[BTreeMap<Time, u32>; 2]>>;

/// Counts the stamps of both (the bridge's default domain 0 and namespace `/`).
fn count_stamps(cell: &common::TestCell) -> (StampCounts, [zenoh::pubsub::Subscriber<()>; 2]) {
    let counts: StampCounts = Arc::default();
    let bump = |counts: &StampCounts, k: usize, stamp: Option<Time>| {
        if let Some(stamp) = stamp {
            *counts.lock().unwrap()[k].entry(stamp).or_default() += 1;
        }
    };
    let seen = counts.clone();
    let twin = cell
        .session
        .declare_subscriber(cell.keys.twin_state())
        .callback(move |s| {
            let state = msg::JointState::decode(&s.payload().to_bytes()).ok();
            bump(&seen, 0, state.and_then(|s| Time::from_secs(s.sim_time)));
        })
        .wait()
        .expect("state subscriber");
    let seen = counts.clone();
    let ros = cell
        .session
        .declare_subscriber("0/joint_states/**")
        .callback(move |s| {
            let js = JointState::from_cdr(&s.payload().to_bytes()).ok();
            bump(&seen, 1, js.map(|js| js.header.stamp));
        })
        .wait()
        .expect("joint_states subscriber");
    (counts, [twin, ros])
}

/// Checks that `/joint_states` carried every twin state as often as the twin published it
/// (republications of an idle twin included), none missing and none twice, between the
/// first and last stamps both streams have (each end left out: a subscription may have
/// started in the middle of a republished stamp's copies).
fn each_state_once_on_joint_states(counts: &StampCounts) {
    let [twin, ros] = counts.lock().unwrap().clone();
    let first = *twin.keys().next().unwrap().max(ros.keys().next().unwrap());
    let last = *twin.keys().last().unwrap().min(ros.keys().last().unwrap());
    let inner = |m: &BTreeMap<Time, u32>| -> Vec<(Time, u32)> {
        m.range(first..=last)
            .filter(|(t, _)| **t != first && **t != last)
            .map(|(t, n)| (*t, *n))
            .collect()
    };
    let (twin, ros) = (inner(&twin), inner(&ros));
    let differ: Vec<_> = twin
        .iter()
        .filter(|c| !ros.contains(c))
        .take(5)
        .map(|(t, n)| (*t, *n, ros.iter().find(|r| r.0 == *t).map(|r| r.1)))
        .collect();
    println!(
        "/joint_states: {} stamps from {first:?} to {last:?}, as the twin's states: {}",
        ros.len(),
        differ.is_empty()
    );
    assert!(twin.len() > 100, "{} stamps", twin.len());
    assert_eq!(ros.len(), twin.len(), "first differences: {differ:?}");
    assert!(
        differ.is_empty(),
        "first differences (stamp, twin's count, joint_states'): {differ:?}"
    );
}

/// The lines of the client with key `label`.
fn lines<'a>(out: &'a [Value], label: &str) -> Vec<&'a Value> {
    out.iter().filter(|l| l.get(label).is_some()).collect()
}

/// world ← `child`, composed through the message's parent frames.
fn world_of(tf: &TfMessage, child: &str) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let (mut t, mut r, mut name) = (
        Vector3::zeros(),
        UnitQuaternion::identity(),
        child.to_string(),
    );
    while let Some(ts) = tf.transforms.iter().find(|t| t.child_frame_id == name) {
        let (v, q) = (&ts.transform.translation, &ts.transform.rotation);
        let q = UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        t = Vector3::new(v.x, v.y, v.z) + q * t;
        r = q * r;
        name = ts.header.frame_id.clone();
    }
    assert_eq!(name, "world", "the chain of {child} ends in {name}");
    (t, r)
}

/// Checks the gids and sequence numbers of one topic's samples; returns its gid.
fn one_gid_counting_up(samples: &[&Value], topic: &str) -> String {
    let gids: BTreeSet<&str> = samples.iter().map(|l| l["gid"].as_str().unwrap()).collect();
    assert_eq!(gids.len(), 1, "{topic}: one publisher, one GID: {gids:?}");
    let seq: Vec<i64> = samples.iter().map(|l| l["seq"].as_i64().unwrap()).collect();
    assert!(seq.windows(2).all(|w| w[1] > w[0]), "{topic}: {seq:?}");
    assert!(seq[0] >= 1);
    gids.into_iter().next().unwrap().to_string()
}

/// Twin, controller and the bridge (with `bridge_args`) of cell `name`, all up.
fn start_cell(name: &str, bridge_args: &[&str]) -> common::TestCell {
    let bridge = bridge_args.iter().map(|a| a.to_string()).collect();
    let cell = common::start(
        name,
        &[
            ("octotwin-twin", vec![]),
            ("octotwin-controller", vec![]),
            ("octotwin-ros2", bridge),
        ],
    );
    let client = cell.client();
    for c in [Component::Twin, Component::Controller, Component::Ros2] {
        client
            .wait_for(c, Duration::from_secs(30))
            .expect("component up");
    }
    cell
}

/// A shadow twin's alarm, as a stand-in shadow puts it.
fn stand_in_alarm() -> msg::ShadowAlarm {
    msg::ShadowAlarm {
        schema: msg::ShadowAlarm::VERSION,
        class: msg::AlarmClass::Collision,
        joint: 6,
        step: 812,
        sim_time: 0.812,
        value: 31.5,
        threshold: 12.0,
        refined: false,
    }
}

/// Runs the client for `count` samples per topic while a plan moves the robot (so every
/// sample it decodes is distinct); with `alarms`, a stand-in shadow puts an alarm every
/// 200 ms meanwhile and the client waits for one on `/octotwin/alarms`. Only the plan's
/// acceptance is awaited: on a loaded host a lockstep run may take longer than the client's
/// wait for a record allows.
fn read_while_moving(cell: &common::TestCell, count: usize, alarms: bool) -> Vec<Value> {
    let client = cell.client();
    octotwin_core::client::block_on(client.send(&moving_plan(71)))
        .unwrap()
        .expect("the plan accepted");
    let mut args = vec!["--count".to_string(), count.to_string()];
    if alarms {
        args.push("--alarm".into());
    }
    let done = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|s| {
        if alarms {
            s.spawn(|| {
                while !done.load(std::sync::atomic::Ordering::Relaxed) {
                    let alarm = stand_in_alarm().encode();
                    cell.session
                        .put(cell.keys.shadow_alarm(), alarm)
                        .wait()
                        .unwrap();
                    std::thread::sleep(Duration::from_millis(200));
                }
            });
        }
        let out = run_client(cell, &args, Duration::from_secs(120));
        done.store(true, std::sync::atomic::Ordering::Relaxed);
        out
    })
}

/// Each `/joint_states` sample is a state the twin published, to the bit; returns the GID.
fn check_joint_states(
    out: &[Value],
    states: &BTreeMap<Time, msg::JointState>,
    count: usize,
) -> String {
    let js = lines(out, "joint_state");
    assert_eq!(js.len(), count);
    let names: Vec<String> = (0..JOINTS).map(octotwin_core::robot::joint_name).collect();
    let mut moving = 0;
    for l in &js {
        let msg: JointState = serde_json::from_value(l["joint_state"].clone()).unwrap();
        let twin = states
            .get(&msg.header.stamp)
            .unwrap_or_else(|| panic!("{l}: no such state"));
        assert_eq!(msg.name, names);
        assert_eq!(msg.position, twin.q, "positions at {:?}", msg.header.stamp);
        assert_eq!(msg.velocity, twin.qd);
        assert_eq!(msg.effort, twin.torque);
        moving += usize::from(twin.qd.iter().any(|v| v.abs() > 1e-3));
        assert!(l["key"].as_str().unwrap().ends_with(JointState::TYPE_HASH));
    }
    assert!(moving > 0, "the client read only a resting robot");
    println!("{count} joint states read, {moving} of a moving robot, each one the twin published");
    one_gid_counting_up(&js, "joint_states")
}

/// world ← TCP through each `/tf` sample's chain is the kinematics of that state's q;
/// returns the GID.
fn check_tf(out: &[Value], states: &BTreeMap<Time, msg::JointState>, count: usize) -> String {
    let robot = Robot::reference();
    let tf = lines(out, "tf");
    assert_eq!(tf.len(), count);
    for l in &tf {
        let msg: TfMessage = serde_json::from_value(l["tf"].clone()).unwrap();
        assert_eq!(msg.transforms.len(), 10);
        let stamp = msg.transforms[0].header.stamp;
        let twin = states
            .get(&stamp)
            .unwrap_or_else(|| panic!("no state at {stamp:?}"));
        for arm in Arm::BOTH {
            let pose = robot.arm(arm).pose(&arm_q(&twin.q, arm));
            let (t, r) = world_of(&msg, &format!("{}_tcp", arm.name()));
            assert!((t - pose.tcp.translation).norm() < 1e-9, "{arm:?} TCP {t}");
            let dr = r.to_rotation_matrix().matrix() - pose.tcp.rotation;
            assert!(dr.abs().max() < 1e-9, "{arm:?} TCP rotation off by {dr}");
        }
    }
    one_gid_counting_up(&tf, "tf")
}

/// The XXH3-128 of a token's key, as the client prints GIDs.
fn gid_of(token: &Value) -> String {
    let key = token["key"].as_str().unwrap();
    let gid = xxhash_rust::xxh3::xxh3_128(key.as_bytes()).to_le_bytes();
    gid.iter().map(|b| format!("{b:02x}")).collect()
}

/// One node token and the tokens of its entities (five publishers, the trajectory and
/// command subscriptions, the action's three services and two publishers), as rmw_zenoh's
/// rules parsed them, each
/// publisher's GID (`gids`: joint states, TF) the XXH3-128 of its token; returns the
/// description publisher's GID.
fn check_tokens(out: &[Value], gids: [&str; 2]) -> String {
    let tokens: Vec<&Value> = lines(out, "token")
        .into_iter()
        .map(|l| &l["token"])
        .collect();
    let ours: Vec<&Value> = tokens
        .into_iter()
        .filter(|t| t["node"] == "octotwin_ros2")
        .collect();
    let node: Vec<&&Value> = ours.iter().filter(|t| t["kind"] == "NN").collect();
    assert_eq!(node.len(), 1, "{ours:?}");
    assert_eq!(
        (node[0]["namespace"].as_str(), node[0]["enclave"].as_str()),
        (Some("/"), Some("/"))
    );
    let publisher = |topic: &str| -> &Value {
        let found: Vec<&&Value> = ours
            .iter()
            .filter(|t| t["kind"] == "MP" && t["topic"] == topic)
            .collect();
        assert_eq!(found.len(), 1, "{topic}: {ours:?}");
        found[0]
    };
    let (js, tf, rd) = (
        publisher("/joint_states"),
        publisher("/tf"),
        publisher("/robot_description"),
    );
    assert_eq!(js["type"], "sensor_msgs::msg::dds_::JointState_");
    assert_eq!(js["hash"], JointState::TYPE_HASH);
    assert_eq!(js["qos"]["reliability"], 1);
    assert_eq!(tf["type"], "tf2_msgs::msg::dds_::TFMessage_");
    assert_eq!(rd["type"], "std_msgs::msg::dds_::String_");
    assert_eq!(rd["hash"], StringMsg::TYPE_HASH);
    assert_eq!(
        (
            rd["qos"]["durability"].as_i64(),
            rd["qos"]["depth"].as_i64()
        ),
        (Some(1), Some(1))
    );
    for t in [js, tf, rd] {
        assert_eq!((&t["zid"], &t["nid"]), (&node[0]["zid"], &node[0]["nid"]));
    }
    let subscriptions: BTreeMap<&str, &&Value> = ours
        .iter()
        .filter(|t| t["kind"] == "MS")
        .map(|t| (t["topic"].as_str().unwrap(), t))
        .collect();
    assert_eq!(subscriptions.len(), 2, "{ours:?}");
    let sub = subscriptions["/octotwin/joint_trajectory"];
    assert_eq!(sub["type"], "trajectory_msgs::msg::dds_::JointTrajectory_");
    assert_eq!(sub["hash"], JointTrajectory::TYPE_HASH);
    // ros2_control's topic hardware: commands in (depth 1), every state out.
    let commands = subscriptions["/robot_joint_commands"];
    assert_eq!(commands["type"], "sensor_msgs::msg::dds_::JointState_");
    assert_eq!(commands["qos"]["depth"], 1);
    assert_eq!(
        publisher("/robot_joint_states")["hash"],
        JointState::TYPE_HASH
    );
    // The action: three service servers and its feedback and status publishers.
    let services: BTreeSet<&str> = ours
        .iter()
        .filter(|t| t["kind"] == "SS")
        .map(|t| t["topic"].as_str().unwrap())
        .collect();
    let action = "/octotwin/follow_joint_trajectory/_action";
    let want: BTreeSet<String> = ["cancel_goal", "get_result", "send_goal"]
        .map(|s| format!("{action}/{s}"))
        .into();
    assert_eq!(services, want.iter().map(String::as_str).collect());
    publisher(&format!("{action}/feedback"));
    publisher(&format!("{action}/status"));
    assert_eq!(
        publisher("/octotwin/alarms")["type"],
        "std_msgs::msg::dds_::String_"
    );
    assert_eq!(ours.len(), 13, "{ours:?}");
    assert_eq!([gid_of(js), gid_of(tf)], gids);
    assert_ne!(gids[0], gids[1]);
    println!(
        "{} tokens of the bridge parsed; GIDs {gids:?}, robot_description {}",
        ours.len(),
        gid_of(rd)
    );
    gid_of(rd)
}

#[test]
fn a_ros2_client_reads_joint_states_tf_tokens_and_a_late_robot_description() {
    let versions = match python_ready() {
        Ok(v) => v,
        Err(why) => {
            println!("SKIPPED: {why}");
            return;
        }
    };
    println!("python3 with eclipse-zenoh, rosbags: {versions}");
    let cell = start_cell("ros2-client", &[]);
    let (states, _sub) = record_states(&cell);
    let count = 40;
    let out = read_while_moving(&cell, count, true);
    for l in &out {
        let bad = l.get("bad_attachment").or(l.get("bad_token"));
        assert!(bad.is_none(), "{l}");
    }
    let states = states.lock().unwrap().clone();
    let js_gid = check_joint_states(&out, &states, count);
    let tf_gid = check_tf(&out, &states, count);
    let description_gid = check_tokens(&out, [&js_gid, &tf_gid]);

    // The late joiner got the description as it was put: the URDF, sequence 1, its GID.
    let rd = lines(&out, "robot_description");
    assert!(!rd.is_empty(), "no robot description");
    for l in &rd {
        assert_eq!(l["robot_description"], Robot::reference_texts().0);
        assert_eq!(
            (l["seq"].as_i64(), l["gid"].as_str()),
            (Some(1), Some(description_gid.as_str()))
        );
    }
    // The stand-in shadow's alarm, as its octotwin JSON in a std_msgs/String.
    let alarm = lines(&out, "alarm");
    assert_eq!(alarm.len(), 1, "{out:?}");
    let got: msg::ShadowAlarm = serde_json::from_value(alarm[0]["alarm"].clone()).unwrap();
    assert_eq!(got, stand_in_alarm());
    assert!(out.iter().any(|l| l["ok"] == true));

    // The bridge's info: what it published and, after three garbage state batches (what it
    // reads while no goal runs), three refusals.
    for garbage in [&b"\x03"[..], b"", b"not postcard at all"] {
        cell.session
            .put(cell.keys.twin_states(), garbage)
            .wait()
            .unwrap();
    }
    let info = info_when(&cell, |i| i.rejected >= 3);
    println!("bridge info: {info:?}");
    assert_eq!(info.rejected, 3, "{info:?}");
    assert!(
        info.joint_states >= count as u64 && info.tf == info.joint_states,
        "{info:?}"
    );
    assert!(info.description_replies >= 1, "{info:?}");
    assert!(info.alarms >= 1, "{info:?}");
    assert_eq!(info.dropped, 0);
}

#[test]
fn the_rate_namespace_and_domain_options() {
    if let Err(why) = python_ready() {
        println!("SKIPPED: {why}");
        return;
    }
    let args = [
        "--rate",
        "50",
        "--namespace",
        "/cellA/twin",
        "--domain",
        "3",
    ];
    let cell = start_cell("ros2-rate", &args);
    let client = cell.client();
    octotwin_core::client::block_on(client.send(&moving_plan(72)))
        .unwrap()
        .expect("the plan accepted");
    let client_args = [
        "--count",
        "12",
        "--namespace",
        "/cellA/twin",
        "--domain",
        "3",
    ];
    let client_args: Vec<String> = client_args.iter().map(|a| a.to_string()).collect();
    let out = run_client(&cell, &client_args, Duration::from_secs(120));
    // Keys under domain 3 and the namespace (the client subscribed there and got samples);
    // tokens with the namespace mangled and the topics in it.
    let tokens: Vec<&Value> = lines(&out, "token")
        .into_iter()
        .map(|l| &l["token"])
        .collect();
    assert_eq!(tokens.len(), 13, "{tokens:?}");
    for t in &tokens {
        assert_eq!(
            (t["domain"].as_i64(), t["namespace"].as_str()),
            (Some(3), Some("/cellA/twin"))
        );
        assert!(
            t["key"]
                .as_str()
                .unwrap()
                .contains("/%cellA%twin/octotwin_ros2"),
            "{t}"
        );
        if t["kind"] != "NN" {
            assert!(
                t["topic"].as_str().unwrap().starts_with("/cellA/twin/"),
                "{t}"
            );
        }
    }
    let rd = lines(&out, "robot_description");
    assert!(!rd.is_empty(), "no robot description in the namespace");
    let stamps: Vec<f64> = lines(&out, "joint_state")
        .iter()
        .map(|l| {
            let msg: JointState = serde_json::from_value(l["joint_state"].clone()).unwrap();
            msg.header.stamp.as_secs()
        })
        .collect();
    let gaps: Vec<f64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    println!("stamp gaps at --rate 50: {gaps:?}");
    // Never faster than 50 Hz; in lockstep every state reaches the bridge, so each gap is
    // exactly 20 control periods.
    assert_eq!(gaps.len(), 11);
    for gap in &gaps {
        assert!((gap - 0.020).abs() < 1e-6, "{gaps:?}");
    }
    let info: Ros2Info = common::info(&cell, Component::Ros2);
    assert!(info.joint_states * 20 <= info.states + 20, "{info:?}");
}

/// A left-arm trajectory to `left_1`, `left_2` = `end`, through its half at 2 s, there at 4 s.
fn left_trajectory(end: [f64; 2]) -> JointTrajectory {
    let point = |k: f64, sec| JointTrajectoryPoint {
        positions: vec![k * end[0], k * end[1]],
        time_from_start: RosDuration { sec, nanosec: 0 },
        ..JointTrajectoryPoint::default()
    };
    JointTrajectory {
        joint_names: vec!["left_1".into(), "left_2".into()],
        points: vec![point(0.5, 2), point(1.0, 4)],
        ..JointTrajectory::default()
    }
}

/// The bridge's info once `done` holds of it (or after 30 s, for the caller to assert on).
fn info_when(cell: &common::TestCell, done: impl Fn(&Ros2Info) -> bool) -> Ros2Info {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let info: Ros2Info = common::info(cell, Component::Ros2);
        if done(&info) || Instant::now() > deadline {
            return info;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Puts `payload` on the bridge's trajectory key from the test session, with an rmw_zenoh
/// attachment of sequence number `seq` unless `None`.
fn put_trajectory(cell: &common::TestCell, payload: Vec<u8>, seq: Option<i64>) {
    let key =
        TopicInfo::of::<JointTrajectory>("/octotwin/joint_trajectory", DEFAULT_QOS).key_expr(0);
    let mut put = cell.session.put(key, payload);
    if let Some(sequence_number) = seq {
        let a = Attachment {
            sequence_number,
            source_timestamp: 1,
            gid: [7; 16],
        };
        put = put.attachment(a.encode().to_vec());
    }
    put.wait().unwrap();
}

/// The last twin state's joint angles.
fn last_q(states: &States) -> [f64; JOINTS] {
    states
        .lock()
        .unwrap()
        .last_key_value()
        .map(|(_, s)| s.q)
        .expect("a state")
}

/// Bad trajectories, each refused by the bridge with its reason (`rejected` counting on from
/// `before`), then one outside the limits refused by the controller with its reason.
fn refuse_bad_trajectories(cell: &common::TestCell, before: u64) -> Ros2Info {
    let mut unknown = left_trajectory([0.3, -0.4]);
    unknown.joint_names[1] = "left_9".into();
    let mut nan = left_trajectory([0.3, -0.4]);
    nan.points[1].positions[0] = f64::NAN;
    let bad = [
        ("malformed CDR", vec![0, 1, 0, 0, 9, 9], Some(2)),
        ("no attachment", left_trajectory([0.3, -0.4]).to_cdr(), None),
        ("unknown joint `left_9`", unknown.to_cdr(), Some(3)),
        ("non-finite", nan.to_cdr(), Some(4)),
    ];
    for (k, (why, payload, seq)) in bad.into_iter().enumerate() {
        put_trajectory(cell, payload, seq);
        let want = before + 1 + k as u64;
        let info = info_when(cell, |i| i.rejected == want);
        assert_eq!(info.rejected, want, "{why}: {info:?}");
        let reason = info.last_refusal.unwrap_or_default();
        assert!(reason.contains(why), "{why}: {reason}");
    }
    put_trajectory(cell, left_trajectory([0.3, 10.0]).to_cdr(), Some(5));
    let info = info_when(cell, |i| i.refused == 1);
    assert_eq!(info.refused, 1, "{info:?}");
    let reason = info.last_refusal.clone().unwrap_or_default();
    assert!(reason.contains("outside"), "{reason}");
    info
}

#[test]
fn a_joint_trajectory_runs_as_a_plan_and_bad_ones_move_nothing() {
    if let Err(why) = python_ready() {
        println!("SKIPPED: {why}");
        return;
    }
    let cell = start_cell("ros2-trajectory", &[]);
    let info = info_when(&cell, |i| i.states > 0);
    assert!(info.states > 0, "the bridge saw no state");
    let (records, _records) = common::record_runs(&cell);
    let (states, _states) = record_states(&cell);

    // The good one, from the independent client (rosbags' CDR)…
    let end = [0.3, -0.4];
    let json = serde_json::to_string(&left_trajectory(end)).unwrap();
    let out = run_client(
        &cell,
        &["--send-trajectory".into(), json],
        Duration::from_secs(60),
    );
    assert!(out.iter().any(|l| l.get("sent").is_some()), "{out:?}");
    // …and a second one while it runs: refused.
    std::thread::sleep(Duration::from_millis(200));
    put_trajectory(&cell, left_trajectory([0.1, 0.1]).to_cdr(), Some(1));
    let deadline = Instant::now() + Duration::from_secs(300);
    while records.lock().unwrap().is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let record = records
        .lock()
        .unwrap()
        .first()
        .cloned()
        .expect("a record of the trajectory");
    assert_eq!(record.outcome, RunOutcome::Completed, "{:?}", record.reason);
    let info = info_when(&cell, |i| i.runs == 1);
    assert_eq!(info.rejected, 1, "{info:?}");
    let reason = info.last_refusal.as_deref().unwrap_or_default();
    assert!(reason.contains("in progress"), "{info:?}");
    assert_eq!(info.last_run.as_ref().map(|r| r.0), Some(record.run_id));
    // The robot rests at the trajectory's end; the right arm never moved.
    std::thread::sleep(Duration::from_millis(300));
    let rest = last_q(&states);
    println!("at rest after the trajectory: {rest:?}");
    let off = [rest[0] - end[0], rest[1] - end[1]];
    assert!(off.iter().all(|e| e.abs() < 5e-3), "{rest:?}");
    assert!(rest[4..].iter().all(|q| q.abs() < 5e-3), "{rest:?}");

    let info = refuse_bad_trajectories(&cell, 1);
    println!("bridge info: {info:?}");
    assert_eq!((info.trajectories, info.runs), (7, 1), "{info:?}");
    // Nothing else ran, nothing moved.
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(records.lock().unwrap().len(), 1);
    let moved = last_q(&states);
    assert!(
        moved.iter().zip(rest).all(|(a, b)| (a - b).abs() < 1e-3),
        "{moved:?}"
    );
}

/// A FollowJointTrajectory goal of `trajectory` as the client's JSON (the Rust types leave
/// out the empty multi-DOF points).
fn goal_json(trajectory: JointTrajectory) -> String {
    let mut goal = serde_json::to_value(FjtGoal {
        trajectory,
        ..FjtGoal::default()
    })
    .unwrap();
    goal["multi_dof_trajectory"]["points"] = serde_json::json!([]);
    goal.to_string()
}

/// The client's result line of goal `i`.
fn result_of(out: &[Value], i: usize) -> &Value {
    lines(out, "result")
        .into_iter()
        .find(|l| l["goal"] == i)
        .unwrap_or_else(|| panic!("no result of goal {i}: {out:?}"))
}

#[test]
fn follow_joint_trajectory_goals_end_with_their_ros_error_codes() {
    if let Err(why) = python_ready() {
        println!("SKIPPED: {why}");
        return;
    }
    let cell = start_cell("ros2-action", &[]);
    let info = info_when(&cell, |i| i.states > 0);
    assert!(info.states > 0, "the bridge saw no state");
    let (records, _records) = common::record_runs(&cell);
    let (states, _states) = record_states(&cell);
    let (stamps, _stamps) = count_stamps(&cell);
    let end = [-0.3, 0.35];
    let mut unknown = left_trajectory(end);
    unknown.joint_names[0] = "left_9".into();
    // Within the joint's range but far too fast: the limit monitor trips the run.
    let too_fast = JointTrajectory {
        joint_names: vec!["left_1".into()],
        points: vec![JointTrajectoryPoint {
            positions: vec![1.2],
            time_from_start: RosDuration {
                sec: 0,
                nanosec: 200_000_000,
            },
            ..JointTrajectoryPoint::default()
        }],
        ..JointTrajectory::default()
    };
    let goals = [
        left_trajectory(end),
        unknown,
        left_trajectory([0.3, 10.0]),
        too_fast,
    ];
    let mut args = Vec::new();
    for goal in goals {
        args.extend(["--goal".to_string(), goal_json(goal)]);
    }
    let out = run_client(&cell, &args, Duration::from_secs(600));
    for l in &out {
        println!("{l}");
    }
    for i in 0..3 {
        let accepted = lines(&out, "accepted").into_iter().find(|l| l["goal"] == i);
        assert_eq!(
            accepted.map(|l| &l["accepted"]),
            Some(&Value::Bool(true)),
            "{out:?}"
        );
    }
    // The good goal: executing, then succeeded, with feedback of its two joints.
    let good = result_of(&out, 0);
    assert_eq!(
        (
            good["status"].as_i64(),
            good["result"]["error_code"].as_i64()
        ),
        (Some(4), Some(0)),
        "{good}"
    );
    assert_eq!(good["statuses"], serde_json::json!([2, 4]), "{good}");
    assert!(good["feedback"].as_u64().unwrap() > 0, "{good}");
    assert_eq!(
        good["last_feedback"]["joint_names"],
        serde_json::json!(["left_1", "left_2"])
    );
    // Feedback for every tenth control period of the run (the controller's setpoint of the
    // period with the twin's state of the same step), each point one value per joint;
    // error = desired − actual as rosbags decodes it, and never larger than the run
    // record's largest tracking error (the record has every period, the feedback a tenth).
    let number = |key: &str| {
        good[key]
            .as_f64()
            .unwrap_or_else(|| panic!("no {key}: {good}"))
    };
    let good_record = records
        .lock()
        .unwrap()
        .first()
        .cloned()
        .expect("the good run's record");
    let (feedback, periods) = (number("feedback"), good_record.steps as f64);
    println!("feedback: {feedback} messages for {periods} control periods");
    assert!(
        feedback * 10.0 >= 0.9 * periods && feedback * 10.0 <= periods + 10.0,
        "{good}"
    );
    assert_eq!(number("feedback_desired"), feedback, "{good}");
    assert_eq!(number("feedback_bad_lengths"), 0.0, "{good}");
    assert!(number("feedback_error_mismatch") < 1e-12, "{good}");
    let largest = number("feedback_largest_error");
    let recorded = good_record.max_error[..2]
        .iter()
        .fold(0.0, |m: f64, e| m.max(e.abs()));
    println!("feedback: largest error {largest:.3e} rad, the record's {recorded:.3e} rad");
    assert!(largest > 0.0 && largest <= recorded + 1e-12, "{good}");
    let rest = last_q(&states);
    println!("at rest after the goal: {rest:?}");
    assert!(
        (rest[0] - end[0]).abs() < 5e-3 && (rest[1] - end[1]).abs() < 5e-3,
        "{rest:?}"
    );
    // An unknown joint: INVALID_JOINTS; outside the limits: INVALID_GOAL with the
    // controller's reason. Both aborted, neither ran.
    let joints = result_of(&out, 1);
    assert_eq!(
        (
            joints["status"].as_i64(),
            joints["result"]["error_code"].as_i64()
        ),
        (Some(6), Some(-2))
    );
    assert!(
        joints["result"]["error_string"]
            .as_str()
            .unwrap()
            .contains("left_9"),
        "{joints}"
    );
    let limits = result_of(&out, 2);
    assert_eq!(
        (
            limits["status"].as_i64(),
            limits["result"]["error_code"].as_i64()
        ),
        (Some(6), Some(-1))
    );
    assert!(
        limits["result"]["error_string"]
            .as_str()
            .unwrap()
            .contains("outside"),
        "{limits}"
    );
    // The too fast one ran and tripped: PATH_TOLERANCE_VIOLATED with the record's reason.
    let tripped = result_of(&out, 3);
    let record = records
        .lock()
        .unwrap()
        .last()
        .cloned()
        .expect("the tripped run's record");
    println!("tripped run: {:?} {:?}", record.outcome, record.reason);
    assert_eq!(record.outcome, RunOutcome::Tripped);
    let code = (
        tripped["status"].as_i64(),
        tripped["result"]["error_code"].as_i64(),
    );
    assert_eq!(code, (Some(6), Some(-4)), "{tripped}");
    let why = tripped["result"]["error_string"].as_str().unwrap();
    assert!(
        why.starts_with("tripped at") && why.contains("left_1"),
        "{why}"
    );
    assert_eq!(
        records.lock().unwrap().len(),
        2,
        "the good run and the tripped one only"
    );
    let info: Ros2Info = common::info(&cell, Component::Ros2);
    println!("bridge info: {info:?}");
    let counts = (
        info.goals,
        info.cancels,
        info.rejected,
        info.refused,
        info.runs,
    );
    assert_eq!(counts, (4, 0, 1, 1, 2), "{info:?}");
    // Across two runs (the bridge on the single states while each ran, on the batches
    // before, between and after), every state on /joint_states once.
    std::thread::sleep(Duration::from_millis(300));
    each_state_once_on_joint_states(&stamps);
}

/// The last twin state.
fn last_state(states: &States) -> msg::JointState {
    states
        .lock()
        .unwrap()
        .last_key_value()
        .map(|(_, s)| s.clone())
        .expect("a state")
}

/// Waits (up to 60 s, for a loaded host) until `records` holds `n` records.
fn wait_records(records: &common::Records, n: usize) -> Vec<msg::RunRecord> {
    let deadline = Instant::now() + Duration::from_secs(60);
    while records.lock().unwrap().len() < n && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    records.lock().unwrap().clone()
}

/// The drives are off and the brakes on in `state`.
fn drives_off(state: &msg::JointState) -> bool {
    !state.flags.contains(msg::StateFlags::ENABLED) && state.flags.contains(msg::StateFlags::BRAKES)
}

#[test]
fn a_cancelled_goal_stops_its_run_with_drives_off_and_ends_canceled() {
    if let Err(why) = python_ready() {
        println!("SKIPPED: {why}");
        return;
    }
    let cell = start_cell("ros2-cancel", &[]);
    let info = info_when(&cell, |i| i.states > 0);
    assert!(info.states > 0, "the bridge saw no state");
    let (records, _records) = common::record_runs(&cell);
    let (states, _states) = record_states(&cell);
    let args = [
        "--goal".to_string(),
        goal_json(left_trajectory([-0.3, 0.35])),
        "--cancel".into(),
    ];
    let out = run_client(&cell, &args, Duration::from_secs(300));
    for l in &out {
        println!("{l}");
    }
    // The cancel is accepted: the goal listed as canceling (ERROR_NONE).
    let cancel = &lines(&out, "cancel")[0];
    assert_eq!(cancel["cancel"], 0, "{out:?}");
    // Its result: CANCELED, SUCCESSFUL as joint_trajectory_controller's, with the reason.
    let result = result_of(&out, 0);
    assert_eq!(
        (
            result["status"].as_i64(),
            result["result"]["error_code"].as_i64()
        ),
        (Some(5), Some(0)),
        "{result}"
    );
    assert_eq!(result["statuses"], serde_json::json!([2, 3, 5]), "{result}");
    let why = result["result"]["error_string"].as_str().unwrap();
    assert!(why.starts_with("cancelled by"), "{why}");
    // The record: aborted mid-run, for that reason; the drives off, the brakes on.
    let record = wait_records(&records, 1)
        .first()
        .cloned()
        .expect("the cancelled run's record");
    println!(
        "record: {:?} {:?} p_tot {} of {}",
        record.outcome, record.reason, record.achieved_p_tot, record.planned_p_tot
    );
    assert_eq!(record.outcome, RunOutcome::Aborted);
    assert_eq!(record.reason.as_deref(), Some(why));
    assert!(record.achieved_p_tot < record.planned_p_tot, "{record:?}");
    std::thread::sleep(Duration::from_millis(500));
    let state = last_state(&states);
    assert!(drives_off(&state), "{:?}", state.flags);
    // Stopped on the way: past the 0.02 rad the client waited for, short of the goal.
    println!("stopped at {:?}", &state.q[..2]);
    let moved = state.q[0].abs().max(state.q[1].abs());
    assert!(moved >= 0.02, "{:?}", state.q);
    assert!(
        state.q[0] > -0.3 + 0.02 && state.q[1] < 0.35 - 0.02,
        "{:?}",
        state.q
    );
    let info: Ros2Info = common::info(&cell, Component::Ros2);
    println!("bridge info: {info:?}");
    assert_eq!(
        (info.goals, info.cancels, info.cancels_refused),
        (1, 1, 0),
        "{info:?}"
    );
}

/// Puts a `sensor_msgs/JointState` command on `robot_joint_commands` from the test session,
/// with an rmw_zenoh attachment.
fn put_command(cell: &common::TestCell, names: &[&str], position: &[f64], seq: i64) {
    let cmd = JointState {
        name: names.iter().map(|n| n.to_string()).collect(),
        position: position.to_vec(),
        ..JointState::default()
    };
    let key = TopicInfo::of::<JointState>("/robot_joint_commands", DEFAULT_QOS).key_expr(0);
    let a = Attachment {
        sequence_number: seq,
        source_timestamp: 1,
        gid: [9; 16],
    };
    cell.session
        .put(key, cmd.to_cdr())
        .attachment(a.encode().to_vec())
        .wait()
        .unwrap();
}

/// Joint tracking tolerance of a streamed ramp, rad (as for a trajectory's end).
const STREAM_TOLERANCE: f64 = 5e-3;

#[test]
fn streamed_commands_drive_the_twin_and_a_stopped_stream_ends_in_a_protective_stop() {
    if let Err(why) = python_ready() {
        println!("SKIPPED: {why}");
        return;
    }
    let cell = start_cell("ros2-stream", &[]);
    let info = info_when(&cell, |i| i.states > 0);
    assert!(info.states > 0, "the bridge saw no state");
    let (records, _records) = common::record_runs(&cell);
    let (states, _states) = record_states(&cell);
    let deadline = Instant::now() + Duration::from_secs(30);
    while states.lock().unwrap().is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let before = last_q(&states);
    // A slow ramp of left_2 by 0.15 rad over 1.5 s at 100 Hz, the end held until the twin
    // is within 1 mrad of it (a lockstep twin on a loaded host runs slower than the wall
    // clock; at most 60 s), then silence.
    let spec = serde_json::json!({
        "joint": "left_2", "delta": 0.15, "seconds": 1.5, "hold": 60.0, "reach": 1e-3,
        "rate": 100, "after": 1.0, "quiet": true
    });
    let out = run_client(
        &cell,
        &["--stream".into(), spec.to_string()],
        Duration::from_secs(120),
    );
    for l in &out {
        println!("{l}");
    }
    let streamed = &lines(&out, "streamed")[0];
    let target = streamed["end"].as_f64().unwrap();
    let rjs = &lines(&out, "robot_joint_states")[0];
    assert!(
        rjs["robot_joint_states"].as_u64().unwrap() > 0 && rjs["full"] == true,
        "{rjs}"
    );
    // The stream's run: aborted by the stream's watchdog, drives off, brakes on. One run,
    // unless the loaded host once held the commands back for longer than the controller's
    // stream timeout, which stops the run (the watchdog at work): the next command then
    // opened a second. Each run ends by that timeout and tracks its reference; the last,
    // when the commands stopped, is judged below. (The client returns a second after its
    // last command: the bridge has had them all.)
    wait_records(&records, 1);
    let info = info_when(&cell, |i| i.last_run.is_some());
    let runs = wait_records(&records, info.streams as usize);
    assert!(
        (1..=2).contains(&info.streams) && runs.len() as u64 == info.streams,
        "{} records, {info:?}",
        runs.len()
    );
    for run in &runs {
        let reason = run.reason.clone().unwrap_or_default();
        assert!(
            run.outcome == RunOutcome::Aborted && reason.contains("within the stream timeout"),
            "{:?}: {reason}",
            run.outcome
        );
        assert!(
            run.max_error.iter().all(|e| e.abs() < STREAM_TOLERANCE),
            "{:?}",
            run.max_error
        );
    }
    if runs.len() > 1 {
        println!(
            "the host's stalls split the stream into {} runs",
            runs.len()
        );
    }
    let record = runs.last().cloned().expect("the streaming run's record");
    println!(
        "record: {:?} {:?}, {} periods, max error {:?}, final error {:?}",
        record.outcome, record.reason, record.steps, record.max_error, record.final_error
    );
    let twin: msg::TwinInfo = common::info(&cell, Component::Twin);
    println!("twin stats: {:?}", twin.stats);
    let ctl: msg::ControllerInfo = common::info(&cell, Component::Controller);
    println!(
        "controller: handling {:?} rejected {}",
        ctl.handling, ctl.rejected
    );
    assert_eq!(record.outcome, RunOutcome::Aborted);
    let reason = record.reason.clone().unwrap_or_default();
    assert!(
        reason.contains("no streamed setpoint within the stream timeout"),
        "{reason}"
    );
    // The drives went off (as the client saw the efforts vanish) not before the
    // controller's stream timeout of 0.1 s after the last command, and within it plus 1 s
    // (room for a loaded host: a liveness bound, not a measure).
    let stopped = rjs["stopped_after_s"]
        .as_f64()
        .expect("the drives went off");
    assert!(
        (0.1..1.1).contains(&stopped),
        "drives off {stopped} s after the last command"
    );
    // The twin followed: within the tolerance of the servoed reference all along, and of the
    // last command at the stop; the other joints held.
    assert!(
        record.max_error.iter().all(|e| e.abs() < STREAM_TOLERANCE),
        "{:?}",
        record.max_error
    );
    assert!(
        record
            .final_error
            .iter()
            .all(|e| e.abs() < STREAM_TOLERANCE),
        "{:?}",
        record.final_error
    );
    std::thread::sleep(Duration::from_millis(300));
    let state = last_state(&states);
    assert!(drives_off(&state), "{:?}", state.flags);
    assert!(
        (state.q[1] - target).abs() < STREAM_TOLERANCE,
        "{:?} for {target}",
        state.q
    );
    assert!(
        (state.q[1] - before[1] - 0.15).abs() < STREAM_TOLERANCE,
        "{:?}",
        state.q
    );
    for j in [0, 2, 3, 4, 5, 6, 7] {
        assert!(
            (state.q[j] - before[j]).abs() < STREAM_TOLERANCE,
            "joint {j}: {:?}",
            state.q
        );
    }
    let info = info_when(&cell, |i| i.last_run.is_some());
    println!("bridge info: {info:?}");
    // Every command (at most those sent: a put may be dropped) became a setpoint of the
    // stream's runs.
    assert_eq!(
        (info.streams, info.rejected),
        (runs.len() as u64, 0),
        "{info:?}"
    );
    assert!(
        info.setpoints == info.commands && info.commands <= streamed["streamed"].as_u64().unwrap(),
        "{info:?}"
    );
    let commands = info.commands;

    // Bad commands: refused by the bridge with their reason, counted, nothing moves.
    let rest = last_q(&states);
    let bad: [(&[&str], &[f64], &str); 3] = [
        (&["left_2"], &[f64::NAN], "non-finite"),
        (&["left_7"], &[0.1], "unknown joint `left_7`"),
        (&["left_2"], &[2.0], "outside"),
    ];
    for (k, (names, position, why)) in bad.into_iter().enumerate() {
        put_command(&cell, names, position, k as i64 + 1);
        let want = k as u64 + 1;
        let info = info_when(&cell, |i| i.rejected == want);
        assert_eq!(info.rejected, want, "{why}: {info:?}");
        let reason = info.last_refusal.unwrap_or_default();
        assert!(reason.contains(why), "{why}: {reason}");
    }
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(records.lock().unwrap().len(), runs.len(), "no other run");
    let moved = last_q(&states);
    assert!(
        moved.iter().zip(rest).all(|(a, b)| (a - b).abs() < 1e-6),
        "{moved:?}"
    );
    let info: Ros2Info = common::info(&cell, Component::Ros2);
    let streams = runs.len() as u64;
    assert_eq!(
        (info.streams, info.commands),
        (streams, commands + 3),
        "{info:?}"
    );
    assert_eq!(info.setpoints, commands, "{info:?}");
}

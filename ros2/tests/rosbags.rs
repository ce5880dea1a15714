//! The bridge's CDR against `rosbags` (PyPI, pure Python; its Jazzy type store): for the
//! same content both write the same bytes, and rosbags reads the bridge's bytes back to the
//! same values. Says SKIPPED when python3 cannot import rosbags.

use std::io::Write;
use std::process::{Command, Stdio};

use octotwin_core::{JOINTS, Message, Robot, msg};
use octotwin_ros2::bridge::Converter;
use octotwin_ros2::msgs::{
    Duration, Header, JointState, JointTrajectory, JointTrajectoryPoint, RosMessage, StringMsg,
    TfMessage, Time,
};
use serde::Serialize;
use serde_json::{Value, json};

use octotwin_testkit as common;

const SCRIPT: &str = "tests/python/rosbags_roundtrip.py";

/// Why python3 with rosbags is not usable here, if it is not.
fn python_with_rosbags() -> Result<String, String> {
    common::python_with(
        &["rosbags"],
        &["rosbags"],
        "python3 -m pip install rosbags==0.11.9",
    )
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// One case: its name, type, content and our payload.
fn case<T: RosMessage + Serialize>(name: &str, msg: &T) -> Value {
    json!({
        "name": name,
        "type": T::TYPE_NAME,
        "value": serde_json::to_value(msg).unwrap(),
        "cdr": hex(&msg.to_cdr()),
    })
}

fn names(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

/// A twin state at a pose with a different angle on every joint.
fn twin_state() -> msg::JointState {
    msg::JointState {
        schema: msg::JointState::VERSION,
        step: 4321,
        sim_time: 4.321,
        q: [0.1, 0.2, -0.3, 0.15, -0.1, -0.2, 0.3, -0.15],
        qd: std::array::from_fn(|j| 0.05 * j as f64 - 0.2),
        current: [0.0; JOINTS],
        torque: std::array::from_fn(|j| 3.25 * j as f64 - 10.0),
        flags: msg::StateFlags::default(),
    }
}

/// The messages compared: what the bridge publishes for a twin state, edge cases, and a
/// trajectory as a ROS host would send one.
fn cases() -> Vec<Value> {
    let (urdf, _) = Robot::reference_texts();
    let converter = Converter::new(Robot::reference(), urdf).unwrap();
    let state = twin_state();
    let trajectory = JointTrajectory {
        header: Header {
            stamp: Time { sec: 0, nanosec: 0 },
            frame_id: String::new(),
        },
        joint_names: names(&["left_1", "left_2", "left_3", "left_4"]),
        points: (1..=3)
            .map(|k| JointTrajectoryPoint {
                positions: vec![0.1 * f64::from(k), -0.2, 0.3, 0.05],
                velocities: if k == 3 { vec![0.0; 4] } else { vec![] },
                accelerations: vec![],
                effort: vec![],
                time_from_start: Duration {
                    sec: k,
                    nanosec: 250_000_000,
                },
            })
            .collect(),
    };
    let empty = JointState {
        header: Header {
            stamp: Time {
                sec: -3,
                nanosec: 7,
            },
            frame_id: "base".into(),
        },
        ..JointState::default()
    };
    vec![
        case("joint_states", &converter.joint_state(&state).unwrap()),
        case("empty_joint_state", &empty),
        case("tf", &converter.tf(&state).unwrap()),
        case("robot_description", &StringMsg { data: urdf.into() }),
        case("trajectory", &trajectory),
        case(
            "time",
            &Time {
                sec: 1_700_000_000,
                nanosec: 999_999_999,
            },
        ),
        case("empty_tf", &TfMessage::default()),
    ]
}

#[test]
fn rosbags_writes_and_reads_the_same_cdr() {
    let version = match python_with_rosbags() {
        Ok(v) => v,
        Err(why) => {
            println!("SKIPPED: {why}");
            return;
        }
    };
    println!("python3 with rosbags {version}");
    let cases = cases();
    let mut child = Command::new("python3")
        .arg(SCRIPT)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 starts");
    let input = serde_json::to_vec(&cases).unwrap();
    child.stdin.take().unwrap().write_all(&input).unwrap();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(lines.len(), cases.len(), "{stdout}");
    for (case, line) in cases.iter().zip(&lines) {
        let name = &case["name"];
        assert_eq!(&line["name"], name);
        // Same bytes for the same content…
        assert_eq!(
            line["rosbags_cdr"], case["cdr"],
            "{name}: rosbags wrote other bytes"
        );
        // …and rosbags reads ours to the same values (JSON numbers compare as f64/i64).
        assert_eq!(
            line["decoded"], case["value"],
            "{name}: rosbags read other values"
        );
        println!(
            "{name}: {} bytes, equal both ways",
            case["cdr"].as_str().unwrap().len() / 2
        );
    }
}

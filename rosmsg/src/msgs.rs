//! The ROS 2 message types the bridge speaks, field for field as in their Jazzy `.msg`
//! definitions (field names too, so their JSON is what `rosbags` builds them from), each with
//! its CDR layout and, for the topic types, the Jazzy type name and RIHS01 type hash; the
//! types recorded to MCAP also carry their `.msg` text ([`Definition`]).

use serde::{Deserialize, Serialize};

use crate::cdr::{CdrError, Reader, Writer};

/// A value with a CDR layout (a message or a structure nested in one).
pub trait Cdr: Sized {
    /// Appends the fields in their order.
    fn write(&self, w: &mut Writer);
    /// Reads the fields in their order.
    fn read(r: &mut Reader) -> Result<Self, CdrError>;
}

/// A ROS 2 message type that travels on a topic.
pub trait RosMessage: Cdr {
    /// `package/msg/Name`.
    const TYPE_NAME: &'static str;
    /// The RIHS01 hash of the type description (REP 2016), as Jazzy computes it.
    const TYPE_HASH: &'static str;

    /// The whole payload: encapsulation header and body.
    fn to_cdr(&self) -> Vec<u8> {
        let mut w = Writer::default();
        self.write(&mut w);
        w.finish()
    }

    /// Decodes a whole payload; bytes beyond the message's padding are refused.
    fn from_cdr(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let msg = Self::read(&mut r)?;
        r.finish()?;
        Ok(msg)
    }
}

/// One `.msg` definition: the type's `package/Name` and its fields, one a line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MsgDef {
    /// `package/Name`, as a nested field names the type.
    pub name: &'static str,
    /// The fields (Jazzy's, without comments or constants).
    pub text: &'static str,
}

/// A topic type whose `.msg` definition travels with it: an MCAP `ros2msg` schema.
pub trait Definition: RosMessage {
    /// The type's own definition, then every type it nests, each once.
    const DEFINITIONS: &'static [MsgDef];

    /// The `ros2msg` schema text (as rosbag2 writes it): the type's own fields, then for each
    /// nested type a line of 80 `=`, `MSG: package/Name` and its fields.
    fn schema_text() -> String {
        let mut parts = Self::DEFINITIONS.iter();
        let mut text = parts.next().map(|d| d.text.to_string()).unwrap_or_default();
        for d in parts {
            text.push_str(&"=".repeat(80));
            text.push_str(&format!("\nMSG: {}\n{}", d.name, d.text));
        }
        text
    }
}

const TIME_MSG: MsgDef = MsgDef {
    name: "builtin_interfaces/Time",
    text: "int32 sec\nuint32 nanosec\n",
};
const HEADER_MSG: MsgDef = MsgDef {
    name: "std_msgs/Header",
    text: "builtin_interfaces/Time stamp\nstring frame_id\n",
};

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since an epoch.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds, 0 ≤ nanosec < 10⁹.
    pub nanosec: u32,
}

impl Time {
    /// The time `t` seconds after the epoch, to the nearest nanosecond; `None` for a
    /// non-finite time or one outside the `int32` seconds.
    pub fn from_secs(t: f64) -> Option<Time> {
        let ns = (t * 1e9).round();
        if !ns.is_finite() {
            return None;
        }
        let sec = (ns / 1e9).floor();
        let nanosec = (ns - sec * 1e9) as u32; // in [0, 1e9): ns and sec are whole numbers
        let sec = i32::try_from(sec as i64).ok()?;
        Some(Time { sec, nanosec })
    }

    /// This time in seconds.
    pub fn as_secs(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

impl Cdr for Time {
    fn write(&self, w: &mut Writer) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(Time {
            sec: r.i32("sec")?,
            nanosec: r.u32("nanosec")?,
        })
    }
}

impl RosMessage for Time {
    const TYPE_NAME: &'static str = "builtin_interfaces/msg/Time";
    const TYPE_HASH: &'static str =
        "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197";
}

/// `builtin_interfaces/msg/Duration`: the same layout as [`Time`], a span rather than an
/// instant.
pub type Duration = Time;

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Time of the data.
    pub stamp: Time,
    /// Frame the data is expressed in.
    pub frame_id: String,
}

impl Cdr for Header {
    fn write(&self, w: &mut Writer) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string("frame_id")?,
        })
    }
}

/// `sensor_msgs/msg/JointState`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp and frame (the frame is unused for joint states).
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad.
    pub position: Vec<f64>,
    /// Velocities, rad/s.
    pub velocity: Vec<f64>,
    /// Efforts (joint torques), N·m.
    pub effort: Vec<f64>,
}

impl Cdr for JointState {
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string_seq(&self.name);
        w.f64_seq(&self.position);
        w.f64_seq(&self.velocity);
        w.f64_seq(&self.effort);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(JointState {
            header: Header::read(r)?,
            name: r.string_seq("name")?,
            position: r.f64_seq("position")?,
            velocity: r.f64_seq("velocity")?,
            effort: r.f64_seq("effort")?,
        })
    }
}

impl RosMessage for JointState {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/JointState";
    const TYPE_HASH: &'static str =
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e";
}

impl Definition for JointState {
    const DEFINITIONS: &'static [MsgDef] = &[
        MsgDef {
            name: "sensor_msgs/JointState",
            text: "std_msgs/Header header\nstring[] name\nfloat64[] position\n\
                   float64[] velocity\nfloat64[] effort\n",
        },
        HEADER_MSG,
        TIME_MSG,
    ];
}

/// `std_msgs/msg/String`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

impl Cdr for StringMsg {
    fn write(&self, w: &mut Writer) {
        w.string(&self.data);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(StringMsg {
            data: r.string("data")?,
        })
    }
}

impl RosMessage for StringMsg {
    const TYPE_NAME: &'static str = "std_msgs/msg/String";
    const TYPE_HASH: &'static str =
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";
}

impl Definition for StringMsg {
    const DEFINITIONS: &'static [MsgDef] = &[MsgDef {
        name: "std_msgs/String",
        text: "string data\n",
    }];
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion` (x, y, z vector part, w scalar part).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// i component.
    pub x: f64,
    /// j component.
    pub y: f64,
    /// k component.
    pub z: f64,
    /// Scalar part.
    pub w: f64,
}

/// `geometry_msgs/msg/Transform`: the child frame's origin and orientation in the parent.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Origin of the child in the parent, m.
    pub translation: Vector3,
    /// Rotation from child to parent coordinates.
    pub rotation: Quaternion,
}

impl Cdr for Transform {
    fn write(&self, w: &mut Writer) {
        let (t, q) = (&self.translation, &self.rotation);
        for v in [t.x, t.y, t.z, q.x, q.y, q.z, q.w] {
            w.f64(v);
        }
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        let mut f = |field| r.f64(field);
        Ok(Transform {
            translation: Vector3 {
                x: f("translation.x")?,
                y: f("translation.y")?,
                z: f("translation.z")?,
            },
            rotation: Quaternion {
                x: f("rotation.x")?,
                y: f("rotation.y")?,
                z: f("rotation.z")?,
                w: f("rotation.w")?,
            },
        })
    }
}

/// `geometry_msgs/msg/TransformStamped`: frame `child_frame_id` in `header.frame_id`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// Child frame.
    pub child_frame_id: String,
    /// The child in the parent.
    pub transform: Transform,
}

impl Cdr for TransformStamped {
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        self.transform.write(w);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(TransformStamped {
            header: Header::read(r)?,
            child_frame_id: r.string("child_frame_id")?,
            transform: Transform::read(r)?,
        })
    }
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl Cdr for TfMessage {
    fn write(&self, w: &mut Writer) {
        w.count(self.transforms.len());
        for t in &self.transforms {
            t.write(w);
        }
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        // Header (8 + 5) + child (5) + 7 float64: at least 74 bytes each.
        let n = r.count("transforms", 74)?;
        let transforms = (0..n)
            .map(|_| TransformStamped::read(r))
            .collect::<Result<_, _>>()?;
        Ok(TfMessage { transforms })
    }
}

impl RosMessage for TfMessage {
    const TYPE_NAME: &'static str = "tf2_msgs/msg/TFMessage";
    const TYPE_HASH: &'static str =
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087";
}

impl Definition for TfMessage {
    const DEFINITIONS: &'static [MsgDef] = &[
        MsgDef {
            name: "tf2_msgs/TFMessage",
            text: "geometry_msgs/TransformStamped[] transforms\n",
        },
        MsgDef {
            name: "geometry_msgs/TransformStamped",
            text: "std_msgs/Header header\nstring child_frame_id\n\
                   geometry_msgs/Transform transform\n",
        },
        HEADER_MSG,
        TIME_MSG,
        MsgDef {
            name: "geometry_msgs/Transform",
            text: "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
        },
        MsgDef {
            name: "geometry_msgs/Vector3",
            text: "float64 x\nfloat64 y\nfloat64 z\n",
        },
        MsgDef {
            name: "geometry_msgs/Quaternion",
            text: "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
        },
    ];
}

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    /// Positions, rad (one per joint name, or empty).
    pub positions: Vec<f64>,
    /// Velocities, rad/s.
    pub velocities: Vec<f64>,
    /// Accelerations, rad/s².
    pub accelerations: Vec<f64>,
    /// Efforts, N·m.
    pub effort: Vec<f64>,
    /// When the point is to be reached, from the trajectory's start.
    pub time_from_start: Duration,
}

impl Cdr for JointTrajectoryPoint {
    fn write(&self, w: &mut Writer) {
        for v in [
            &self.positions,
            &self.velocities,
            &self.accelerations,
            &self.effort,
        ] {
            w.f64_seq(v);
        }
        self.time_from_start.write(w);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(JointTrajectoryPoint {
            positions: r.f64_seq("positions")?,
            velocities: r.f64_seq("velocities")?,
            accelerations: r.f64_seq("accelerations")?,
            effort: r.f64_seq("effort")?,
            time_from_start: Duration::read(r)?,
        })
    }
}

/// `trajectory_msgs/msg/JointTrajectory`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectory {
    /// Stamp (zero: start now) and frame.
    pub header: Header,
    /// The joints the points' arrays refer to, in their order.
    pub joint_names: Vec<String>,
    /// The points.
    pub points: Vec<JointTrajectoryPoint>,
}

impl Cdr for JointTrajectory {
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string_seq(&self.joint_names);
        w.count(self.points.len());
        for p in &self.points {
            p.write(w);
        }
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let joint_names = r.string_seq("joint_names")?;
        // Four empty sequences and a duration: at least 24 bytes per point.
        let n = r.count("points", 24)?;
        let points = (0..n)
            .map(|_| JointTrajectoryPoint::read(r))
            .collect::<Result<_, _>>()?;
        Ok(JointTrajectory {
            header,
            joint_names,
            points,
        })
    }
}

impl RosMessage for JointTrajectory {
    const TYPE_NAME: &'static str = "trajectory_msgs/msg/JointTrajectory";
    const TYPE_HASH: &'static str =
        "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e";
}

#[cfg(test)]
mod tests {
    //! Golden payloads: the first three from the interop notes (rosbags 0.11.9, a hand
    //! encoder and mcap-ros2-support agreed on them), the TF one written by rosbags 0.11.9.
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    fn names(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| s.to_string()).collect()
    }

    /// Encodes `msg`, compares with `golden`, and decodes the golden bytes back to `msg`.
    fn both_ways<T: RosMessage + PartialEq + std::fmt::Debug>(msg: &T, golden: &str) {
        let golden = hex(golden);
        assert_eq!(msg.to_cdr(), golden, "{}", T::TYPE_NAME);
        assert_eq!(&T::from_cdr(&golden).unwrap(), msg);
    }

    const JOINT_STATE_8: &str = "0001000000f153650065cd1d010000000000000008000000070000006c6566745f310000070000006c6566745f320000070000006c6566745f330000070000006c6566745f3400000800000072696768745f31000800000072696768745f32000800000072696768745f33000800000072696768745f34000800000000000000000000009a9999999999b93f9a9999999999c93f343333333333d33f9a9999999999d93f000000000000e03f343333333333e33f676666666666e63f08000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000";

    #[test]
    fn joint_state_of_eight_joints_matches_the_golden_bytes() {
        let msg = JointState {
            header: Header {
                stamp: Time::from_secs(1700000000.5).unwrap(),
                frame_id: String::new(),
            },
            name: names(&[
                "left_1", "left_2", "left_3", "left_4", "right_1", "right_2", "right_3", "right_4",
            ]),
            // As the notes' generator wrote them: i·0.1 (0.30000000000000004, …).
            position: (0..8).map(|i| f64::from(i) * 0.1).collect(),
            velocity: vec![0.0; 8],
            effort: vec![],
        };
        assert_eq!(msg.header.stamp.nanosec, 500_000_000);
        assert_eq!(hex(JOINT_STATE_8).len(), 264);
        both_ways(&msg, JOINT_STATE_8);
    }

    #[test]
    fn compact_joint_state_pads_only_non_empty_float_sequences() {
        let msg = JointState {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "base".into(),
            },
            name: names(&["a", "bc"]),
            position: vec![1.0, 2.0],
            velocity: vec![],
            effort: vec![0.5, -0.5],
        };
        both_ways(
            &msg,
            "00010000010000000200000005000000626173650000000002000000020000006100000003000000626300000200000000000000000000000000f03f00000000000000400000000002000000000000000000e03f000000000000e0bf",
        );
    }

    #[test]
    fn joint_trajectory_matches_the_golden_bytes() {
        let msg = JointTrajectory {
            header: Header::default(),
            joint_names: names(&["left_1", "left_2"]),
            points: vec![JointTrajectoryPoint {
                positions: vec![0.5, -0.25],
                time_from_start: Duration { sec: 2, nanosec: 0 },
                ..JointTrajectoryPoint::default()
            }],
        };
        both_ways(
            &msg,
            "000100000000000000000000010000000000000002000000070000006c6566745f310000070000006c6566745f320000010000000200000000000000000000000000e03f000000000000d0bf0000000000000000000000000200000000000000",
        );
    }

    #[test]
    fn tf_message_and_string_match_rosbags_bytes() {
        let msg = TfMessage {
            transforms: vec![TransformStamped {
                header: Header {
                    stamp: Time { sec: 1, nanosec: 2 },
                    frame_id: "world".into(),
                },
                child_frame_id: "left_link1".into(),
                transform: Transform {
                    translation: Vector3 {
                        x: 0.0,
                        y: 0.3,
                        z: 0.0,
                    },
                    rotation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                        w: 1.0,
                    },
                },
            }],
        };
        both_ways(
            &msg,
            "0001000001000000010000000200000006000000776f726c640000000b0000006c6566745f6c696e6b3100000000000000000000333333333333d33f0000000000000000000000000000000000000000000000000000000000000000000000000000f03f",
        );
        let hello = StringMsg {
            data: "hello".into(),
        };
        both_ways(&hello, "000100000600000068656c6c6f00");
    }

    #[test]
    fn times_round_to_the_nanosecond_and_refuse_what_int32_cannot_hold() {
        assert_eq!(
            Time::from_secs(2.000_000_000_4),
            Some(Time { sec: 2, nanosec: 0 })
        );
        assert_eq!(
            Time::from_secs(1.999_999_999_6),
            Some(Time { sec: 2, nanosec: 0 })
        );
        assert_eq!(
            Time::from_secs(-0.25),
            Some(Time {
                sec: -1,
                nanosec: 750_000_000
            })
        );
        assert_eq!(Time::from_secs(f64::NAN), None);
        assert_eq!(Time::from_secs(3e9), None);
    }

    #[test]
    fn schema_texts_chain_the_nested_definitions_as_rosbag2_does() {
        let js = JointState::schema_text();
        assert!(
            js.starts_with("std_msgs/Header header\nstring[] name\n"),
            "{js}"
        );
        let sep = format!("{}\nMSG: ", "=".repeat(80));
        assert_eq!(js.matches(&sep).count(), 2, "{js}");
        assert!(js.contains(&format!(
            "{sep}std_msgs/Header\nbuiltin_interfaces/Time stamp\n"
        )));
        let tf = TfMessage::schema_text();
        for nested in ["TransformStamped", "Transform\n", "Vector3", "Quaternion"] {
            assert!(
                tf.contains(&format!("{sep}geometry_msgs/{nested}")),
                "{nested}: {tf}"
            );
        }
        assert_eq!(StringMsg::schema_text(), "string data\n");
    }

    #[test]
    fn truncated_payloads_of_every_type_are_refused() {
        let js = hex(JOINT_STATE_8);
        for cut in [0, 3, 4, 10, 100, 263] {
            assert!(JointState::from_cdr(&js[..cut]).is_err(), "cut at {cut}");
        }
        let mut long = js.clone();
        long.extend([1, 2, 3, 4, 5]);
        assert!(matches!(
            JointState::from_cdr(&long),
            Err(CdrError::Trailing(5))
        ));
    }
}

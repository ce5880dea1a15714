//! From octotwin's messages to ROS 2's, without I/O: a twin state becomes a
//! `sensor_msgs/JointState` and a `tf2_msgs/TFMessage` (what the ROS 2 bridge publishes and
//! the viewer records to MCAP); [`Decimator`] thins the stream to a rate in the twin's own
//! time.

use anyhow::{Context, ensure};
use nalgebra::{Rotation3, UnitQuaternion};
use octotwin_core::robot::{Frame, joint_name};
use octotwin_core::{ARM_JOINTS, Arm, JOINTS, Robot, kinematics::arm_q, msg};

use crate::msgs::{
    Header, JointState, Quaternion, TfMessage, Time, Transform, TransformStamped, Vector3,
};

/// The frames of one arm that `/tf` carries: the child link of each revolute joint and the
/// TCP, each with the frame it is given in.
#[derive(Clone, Debug, PartialEq, Eq)]
struct ArmFrames {
    /// The root link (`world`), parent of the first joint.
    root: String,
    /// Child link of each joint, then the TCP link.
    links: [String; ARM_JOINTS + 1],
}

/// Converts twin states to ROS 2 messages for one robot description.
#[derive(Clone, Debug)]
pub struct Converter {
    robot: Robot,
    frames: [ArmFrames; 2],
    names: Vec<String>,
}

impl Converter {
    /// A converter for `robot`, whose link names come from `urdf` (the text it was read from):
    /// for each arm the child links of its four revolute joints, `left_1`…`right_4`, and its
    /// `<arm>_tcp` link.
    pub fn new(robot: Robot, urdf: &str) -> anyhow::Result<Converter> {
        let model = urdf_rs::read_from_string(urdf).context("parsing URDF")?;
        let frames = [
            arm_frames(&model, Arm::Left)?,
            arm_frames(&model, Arm::Right)?,
        ];
        Ok(Converter {
            robot,
            frames,
            names: (0..JOINTS).map(joint_name).collect(),
        })
    }

    /// `sensor_msgs/JointState` of a twin state: the eight joints by name, positions,
    /// velocities and joint torques as efforts, stamped with the twin's time. `None` when the
    /// time does not fit ROS's `int32` seconds.
    pub fn joint_state(&self, s: &msg::JointState) -> Option<JointState> {
        Some(JointState {
            header: Header {
                stamp: Time::from_secs(s.sim_time)?,
                frame_id: String::new(),
            },
            name: self.names.clone(),
            position: s.q.to_vec(),
            velocity: s.qd.to_vec(),
            effort: s.torque.to_vec(),
        })
    }

    /// `tf2_msgs/TFMessage` of a twin state: every link frame of both arms and both TCPs,
    /// each in its parent link's frame (as the URDF's joints chain them), from the
    /// description's forward kinematics. `None` as for [`Converter::joint_state`].
    pub fn tf(&self, s: &msg::JointState) -> Option<TfMessage> {
        let stamp = Time::from_secs(s.sim_time)?;
        let mut transforms = Vec::with_capacity(2 * (ARM_JOINTS + 1));
        for arm in Arm::BOTH {
            let pose = self.robot.arm(arm).pose(&arm_q(&s.q, arm));
            let names = &self.frames[arm.index()];
            let world: Vec<Frame> = pose.joints.iter().chain([&pose.tcp]).copied().collect();
            let mut parent = (names.root.as_str(), Frame::identity());
            for (link, frame) in names.links.iter().zip(world) {
                transforms.push(TransformStamped {
                    header: Header {
                        stamp,
                        frame_id: parent.0.into(),
                    },
                    child_frame_id: link.clone(),
                    transform: relative(&parent.1, &frame),
                });
                parent = (link, frame);
            }
        }
        Some(TfMessage { transforms })
    }
}

/// The frame `child` (in the world) expressed in `parent` (in the world):
/// R = R_pᵀ·R_c, t = R_pᵀ·(t_c − t_p).
fn relative(parent: &Frame, child: &Frame) -> Transform {
    let rt = parent.rotation.transpose();
    let t = rt * (child.translation - parent.translation);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        rt * child.rotation,
    ));
    Transform {
        translation: Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        },
        rotation: Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        },
    }
}

/// The link names of `arm` in `model`: the parent of its first joint, the child of each of
/// its joints `<arm>_1`…`<arm>_4` and its `<arm>_tcp` link, which must chain in that order
/// (fixed joints between them would need frames the description's kinematics folds away).
fn arm_frames(model: &urdf_rs::Robot, arm: Arm) -> anyhow::Result<ArmFrames> {
    let joint = |k: usize| {
        let name = joint_name(arm.offset() + k);
        model
            .joints
            .iter()
            .find(|j| j.name == name)
            .with_context(|| format!("URDF has no joint `{name}`"))
    };
    let first = joint(0)?;
    let mut links: [String; ARM_JOINTS + 1] = Default::default();
    let mut parent = first.parent.link.clone();
    for (k, link) in links.iter_mut().take(ARM_JOINTS).enumerate() {
        let j = joint(k)?;
        ensure!(
            j.parent.link == parent,
            "joint `{}` hangs from `{}`, not from `{parent}`",
            j.name,
            j.parent.link
        );
        *link = j.child.link.clone();
        parent = link.clone();
    }
    let tcp = format!("{}_tcp", arm.name());
    ensure!(
        model
            .joints
            .iter()
            .any(|j| j.child.link == tcp && j.parent.link == parent),
        "URDF has no joint from `{parent}` to `{tcp}`"
    );
    links[ARM_JOINTS] = tcp;
    Ok(ArmFrames {
        root: first.parent.link.clone(),
        links,
    })
}

/// Passes states at most every `1/rate` s of the twin's time (all of them without a rate).
#[derive(Clone, Debug, Default)]
pub struct Decimator {
    period: Option<f64>,
    last: Option<f64>,
}

impl Decimator {
    /// A decimator to `rate` Hz (`None`: every state).
    pub fn new(rate: Option<f64>) -> Decimator {
        Decimator {
            period: rate.map(|r| 1.0 / r),
            last: None,
        }
    }

    /// Whether the state at twin time `t` is published. A time that goes back (a reset
    /// twin) starts the count again.
    pub fn admit(&mut self, t: f64) -> bool {
        let due = match (self.period, self.last) {
            (Some(period), Some(last)) if t >= last => t - last >= period - 1e-9,
            _ => true,
        };
        if due {
            self.last = Some(t);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_core::Message;
    use octotwin_core::msg::StateFlags;

    fn converter() -> Converter {
        Converter::new(Robot::reference(), Robot::reference_texts().0).unwrap()
    }

    fn state(q: [f64; JOINTS], t: f64) -> msg::JointState {
        msg::JointState {
            schema: msg::JointState::VERSION,
            step: 1,
            sim_time: t,
            q,
            qd: std::array::from_fn(|j| 0.1 * j as f64),
            current: [0.0; JOINTS],
            torque: std::array::from_fn(|j| -(j as f64)),
            flags: StateFlags::default(),
        }
    }

    #[test]
    fn joint_state_carries_names_positions_velocities_torques_and_time() {
        let q = [0.1, 0.2, -0.3, 0.15, -0.1, -0.2, 0.3, -0.15];
        let js = converter().joint_state(&state(q, 12.25)).unwrap();
        assert_eq!(
            js.name,
            [
                "left_1", "left_2", "left_3", "left_4", "right_1", "right_2", "right_3", "right_4"
            ]
        );
        assert_eq!(js.position, q);
        assert_eq!(js.velocity[7], 0.1 * 7.0);
        assert_eq!(js.effort[3], -3.0);
        assert_eq!(
            js.header.stamp,
            Time {
                sec: 12,
                nanosec: 250_000_000
            }
        );
        assert!(converter().joint_state(&state(q, 1e10)).is_none());
    }

    /// Composes the chain of `child` back to the root through the message's parents.
    fn world_of(tf: &TfMessage, child: &str) -> (nalgebra::Vector3<f64>, UnitQuaternion<f64>) {
        let mut t = nalgebra::Vector3::zeros();
        let mut r = UnitQuaternion::identity();
        let mut name = child.to_string();
        while let Some(ts) = tf.transforms.iter().find(|t| t.child_frame_id == name) {
            let (v, q) = (&ts.transform.translation, &ts.transform.rotation);
            let q = UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
            // parent ← child ∘ (child ← frame)
            t = nalgebra::Vector3::new(v.x, v.y, v.z) + q * t;
            r = q * r;
            name = ts.header.frame_id.clone();
        }
        assert_eq!(name, "world");
        (t, r)
    }

    #[test]
    fn tf_chains_from_world_to_each_tcp_as_the_kinematics_says() {
        let robot = Robot::reference();
        let q = [0.4, -0.5, 0.9, -0.3, -0.7, 0.2, -0.6, 1.1];
        let tf = converter().tf(&state(q, 3.0)).unwrap();
        assert_eq!(tf.transforms.len(), 10);
        assert_eq!(tf.transforms[0].header.frame_id, "world");
        assert_eq!(tf.transforms[0].child_frame_id, "left_link1");
        assert_eq!(tf.transforms[3].header.frame_id, "left_link3");
        assert_eq!(tf.transforms[4].child_frame_id, "left_tcp");
        assert_eq!(tf.transforms[9].child_frame_id, "right_tcp");
        for arm in Arm::BOTH {
            let pose = robot.arm(arm).pose(&arm_q(&q, arm));
            let (t, r) = world_of(&tf, &format!("{}_tcp", arm.name()));
            assert!((t - pose.tcp.translation).norm() < 1e-12, "{t} {arm:?}");
            let dr = r.to_rotation_matrix().matrix() - pose.tcp.rotation;
            assert!(dr.abs().max() < 1e-12, "{arm:?} rotation off by {dr}");
            for ts in &tf.transforms {
                let q = &ts.transform.rotation;
                let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
                assert!((norm - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_description_without_the_arm_joints_is_refused() {
        let urdf = Robot::reference_texts()
            .0
            .replace("\"left_3\"", "\"left_x\"");
        let err = Converter::new(Robot::reference(), &urdf).unwrap_err();
        assert!(format!("{err:#}").contains("no joint `left_3`"), "{err:#}");
    }

    #[test]
    fn decimation_follows_the_twins_time() {
        let mut d = Decimator::new(Some(100.0));
        let admitted: Vec<u32> = (0..50).filter(|k| d.admit(f64::from(*k) * 0.001)).collect();
        assert_eq!(admitted, [0, 10, 20, 30, 40]);
        assert!(d.admit(0.0), "a reset starts again");
        let mut all = Decimator::new(None);
        assert!((0..5).all(|k| all.admit(f64::from(k) * 0.001)));
    }
}

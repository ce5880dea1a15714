//! The topic pair of ros2_control's `joint_state_topic_hardware_interface/JointStateTopicSystem`:
//! the bridge publishes every twin state as a `sensor_msgs/JointState` on `robot_joint_states`
//! (its state interfaces) and takes position commands, `sensor_msgs/JointState` again, on
//! `robot_joint_commands` (its command interfaces). Each command becomes a
//! [`StreamSetpoint`] for the controller, which servoes to it with the limit monitor on and
//! ends the streaming run with a protective stop when the commands stop.
//!
//! [`CommandStream`] is the conversion, without I/O: the named joints' positions over the
//! last target (at the stream's start, where the robot is), every position checked; the first
//! command after a stream ended opens a new streaming run.

use octotwin_core::client::fresh_run_id;
use octotwin_core::msg::StreamSetpoint;
use octotwin_core::robot::joint_name;
use octotwin_core::{JointVec, Message, Robot};
use zenoh::Session;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;

use crate::msgs::{JointState, RosMessage};
use crate::rmw::{DEFAULT_QOS, NodeId, Qos, TopicInfo, qualify};

/// The state topic, relative to the node's namespace.
pub const STATES_TOPIC: &str = "robot_joint_states";

/// The command topic, relative to the node's namespace.
pub const COMMANDS_TOPIC: &str = "robot_joint_commands";

/// Commands of one streaming run at a time, as setpoints for the controller.
#[derive(Clone, Debug, Default)]
pub struct CommandStream {
    /// The open run: its id, the last setpoint's number and target.
    run: Option<(u64, u64, JointVec)>,
    /// The id of the last run opened (a new one is always later).
    last_id: u64,
}

impl CommandStream {
    /// The streaming run open, if any.
    pub fn run_id(&self) -> Option<u64> {
        self.run.map(|(id, ..)| id)
    }

    /// The run `run_id` ended (its record came): the next command opens a new one.
    pub fn ended(&mut self, run_id: u64) {
        if self.run_id() == Some(run_id) {
            self.run = None;
        }
    }

    /// The setpoint of a command, with the robot at `q_now`, or why it is refused (changing
    /// nothing): unknown or repeated joint names, positions not one per name, non-finite, or
    /// outside a joint's range. Joints the command does not name keep their last target.
    pub fn setpoint(
        &mut self,
        cmd: &JointState,
        q_now: &JointVec,
        robot: &Robot,
    ) -> Result<StreamSetpoint, String> {
        let joints = crate::trajectory::joint_indices(&cmd.name)?;
        if cmd.position.len() != joints.len() {
            return Err(format!(
                "{} positions for {} joint names",
                cmd.position.len(),
                joints.len()
            ));
        }
        let new_id = fresh_run_id().max(self.last_id + 1);
        let (run_id, seq, mut q) = self.run.unwrap_or((new_id, 0, *q_now));
        for (&j, &p) in joints.iter().zip(&cmd.position) {
            let (l, name) = (&robot.limits[j], joint_name(j));
            if !p.is_finite() {
                return Err(format!("non-finite position {p} of joint {name}"));
            }
            if !(l.lower..=l.upper).contains(&p) {
                return Err(format!(
                    "position {p:.4} rad of joint {name} is outside [{:.4}, {:.4}]",
                    l.lower, l.upper
                ));
            }
            q[j] = p;
        }
        self.run = Some((run_id, seq + 1, q));
        self.last_id = run_id;
        Ok(StreamSetpoint {
            schema: StreamSetpoint::VERSION,
            run_id,
            seq: seq + 1,
            q,
            end: false,
        })
    }
}

/// The subscription to `robot_joint_commands` (entity `eid` of `node`, depth 1 as the
/// hardware interface's publisher) with its token: `queue` gets each payload with
/// rmw_zenoh's attachment, or why its sample is refused.
pub fn subscribe_commands(
    session: &Session,
    node: &NodeId,
    eid: u64,
    queue: impl Fn(Result<Vec<u8>, String>) + Send + Sync + 'static,
) -> anyhow::Result<(Subscriber<()>, LivelinessToken)> {
    let topic = TopicInfo::of::<JointState>(
        &qualify(&node.namespace, COMMANDS_TOPIC),
        Qos {
            depth: 1,
            ..DEFAULT_QOS
        },
    );
    crate::entity::subscribe_ros(session, node, eid, topic, queue)
}

/// The state topic's description for `node` (depth 10, as `joint_states`).
pub fn states_topic(node: &NodeId) -> TopicInfo {
    TopicInfo::of::<JointState>(
        &qualify(&node.namespace, STATES_TOPIC),
        Qos {
            depth: 10,
            ..DEFAULT_QOS
        },
    )
}

/// Decodes a command's payload.
pub fn decode_command(bytes: &[u8]) -> Result<JointState, String> {
    JointState::from_cdr(bytes).map_err(|e| format!("malformed CDR: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_core::JOINTS;

    fn command(names: &[&str], position: &[f64]) -> JointState {
        JointState {
            name: names.iter().map(|n| n.to_string()).collect(),
            position: position.to_vec(),
            ..JointState::default()
        }
    }

    #[test]
    fn commands_fill_the_named_joints_over_the_last_target() {
        let robot = Robot::reference();
        let q_now = [0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4];
        let mut s = CommandStream::default();
        let first = s
            .setpoint(&command(&["left_2"], &[0.25]), &q_now, &robot)
            .unwrap();
        assert_eq!(first.seq, 1);
        assert_eq!(first.q, [0.1, 0.25, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4]);
        // The robot's angle no longer matters within the run: the last target does.
        let next = s
            .setpoint(
                &command(&["right_4", "left_1"], &[-0.5, 0.0]),
                &[0.0; JOINTS],
                &robot,
            )
            .unwrap();
        assert_eq!((next.run_id, next.seq), (first.run_id, 2));
        assert_eq!(next.q, [0.0, 0.25, 0.3, 0.4, -0.1, -0.2, -0.3, -0.5]);
        s.ended(first.run_id);
        let again = s
            .setpoint(&command(&["left_1"], &[0.0]), &[0.0; JOINTS], &robot)
            .unwrap();
        assert_ne!(again.run_id, first.run_id);
        assert_eq!(again.seq, 1);
    }

    #[test]
    fn bad_commands_are_refused_with_their_reason_and_change_nothing() {
        let robot = Robot::reference();
        let mut s = CommandStream::default();
        let q = [0.0; JOINTS];
        for (cmd, why) in [
            (command(&["left_9"], &[0.0]), "unknown joint `left_9`"),
            (command(&["left_1", "left_1"], &[0.0, 0.0]), "named twice"),
            (command(&["left_1"], &[]), "0 positions for 1"),
            (command(&["left_1"], &[f64::NAN]), "non-finite"),
            (command(&["right_2"], &[2.0]), "joint right_2 is outside"),
        ] {
            let err = s.setpoint(&cmd, &q, &robot).unwrap_err();
            assert!(err.contains(why), "{err} lacks {why}");
            assert_eq!(s.run_id(), None);
        }
    }
}

//! `control_msgs/action/FollowJointTrajectory` as rmw_zenoh carries it: an action is three
//! services (`send_goal`, `get_result`, `cancel_goal`) and two topics (`feedback`, `status`)
//! under `<action>/_action/`. This module holds their request, response and message types
//! (Jazzy layouts) and the ROS codes of a result; no I/O.
//!
//! Type hashes: those of `action_msgs` are Jazzy's; those of `control_msgs` were computed from
//! the Jazzy definitions by REP 2016's rules and are not yet confirmed on a Jazzy host.

use serde::{Deserialize, Serialize};

use crate::cdr::{CdrError, Reader, Writer};
use crate::msgs::{Cdr, Duration, Header, JointTrajectory, JointTrajectoryPoint, RosMessage, Time};

/// A goal's id (`unique_identifier_msgs/UUID`: `uint8[16]`, no count on the wire).
pub type GoalId = [u8; 16];

fn write_id(w: &mut Writer, id: &GoalId) {
    w.bytes(id);
}

fn read_id(r: &mut Reader) -> Result<GoalId, CdrError> {
    r.fixed::<16>("goal_id")
}

/// A service type: its name (`pkg/srv/Name` or `pkg/action/Name_SendGoal`, …) and hash.
pub struct ServiceType {
    /// The type name, as in a token once made a DDS name.
    pub name: &'static str,
    /// Its RIHS01 hash.
    pub hash: &'static str,
}

/// `…/FollowJointTrajectory_SendGoal`.
pub const SEND_GOAL: ServiceType = ServiceType {
    name: "control_msgs/action/FollowJointTrajectory_SendGoal",
    hash: "RIHS01_b13789dddc325a7a962825c45e28c77d37237ec129dd0c34dc5994562938c57f",
};

/// `…/FollowJointTrajectory_GetResult`.
pub const GET_RESULT: ServiceType = ServiceType {
    name: "control_msgs/action/FollowJointTrajectory_GetResult",
    hash: "RIHS01_e3ceb38e3e1867c8dc0f46014df26e90eb93422f27e9e97f936e07f94be4bc8b",
};

/// `action_msgs/srv/CancelGoal`.
pub const CANCEL_GOAL: ServiceType = ServiceType {
    name: "action_msgs/srv/CancelGoal",
    hash: "RIHS01_573d8b0a534451d7bc2ac8c5ffde8ac14b8593b7001175d0cd6516dcbeb8689a",
};

/// Goal states (`action_msgs/GoalStatus`).
pub mod status {
    /// Unknown goal.
    pub const UNKNOWN: i8 = 0;
    /// Accepted, not started.
    pub const ACCEPTED: i8 = 1;
    /// Running.
    pub const EXECUTING: i8 = 2;
    /// A cancel was accepted; the goal is being stopped.
    pub const CANCELING: i8 = 3;
    /// Ended as asked.
    pub const SUCCEEDED: i8 = 4;
    /// Ended by a cancel.
    pub const CANCELED: i8 = 5;
    /// Ended otherwise.
    pub const ABORTED: i8 = 6;
}

/// `FollowJointTrajectory` result codes.
pub mod error_code {
    /// The trajectory was followed.
    pub const SUCCESSFUL: i32 = 0;
    /// The goal cannot be run (the reason in `error_string`).
    pub const INVALID_GOAL: i32 = -1;
    /// The goal names joints the robot does not have.
    pub const INVALID_JOINTS: i32 = -2;
    /// The run was stopped on the way (a trip or a protective stop).
    pub const PATH_TOLERANCE_VIOLATED: i32 = -4;
}

/// `CancelGoal` return code: the goals listed are canceling.
pub const CANCEL_NONE: i8 = 0;

/// `CancelGoal` return code: the server refuses to cancel.
pub const CANCEL_REJECTED: i8 = 1;

/// `CancelGoal` return code: no such goal.
pub const CANCEL_UNKNOWN_GOAL: i8 = 2;

/// `CancelGoal` return code: the goal has already ended.
pub const CANCEL_TERMINATED: i8 = 3;

/// `control_msgs/JointTolerance`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTolerance {
    /// Joint.
    pub name: String,
    /// Position tolerance, rad.
    pub position: f64,
    /// Velocity tolerance, rad/s.
    pub velocity: f64,
    /// Acceleration tolerance, rad/s².
    pub acceleration: f64,
}

impl Cdr for JointTolerance {
    fn write(&self, w: &mut Writer) {
        w.string(&self.name);
        for v in [self.position, self.velocity, self.acceleration] {
            w.f64(v);
        }
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(JointTolerance {
            name: r.string("name")?,
            position: r.f64("position")?,
            velocity: r.f64("velocity")?,
            acceleration: r.f64("acceleration")?,
        })
    }
}

/// `control_msgs/JointComponentTolerance`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointComponentTolerance {
    /// Joint.
    pub joint_name: String,
    /// Which component (X_AXIS = 1, …).
    pub component: u16,
    /// Position tolerance.
    pub position: f64,
    /// Velocity tolerance.
    pub velocity: f64,
    /// Acceleration tolerance.
    pub acceleration: f64,
}

impl Cdr for JointComponentTolerance {
    fn write(&self, w: &mut Writer) {
        w.string(&self.joint_name);
        w.u16(self.component);
        for v in [self.position, self.velocity, self.acceleration] {
            w.f64(v);
        }
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(JointComponentTolerance {
            joint_name: r.string("joint_name")?,
            component: r.u16("component")?,
            position: r.f64("position")?,
            velocity: r.f64("velocity")?,
            acceleration: r.f64("acceleration")?,
        })
    }
}

fn write_seq<T: Cdr>(w: &mut Writer, v: &[T]) {
    w.count(v.len());
    for x in v {
        x.write(w);
    }
}

fn read_seq<T: Cdr>(r: &mut Reader, field: &'static str, min: usize) -> Result<Vec<T>, CdrError> {
    let n = r.count(field, min)?;
    (0..n).map(|_| T::read(r)).collect()
}

/// `trajectory_msgs/MultiDOFJointTrajectory` without points: the bridge moves joints only, so
/// a goal's multi-DOF part must be empty (a point is refused as malformed).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EmptyMultiDof {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names (points must be empty).
    pub joint_names: Vec<String>,
}

impl Cdr for EmptyMultiDof {
    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.string_seq(&self.joint_names);
        w.count(0);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        let header = Header::read(r)?;
        let joint_names = r.string_seq("multi_dof_trajectory.joint_names")?;
        match r.count("multi_dof_trajectory.points", 1)? {
            0 => Ok(EmptyMultiDof {
                header,
                joint_names,
            }),
            _ => Err(CdrError::Unsupported("a multi-DOF trajectory point")),
        }
    }
}

/// `control_msgs/action/FollowJointTrajectory` goal.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FjtGoal {
    /// The trajectory.
    pub trajectory: JointTrajectory,
    /// Must be empty.
    pub multi_dof_trajectory: EmptyMultiDof,
    /// Path tolerances (not used: the limit monitor guards the run).
    pub path_tolerance: Vec<JointTolerance>,
    /// Component path tolerances (not used).
    pub component_path_tolerance: Vec<JointComponentTolerance>,
    /// Goal tolerances (not used).
    pub goal_tolerance: Vec<JointTolerance>,
    /// Component goal tolerances (not used).
    pub component_goal_tolerance: Vec<JointComponentTolerance>,
    /// Goal time tolerance (not used).
    pub goal_time_tolerance: Duration,
}

impl Cdr for FjtGoal {
    fn write(&self, w: &mut Writer) {
        self.trajectory.write(w);
        self.multi_dof_trajectory.write(w);
        write_seq(w, &self.path_tolerance);
        write_seq(w, &self.component_path_tolerance);
        write_seq(w, &self.goal_tolerance);
        write_seq(w, &self.component_goal_tolerance);
        self.goal_time_tolerance.write(w);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(FjtGoal {
            trajectory: JointTrajectory::read(r)?,
            multi_dof_trajectory: EmptyMultiDof::read(r)?,
            path_tolerance: read_seq(r, "path_tolerance", 29)?,
            component_path_tolerance: read_seq(r, "component_path_tolerance", 31)?,
            goal_tolerance: read_seq(r, "goal_tolerance", 29)?,
            component_goal_tolerance: read_seq(r, "component_goal_tolerance", 31)?,
            goal_time_tolerance: Duration::read(r)?,
        })
    }
}

/// `FollowJointTrajectory_SendGoal_Request`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SendGoalRequest {
    /// The goal's id, chosen by the client.
    pub goal_id: GoalId,
    /// The goal.
    pub goal: FjtGoal,
}

impl Cdr for SendGoalRequest {
    fn write(&self, w: &mut Writer) {
        write_id(w, &self.goal_id);
        self.goal.write(w);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(SendGoalRequest {
            goal_id: read_id(r)?,
            goal: FjtGoal::read(r)?,
        })
    }
}

/// `FollowJointTrajectory_SendGoal_Response`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SendGoalResponse {
    /// Whether the goal was accepted.
    pub accepted: bool,
    /// When.
    pub stamp: Time,
}

impl Cdr for SendGoalResponse {
    fn write(&self, w: &mut Writer) {
        w.bytes(&[u8::from(self.accepted)]);
        self.stamp.write(w);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(SendGoalResponse {
            accepted: r.fixed::<1>("accepted")?[0] != 0,
            stamp: Time::read(r)?,
        })
    }
}

/// `FollowJointTrajectory_GetResult_Request` (and the goal-id-only requests).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalIdRequest {
    /// The goal.
    pub goal_id: GoalId,
}

impl Cdr for GoalIdRequest {
    fn write(&self, w: &mut Writer) {
        write_id(w, &self.goal_id);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(GoalIdRequest {
            goal_id: read_id(r)?,
        })
    }
}

/// `FollowJointTrajectory_Result`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FjtResult {
    /// One of [`error_code`].
    pub error_code: i32,
    /// Why, when not successful.
    pub error_string: String,
}

/// `FollowJointTrajectory_GetResult_Response`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetResultResponse {
    /// One of [`status`].
    pub status: i8,
    /// The result.
    pub result: FjtResult,
}

impl Cdr for GetResultResponse {
    fn write(&self, w: &mut Writer) {
        w.bytes(&self.status.to_le_bytes());
        w.i32(self.result.error_code);
        w.string(&self.result.error_string);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(GetResultResponse {
            status: i8::from_le_bytes(r.fixed::<1>("status")?),
            result: FjtResult {
                error_code: r.i32("error_code")?,
                error_string: r.string("error_string")?,
            },
        })
    }
}

/// `action_msgs/GoalInfo`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalInfo {
    /// The goal.
    pub goal_id: GoalId,
    /// When it was accepted.
    pub stamp: Time,
}

impl Cdr for GoalInfo {
    fn write(&self, w: &mut Writer) {
        write_id(w, &self.goal_id);
        self.stamp.write(w);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(GoalInfo {
            goal_id: read_id(r)?,
            stamp: Time::read(r)?,
        })
    }
}

/// `action_msgs/srv/CancelGoal` response (the request is one [`GoalInfo`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CancelGoalResponse {
    /// [`CANCEL_REJECTED`], or 0 when goals are canceling.
    pub return_code: i8,
    /// The goals canceling.
    pub goals_canceling: Vec<GoalInfo>,
}

impl Cdr for CancelGoalResponse {
    fn write(&self, w: &mut Writer) {
        w.bytes(&self.return_code.to_le_bytes());
        write_seq(w, &self.goals_canceling);
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        Ok(CancelGoalResponse {
            return_code: i8::from_le_bytes(r.fixed::<1>("return_code")?),
            goals_canceling: read_seq(r, "goals_canceling", 24)?,
        })
    }
}

/// `action_msgs/GoalStatus`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatus {
    /// The goal.
    pub goal_info: GoalInfo,
    /// One of [`status`].
    pub status: i8,
}

/// `action_msgs/msg/GoalStatusArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GoalStatusArray {
    /// Every goal the server knows.
    pub status_list: Vec<GoalStatus>,
}

impl Cdr for GoalStatusArray {
    fn write(&self, w: &mut Writer) {
        w.count(self.status_list.len());
        for s in &self.status_list {
            s.goal_info.write(w);
            w.bytes(&s.status.to_le_bytes());
        }
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        let n = r.count("status_list", 25)?;
        let status_list = (0..n)
            .map(|_| {
                Ok(GoalStatus {
                    goal_info: GoalInfo::read(r)?,
                    status: i8::from_le_bytes(r.fixed::<1>("status")?),
                })
            })
            .collect::<Result<_, CdrError>>()?;
        Ok(GoalStatusArray { status_list })
    }
}

impl RosMessage for GoalStatusArray {
    const TYPE_NAME: &'static str = "action_msgs/msg/GoalStatusArray";
    const TYPE_HASH: &'static str =
        "RIHS01_6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e";
}

/// `FollowJointTrajectory_FeedbackMessage`: the goal and, for its joints, the state's actual
/// point, the controller's desired point of the same control period and their error
/// (desired − actual, as joint_trajectory_controller reports it). The multi-DOF fields are
/// empty.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FeedbackMessage {
    /// The goal.
    pub goal_id: GoalId,
    /// Stamp of the state.
    pub header: Header,
    /// The goal's joints.
    pub joint_names: Vec<String>,
    /// Setpoint positions, velocities and accelerations of those joints; `time_from_start`
    /// the run's time.
    pub desired: JointTrajectoryPoint,
    /// Positions and velocities of those joints.
    pub actual: JointTrajectoryPoint,
    /// Desired − actual positions and velocities.
    pub error: JointTrajectoryPoint,
}

impl Cdr for FeedbackMessage {
    fn write(&self, w: &mut Writer) {
        write_id(w, &self.goal_id);
        self.header.write(w);
        w.string_seq(&self.joint_names);
        self.desired.write(w);
        self.actual.write(w);
        self.error.write(w);
        w.count(0); // multi_dof_joint_names
        for _ in 0..3 {
            // multi_dof desired, actual, error: no transforms, velocities, accelerations
            (0..3).for_each(|_| w.count(0));
            Duration::default().write(w);
        }
    }
    fn read(r: &mut Reader) -> Result<Self, CdrError> {
        let goal_id = read_id(r)?;
        let header = Header::read(r)?;
        let joint_names = r.string_seq("joint_names")?;
        let desired = JointTrajectoryPoint::read(r)?;
        let actual = JointTrajectoryPoint::read(r)?;
        let error = JointTrajectoryPoint::read(r)?;
        r.string_seq("multi_dof_joint_names")?;
        for _ in 0..3 {
            for field in ["transforms", "velocities", "accelerations"] {
                if r.count(field, 1)? != 0 {
                    return Err(CdrError::Unsupported("a multi-DOF feedback point"));
                }
            }
            Duration::read(r)?;
        }
        Ok(FeedbackMessage {
            goal_id,
            header,
            joint_names,
            desired,
            actual,
            error,
        })
    }
}

impl RosMessage for FeedbackMessage {
    const TYPE_NAME: &'static str = "control_msgs/action/FollowJointTrajectory_FeedbackMessage";
    const TYPE_HASH: &'static str =
        "RIHS01_80398fcb9674a79081a9906e2ccf0c804dd7cb15e22e362e606ee87186beab71";
}

/// Decodes a whole request or response payload.
pub fn from_cdr<T: Cdr>(bytes: &[u8]) -> Result<T, CdrError> {
    let mut r = Reader::new(bytes)?;
    let v = T::read(&mut r)?;
    r.finish()?;
    Ok(v)
}

/// Encodes a whole request or response payload.
pub fn to_cdr<T: Cdr>(v: &T) -> Vec<u8> {
    let mut w = Writer::default();
    v.write(&mut w);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::JointTrajectoryPoint;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn send_goal_request_matches_the_golden_bytes() {
        // uuid 00..0f, the 2-joint 1-point trajectory, empty multi-DOF and tolerances:
        // rosbags 0.11.9 and a hand encoder agreed on these 160 bytes.
        let golden = hex(
            "00010000000102030405060708090a0b0c0d0e0f0000000000000000010000000000000002000000070000006c6566745f310000070000006c6566745f320000010000000200000000000000000000000000e03f000000000000d0bf0000000000000000000000000200000000000000000000000000000001000000000000000000000000000000000000000000000000000000000000000000000000000000",
        );
        let request = SendGoalRequest {
            goal_id: std::array::from_fn(|i| i as u8),
            goal: FjtGoal {
                trajectory: JointTrajectory {
                    joint_names: vec!["left_1".into(), "left_2".into()],
                    points: vec![JointTrajectoryPoint {
                        positions: vec![0.5, -0.25],
                        time_from_start: Duration { sec: 2, nanosec: 0 },
                        ..JointTrajectoryPoint::default()
                    }],
                    ..JointTrajectory::default()
                },
                ..FjtGoal::default()
            },
        };
        assert_eq!(golden.len(), 160);
        assert_eq!(to_cdr(&request), golden);
        assert_eq!(from_cdr::<SendGoalRequest>(&golden).unwrap(), request);
    }

    #[test]
    fn responses_and_feedback_decode_back() {
        let r = GetResultResponse {
            status: status::ABORTED,
            result: FjtResult {
                error_code: error_code::INVALID_JOINTS,
                error_string: "unknown joint".into(),
            },
        };
        assert_eq!(from_cdr::<GetResultResponse>(&to_cdr(&r)).unwrap(), r);
        let s = GoalStatusArray {
            status_list: vec![GoalStatus {
                goal_info: GoalInfo {
                    goal_id: [3; 16],
                    stamp: Time { sec: 1, nanosec: 2 },
                },
                status: status::EXECUTING,
            }],
        };
        assert_eq!(GoalStatusArray::from_cdr(&s.to_cdr()).unwrap(), s);
        let f = FeedbackMessage {
            goal_id: [9; 16],
            joint_names: vec!["left_1".into()],
            desired: JointTrajectoryPoint {
                positions: vec![0.52],
                velocities: vec![0.12],
                accelerations: vec![1.5],
                time_from_start: Duration { sec: 1, nanosec: 5 },
                ..JointTrajectoryPoint::default()
            },
            actual: JointTrajectoryPoint {
                positions: vec![0.5],
                velocities: vec![0.1],
                ..JointTrajectoryPoint::default()
            },
            error: JointTrajectoryPoint {
                positions: vec![0.02],
                velocities: vec![0.02],
                time_from_start: Duration { sec: 1, nanosec: 5 },
                ..JointTrajectoryPoint::default()
            },
            ..FeedbackMessage::default()
        };
        assert_eq!(FeedbackMessage::from_cdr(&f.to_cdr()).unwrap(), f);
        let c = CancelGoalResponse {
            return_code: CANCEL_REJECTED,
            goals_canceling: vec![],
        };
        assert_eq!(from_cdr::<CancelGoalResponse>(&to_cdr(&c)).unwrap(), c);
    }
}

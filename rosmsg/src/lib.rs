//! ROS 2 messages for every part of octotwin that speaks ROS without a ROS installation:
//! the ROS 2 bridge, the viewer's MCAP recorder, identification from a robot's bag and the
//! shadow twin's replay of one.
//!
//! - [`cdr`]: plain CDR (XCDR1, little endian, 4-byte encapsulation header), by hand
//!   (a CDR crate with serde would save the explicit field order of [`msgs`] but not its
//!   layouts' tests, and hand-written readers bound every sequence by what the payload can
//!   hold before allocating); bad bytes are an error, never a panic;
//! - [`msgs`]: the Jazzy message types, with their RIHS01 type hashes and, for the recorded
//!   ones, their `.msg` definitions, tested against golden bytes (and, in the bridge's tests,
//!   against Python `rosbags`);
//! - [`convert`]: twin states → `sensor_msgs/JointState` and `tf2_msgs/TFMessage`;
//! - [`bag`]: MCAP files of the ROS 2 profile, written and read with Foxglove's `mcap`.

#![warn(missing_docs)]

pub mod bag;
pub mod cdr;
pub mod convert;
pub mod msgs;

/// The topics of a recorded cell (absolute: the ROS 2 bridge's in its default namespace).
pub mod topics {
    /// `sensor_msgs/JointState`: the twin's measured joints.
    pub const JOINT_STATES: &str = "/joint_states";
    /// `tf2_msgs/TFMessage`: the link frames and TCPs.
    pub const TF: &str = "/tf";
    /// `std_msgs/String`: the URDF.
    pub const ROBOT_DESCRIPTION: &str = "/robot_description";
    /// `std_msgs/String`: each shadow alarm as its octotwin JSON.
    pub const ALARMS: &str = "/octotwin/alarms";
    /// `sensor_msgs/JointState`: the controller's setpoints (efforts: commanded torques).
    pub const SETPOINT: &str = "/octotwin/setpoint";
    /// JSON `Plan`: the plan being executed.
    pub const ACTIVE_PLAN: &str = "/octotwin/active_plan";
    /// JSON `RunRecord`: each finished run.
    pub const RUN_RECORD: &str = "/octotwin/run_record";
    /// JSON `OptimizerStatus`: each optimiser iteration.
    pub const OPTIMIZER_STATUS: &str = "/octotwin/optimizer_status";
}

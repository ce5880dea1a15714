//! octotwin on ROS 2: a bridge that puts a cell on the network of ROS 2's Zenoh middleware
//! (rmw_zenoh), so a stock ROS 2 host sees the twin as a node with its topics.
//!
//! The protocol is written here, on the workspace's own `zenoh`, with no ROS-specific
//! dependency:
//! - [`cdr`]: plain CDR (XCDR1, little endian, 4-byte encapsulation header), about 250 lines
//!   by hand. A CDR crate with serde (`cdr-encoding`, `cdr`) would save the explicit field
//!   order of [`msgs`] but not its layouts' tests, and hand-written readers bound every
//!   sequence by what the payload can hold before allocating;
//! - [`msgs`]: the Jazzy message types the bridge sends and receives, with their RIHS01 type
//!   hashes, tested against golden bytes and against Python `rosbags`;
//! - [`rmw`]: key expressions, liveliness tokens (with their parser), QoS strings, the
//!   33-byte attachment and rmw_zenoh's GID rule (XXH3-128 of the token, by `xxhash-rust`,
//!   which the workspace already builds for rerun);
//! - [`entity`]: a ROS 2 publisher or subscription on Zenoh with its token and the
//!   attachment of every sample;
//! - [`bridge`]: twin states → `sensor_msgs/JointState` and `tf2_msgs/TFMessage`;
//! - [`trajectory`]: `trajectory_msgs/JointTrajectory` → an octotwin plan;
//! - [`action`], [`action_server`]: `control_msgs/action/FollowJointTrajectory` — its
//!   services' and topics' types, and the server on Zenoh;
//! - [`stream`]: ros2_control's topic hardware pair — every state on `robot_joint_states`,
//!   position commands from `robot_joint_commands` streamed to the controller;
//! - `states`: the twin's states on `joint_states`, `tf` and `robot_joint_states`, published
//!   from the Zenoh callbacks that receive them;
//! - [`node`]: the Zenoh node publishing them, `robot_description` for late joiners, and the
//!   trajectory subscription that submits plans to the controller.
//!
//! ZettaScale's `hiroz` (a pure-Rust ROS 2 on Zenoh) was not taken: it brings a
//! multi-threaded tokio runtime, zenoh-ext with zenoh's unstable features (which would change
//! the zenoh every binary of the workspace is built with) and message crates generated at
//! build time, and it has no `control_msgs` (FollowJointTrajectory) anyway; what the bridge
//! needs of it is the few hundred lines here.

pub mod action;
pub mod action_server;
pub mod entity;
pub mod node;
pub mod rmw;
mod states;
pub mod stream;
pub mod trajectory;

// The message types, their CDR and the conversion of twin states live in `octotwin-rosmsg` (the viewer's MCAP recorder,
// identification and the shadow replay use them too); re-exported under their old paths.
pub use octotwin_rosmsg::{cdr, convert as bridge, msgs};

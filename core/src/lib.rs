//! octotwin shared library: wire messages and their codec, the key space, the robot
//! description, kinematics, trajectories and tasks, the Zenoh session setup and the cell
//! client shared by every component and the launcher.
//!
//! Each component (twin, controller, optimizer, viewer, identification) is its own crate and
//! binary talking over the Zenoh key space defined in [`keys`]; the launcher `octotwin` is
//! the workspace's root package.

#![warn(missing_docs)]

pub mod cartesian;
pub mod client;
pub mod codec;
pub mod dynamics;
pub mod excitation;
pub mod histogram;
pub mod journal;
pub mod keys;
pub mod kinematics;
pub mod motion;
pub mod msg;
pub mod process;
pub mod realtime;
pub mod regressor;
pub mod robot;
pub mod samples;
pub mod session;
pub mod statics;
pub mod tasks;
pub mod trajectory;
pub mod tuning;

pub use codec::{DecodeError, Message, RejectCounter};

/// Control period of the cell, s (1 kHz): the default of every component.
pub const CONTROL_PERIOD: f64 = 1e-3;
pub use keys::{Component, Keys};
pub use robot::{ARM_JOINTS, Arm, JOINTS, JointVec, Robot};

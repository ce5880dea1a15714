//! octotwin shared library: wire messages and their codec, the key space, the robot
//! description, kinematics, dynamics, trajectories and tasks, the Zenoh session setup and
//! the cell client shared by every component and the launcher.
//!
//! Each component (twin, controller, optimizer, viewer, identification, the ROS 2 bridge) is
//! its own crate and binary talking over the Zenoh key space defined in [`keys`]; the
//! launcher `octotwin` is the workspace's root package.
//!
//! # What a client of a cell needs
//!
//! A program that drives a cell from Rust opens a session with [`ZenohArgs`] (the cell name
//! and endpoints), derives the cell's keys with [`Keys`], builds a plan for a task with
//! [`tasks::build`] on the [`Robot`] description (or reads one with
//! [`client::read_plan`]), and runs it through [`CellClient::run`], which returns the run's
//! [`RunRecord`] or the controller's refusal (its [`PlanReply`]'s reason). The twin's
//! [`JointState`]s come on [`Keys::twin_state`]; every message decodes and validates through
//! [`Message`]. These
//! names are re-exported here; the rest lives in its module.

#![warn(missing_docs)]

pub mod batch;
pub mod bench;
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
pub mod plan_check;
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

pub use client::CellClient;
pub use codec::{DecodeError, Message, RejectCounter};
pub use keys::{Component, Keys};
pub use msg::{JointState, Plan, PlanReply, RunRecord};
pub use robot::{ARM_JOINTS, Arm, JOINTS, JointVec, Robot};
pub use session::ZenohArgs;

/// Control period of the cell, s (1 kHz): the default of every component.
pub const CONTROL_PERIOD: f64 = 1e-3;

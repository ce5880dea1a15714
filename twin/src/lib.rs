//! octotwin plant twin: the dual-arm robot's coupled rigid-body dynamics
//! ([`octotwin_core::dynamics`], shared with the controller, the bound and identification),
//! DC motors behind current-mode drives with friction and brakes ([`plant`]), sensors and
//! the safety state machine ([`sim`]), and the Zenoh node that steps it in lockstep or in
//! real time ([`node`]), by the rules of its clock, which are free of I/O ([`clock`]). [`model`] exposes the dynamics as a JSON-lines filter; [`perturb`] makes the
//! simulated plant differ from its description and [`fault`] injects faults into it.
//! [`shadow`] follows a live robot with the same model and flags divergence (on Zenoh, or
//! on a recorded MCAP bag). [`bench`] times the physics and [`mujoco`] builds MuJoCo's model
//! of the same robot to compare.

#![warn(missing_docs)]

pub mod bench;
pub mod clock;
pub mod fault;
pub mod model;
pub mod mujoco;
pub mod node;
pub mod perturb;
pub mod plant;
pub mod shadow;
pub mod sim;

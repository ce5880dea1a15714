//! octotwin optimiser: run after run, it shortens a path's transition and segment times
//! from the observed motor currents and velocities until the path runs as fast as the
//! current and velocity limits allow, without knowing the robot's parameters.
//!
//! - [`methods`]: the update rules — the paper's (2.13)–(2.16), a square-root rule that
//!   respects q̈ ∝ 1/T², and a model fit of D = α·q̈ + β (2.9) solved for the times (2.12b);
//! - [`tuner`]: the search with its safety rules and stopping rule, and a Nelder–Mead
//!   black-box baseline;
//! - [`journal`]: the JSON-lines log that makes `--resume` exact;
//! - [`node`]: the loop; [`runner`]: where its plans run — a distributed cell over Zenoh, or
//!   cells embedded in this process ([`embedded`]: the twin's simulation and the controller's
//!   lifecycle called directly), on one plant or on K perturbed plants (robust plans);
//! - [`workers`]: evaluations spread over the `octotwin-optimizer worker`s of the cell;
//! - [`compare`]: every method on every task, one table;
//! - [`retime`]: the time-optimal (TOPP-RA) timing of a path, run and corrected from the
//!   measured currents.
//!
//! Usable limits: plans aim at (1 − margin) of the rated current and velocity limits
//! (`--margin`, default 5 %), because a plan aimed exactly at a limit overshoots it on half
//! of the runs through tracking error and measurement noise, and a run over a limit is never
//! accepted.

#![warn(missing_docs)]

pub mod bench;
pub mod compare;
pub mod embedded;
pub mod journal;
pub mod methods;
pub mod node;
pub mod retime;
pub mod runner;
pub mod tuner;
pub mod workers;

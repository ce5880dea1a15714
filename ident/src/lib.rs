//! octotwin dynamic identification: from the samples of excitation runs to a robot
//! description whose inertial, rotor and friction parameters match the plant.
//!
//! [`filter`] smooths and differentiates the measured signals, [`drive`] recovers the current
//! that acted from the setpoints and the measured current, [`wls`] solves the weighted
//! least-squares problem with faer, [`identify`] builds the base-parameter regressor rows
//! from the runs (the regressor itself is `octotwin_core::regressor`), reports and writes the
//! description; [`bag`] reads a robot's MCAP bag as the samples of a run.

#![warn(missing_docs)]

pub mod bag;
pub mod drive;
pub mod filter;
pub mod identify;
pub mod wls;

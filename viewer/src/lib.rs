//! octotwin monitoring simulator: a rerun bridge that shows both arms in 3D and the track
//! record (position, velocity, torque, current of every joint) live, or saves it as `.rrd`.
//! Only this crate depends on rerun. See [`bridge`] for the entity paths.

#![warn(missing_docs)]

pub mod bridge;
pub mod node;
pub mod web;

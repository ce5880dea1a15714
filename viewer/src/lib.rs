//! octotwin monitoring simulator: a rerun bridge that shows both arms in 3D and the track
//! record (position, velocity, torque, current of every joint) live, or saves it as `.rrd`;
//! and records the cell as an MCAP file ([`bag`]). Only this crate depends on rerun. See
//! [`bridge`] for the entity paths.

#![warn(missing_docs)]

pub mod bag;
pub mod bridge;
pub mod node;
pub mod web;

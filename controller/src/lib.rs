//! octotwin controller: follows a plan's trajectory ([`octotwin::trajectory`]) with eight
//! independent joint controllers ([`joint`]), the limit monitor and run recorder ([`run`]),
//! and the Zenoh node that executes plans against the twin ([`node`]); [`embedded`] runs
//! the same controller and the twin's simulation in one process, without Zenoh.

#![warn(missing_docs)]

pub mod embedded;
pub mod joint;
pub mod node;
pub mod run;

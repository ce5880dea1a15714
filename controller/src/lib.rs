//! octotwin controller: follows a plan's trajectory ([`octotwin_core::trajectory`]) with eight
//! independent joint controllers ([`joint`]), the limit monitor and run recorder ([`run`]),
//! the run lifecycle as a state machine without I/O ([`lifecycle`]) and the Zenoh node that
//! wires it to the twin ([`node`]). The optimiser wires the same lifecycle to the twin's
//! simulation in one process, without Zenoh (its `embedded` module).

#![warn(missing_docs)]

pub mod joint;
pub mod lifecycle;
pub mod node;
pub mod run;

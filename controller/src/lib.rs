//! octotwin controller: follows a plan's trajectory ([`octotwin_core::trajectory`]) with eight
//! independent joint controllers ([`joint`]); [`run`] is one run's control step with the
//! limit monitor and its recorded samples, and the run record computed from them; the run
//! lifecycle is a state machine without I/O ([`lifecycle`]), which the Zenoh node ([`node`])
//! wires to the twin, with a recorder thread that writes and publishes finished runs. The
//! optimiser wires the same lifecycle to the twin's simulation in one process, without Zenoh
//! (its `embedded` module).

#![warn(missing_docs)]

pub mod joint;
pub mod lifecycle;
pub mod node;
mod recorder;
pub mod run;
pub mod stream;

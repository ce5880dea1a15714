//! octotwin controller: follows a plan's trajectory ([`octotwin::trajectory`]) with eight
//! independent joint controllers ([`joint`]), the limit monitor and run recorder ([`run`]),
//! and the Zenoh node that executes plans against the twin ([`node`]).

pub mod joint;
pub mod node;
pub mod run;

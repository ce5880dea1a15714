//! octotwin controller: the RCCL-style trajectory generator ([`trajectory`]), eight
//! independent joint controllers ([`joint`]), the limit monitor and run recorder ([`run`]),
//! and the Zenoh node that executes plans against the twin ([`node`]).

pub mod joint;
pub mod node;
pub mod run;
pub mod trajectory;

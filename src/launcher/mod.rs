//! Parts of the `octotwin` launcher binary (not of the shared library).

pub mod bench;
pub mod fleet;
mod ident_bench;
pub mod realtime;
pub mod report;
pub mod supervise;
pub mod svg;
pub mod web_load;

//! Parts of the `octotwin` launcher binary (not of the shared library).

pub mod bench;
pub mod demo;
pub mod fleet;
mod ident_bench;
mod measure;
pub mod realtime_bench;
mod recording_bench;
pub mod report;
mod ros2_bench;
pub mod router;
mod router_bench;
pub mod run;
pub mod supervise;
pub mod svg;
pub mod web_load;
mod workers_bench;

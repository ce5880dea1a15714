//! The wire messages of the cell, one module per stream. Only this module defines wire
//! types; every message carries its kind's version ([`Message::VERSION`]) in its `schema`
//! field, and each kind's versions (written, oldest read) stand in its `wire_message!` line
//! (the rule in [`crate::codec`]).

use schemars::JsonSchema;

use crate::codec::{Format, Message};

/// Implements [`Message`] for a wire type with a `schema: u16` field: its format, the
/// version this build writes, the oldest it reads, and optionally its inherent `check`
/// (content checks beyond the type system) as the validation.
macro_rules! wire_message {
    ($ty:ident, $format:ident, version $version:literal, oldest $oldest:literal $(, $check:ident)?) => {
        impl $crate::codec::Message for $ty {
            const KIND: &'static str = stringify!($ty);
            const FORMAT: $crate::codec::Format = $crate::codec::Format::$format;
            const VERSION: u16 = $version;
            const OLDEST: u16 = $oldest;
            fn schema(&self) -> u16 {
                self.schema
            }
            fn set_schema(&mut self, version: u16) {
                self.schema = version;
            }
            $(fn validate(&self) -> Result<(), String> {
                self.$check()
            })?
        }
    };
}

mod eval;
mod info;
mod plan;
mod run;
mod shadow;
mod state;
mod status;

pub use eval::{EvalReply, EvalRequest};
pub use info::{
    Clock, ComponentInfo, ControllerInfo, JointInfo, RealtimeMeasures, ShadowInfo, ShadowStats,
    TwinInfo, TwinNode, TwinStats, ViewerInfo, ViewerStats,
};
pub use plan::{
    Constraint, MAX_PLAN_SECONDS, MAX_VIA_POINTS, PathTiming, Plan, PlanReply, TcpPoint,
};
pub use run::{
    CornerError, LimitKind, RunOutcome, RunRecord, SegmentStats, StopReply, StopRequest,
    StrokeError, TcpAccuracy, TimeBound, TransitionStats, Trip,
};
pub use shadow::{AlarmClass, ShadowAlarm, ShadowResidual};
pub use state::{
    BATCH_IDLE, JointCommand, JointState, MAX_BATCH, PER_BATCH, ResetReply, ResetRequest, Setpoint,
    SetpointBatch, StateBatch, StateFlags, StreamSetpoint, check_payload,
};
pub use status::{ControllerEvent, ControllerStatus, OptimizerStatus};

/// The JSON Schema (draft 2020-12) of every JSON message, by message kind, generated from
/// these types; committed as `docs/schemas/{kind}.json` for clients in other languages
/// (`tests/wire.rs` fails when they differ, `OCTOTWIN_BLESS=1` rewrites them).
pub fn json_schemas() -> Vec<(&'static str, serde_json::Value)> {
    fn of<T: JsonSchema + Message>() -> (&'static str, serde_json::Value) {
        debug_assert!(T::FORMAT == Format::Json);
        (T::KIND, schemars::schema_for!(T).as_value().clone())
    }
    vec![
        of::<Plan>(),
        of::<PlanReply>(),
        of::<RunRecord>(),
        of::<ControllerStatus>(),
        of::<StopRequest>(),
        of::<StopReply>(),
        of::<OptimizerStatus>(),
        of::<ShadowAlarm>(),
        of::<ResetRequest>(),
        of::<ResetReply>(),
        of::<ComponentInfo>(),
        of::<EvalRequest>(),
        of::<EvalReply>(),
    ]
}

/// The JSON Schema of each component's info `config` (inside [`ComponentInfo`], which
/// carries the schema version), by struct name; committed beside [`json_schemas`].
pub fn info_config_schemas() -> Vec<(&'static str, serde_json::Value)> {
    fn of<T: JsonSchema>(name: &'static str) -> (&'static str, serde_json::Value) {
        (name, schemars::schema_for!(T).as_value().clone())
    }
    vec![
        of::<TwinInfo>("TwinInfo"),
        of::<ControllerInfo>("ControllerInfo"),
        of::<ViewerInfo>("ViewerInfo"),
        of::<ShadowInfo>("ShadowInfo"),
    ]
}

#[cfg(test)]
mod tests;

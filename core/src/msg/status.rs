//! What the controller and the optimiser are doing, one message per change or iteration.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::TimeBound;

/// What the controller is doing (controller → anyone), on `{p}/controller/status`. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ControllerStatus {
    /// Schema version.
    pub schema: u16,
    /// Run concerned (0 when a plan did not decode).
    pub run_id: u64,
    /// What happened.
    pub event: ControllerEvent,
    /// Reason or detail.
    pub detail: Option<String>,
}

/// An event of the controller's status, on the wire in snake case (`accepted`, …).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ControllerEvent {
    /// A plan was accepted; the run starts once the robot rests at its first via point.
    Accepted,
    /// A plan was refused (see the detail).
    Rejected,
    /// The run started.
    Started,
    /// The run ended normally.
    Completed,
    /// The limit monitor stopped the run.
    Tripped,
    /// The run was stopped for another reason.
    Aborted,
}

wire_message!(ControllerStatus, Json, version 3, oldest 1);

/// Progress of the optimiser, one per iteration, on `{p}/optimizer/status`. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct OptimizerStatus {
    /// Schema version.
    pub schema: u16,
    /// Iteration (runs used so far, aborted runs not counted).
    pub iteration: u32,
    /// Method name.
    pub method: String,
    /// Run id of this iteration's run.
    pub run_id: u64,
    /// p_tot of this iteration's plan, s.
    pub p_tot: f64,
    /// Best accepted p_tot so far, s (none accepted yet: absent).
    pub best_p_tot: Option<f64>,
    /// Step size s in use.
    pub step: f64,
    /// Worst current ratio of the run (|D| / D_limit).
    pub current_ratio: f64,
    /// Worst velocity ratio of the run (|q̇| / S_limit).
    pub velocity_ratio: f64,
    /// Largest tracking error of the run, rad.
    pub max_error: f64,
    /// The run's time-optimal bound and gap, when its record had one.
    #[serde(default)]
    pub bound: Option<TimeBound>,
    /// Whether the run was within every limit (only such runs can become the best).
    pub accepted: bool,
    /// Whether the optimiser stopped after this iteration.
    pub converged: bool,
}

wire_message!(OptimizerStatus, Json, version 3, oldest 1);

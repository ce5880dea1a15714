//! What a run leaves (controller → optimiser, viewer, anyone): its record with trips,
//! per-transition and per-segment figures and TCP accuracy; requests to stop it.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::ShadowAlarm;
use crate::robot::JointVec;

/// Which limit a trip concerns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LimitKind {
    /// Joint position outside its range.
    Position,
    /// |q̇| above the trip level.
    Velocity,
    /// Measured or demanded |current| above the trip level.
    Current,
    /// Tracking error above the following-error limit.
    Following,
}

/// An emergency stop by the limit monitor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Trip {
    /// Time since the start of the run, s.
    pub time: f64,
    /// Joint index 0..7 (left 1–4, right 1–4).
    pub joint: usize,
    /// Which limit.
    pub kind: LimitKind,
    /// The value that exceeded it.
    pub value: f64,
    /// The trip level it exceeded.
    pub level: f64,
}

/// How a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunOutcome {
    /// Executed to the end and settled.
    Completed,
    /// Stopped by the limit monitor: see `trip`.
    Tripped,
    /// Stopped for another reason (twin gone, protective stop, …): see `reason`. Not data.
    Aborted,
}

/// Observations of one transition (around via point i).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TransitionStats {
    /// Peak |measured current| D_ij,max per joint over the transition window, A.
    pub peak_current: JointVec,
    /// Peak |desired acceleration| per joint, rad/s².
    pub peak_acceleration: JointVec,
    /// Up to 25 evenly spaced (desired q̈, measured current) pairs per joint, for fits of
    /// D = α·q̈ + β (paper, eq. 2.9).
    pub samples: Vec<(JointVec, JointVec)>,
}

/// Observations of one segment (P_{i−1} → P_i).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SegmentStats {
    /// Peak |measured velocity| per joint over the segment's nominal span, rad/s.
    pub peak_velocity: JointVec,
    /// Mean measured current over the constant-velocity part (gravity + friction + bias
    /// load), A; absent when the segment has no constant-velocity part.
    pub cruise_current: Option<JointVec>,
    /// Measured position at the end of the constant-velocity part, rad (for dwell segments,
    /// where the arm rests at a via point, this is the pose measurement of ISO 9283).
    pub cruise_end_q: Option<JointVec>,
    /// Peak measured TCP speed of each arm (left, right) over the segment's nominal span
    /// (forward kinematics of the encoders, central difference over 10 ms), m/s.
    #[serde(default)]
    pub peak_tcp_speed: [f64; 2],
}

/// Largest distance of each TCP from one stroke of the commanded path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StrokeError {
    /// First via point of the stroke.
    pub from: usize,
    /// Last via point of the stroke.
    pub to: usize,
    /// Largest distance (left, right) from the stroke's line while on it, outside the
    /// transitions at its corners, m.
    pub error: [f64; 2],
}

/// How closely each TCP came to one corner of the commanded path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CornerError {
    /// The corner's via point (the first of a stop's two).
    pub via: usize,
    /// Closest approach (left, right) to the corner point during its transitions, m: the
    /// rounding of a corner passed in motion, the shortfall of one that is not reached.
    pub error: [f64; 2],
}

/// How far a plan is from the fastest possible traversal of its geometric path.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TimeBound {
    /// Minimum time of the path under the current, velocity and bus-voltage limits with the
    /// default margin of [`crate::tuning::MARGIN`] (whatever margin an optimiser was given),
    /// the plan's stops, dwells and TCP speed limits kept, s.
    pub seconds: f64,
    /// The plan's executed duration over the bound, minus one.
    pub gap: f64,
}

/// Cartesian accuracy of a run, by forward kinematics of the measured joint angles against
/// the commanded TCP path (strokes and corners as in [`crate::cartesian::Outline`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TcpAccuracy {
    /// Per stroke.
    pub strokes: Vec<StrokeError>,
    /// Per corner.
    pub corners: Vec<CornerError>,
    /// Lowest TCP height of each arm over the run, m (for an insertion: the depth reached).
    pub lowest: [f64; 2],
}

impl TcpAccuracy {
    /// Largest stroke error of either arm, m.
    pub fn worst_stroke(&self) -> f64 {
        self.strokes
            .iter()
            .flat_map(|s| s.error)
            .fold(0.0, f64::max)
    }

    /// Largest corner error of either arm, m.
    pub fn worst_corner(&self) -> f64 {
        self.corners
            .iter()
            .flat_map(|c| c.error)
            .fold(0.0, f64::max)
    }
}

/// Everything observed in one run (controller → optimiser, viewer). JSON; also written to
/// the runs directory before it is published.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunRecord {
    /// Schema version.
    pub schema: u16,
    /// Run id of the plan.
    pub run_id: u64,
    /// Plan label.
    pub label: String,
    /// How the run ended.
    pub outcome: RunOutcome,
    /// The limit trip, when tripped.
    pub trip: Option<Trip>,
    /// Why the run was aborted.
    pub reason: Option<String>,
    /// The shadow twin's alarm that stopped the run (controller `--stop-on`).
    #[serde(default)]
    pub alarm: Option<ShadowAlarm>,
    /// p_tot of the plan, s.
    pub planned_p_tot: f64,
    /// Time from the start until the arms settled at the last via point, s.
    pub achieved_p_tot: f64,
    /// Segment times as executed, s (the generator is time-driven: equal to the plan's).
    pub segment_times: Vec<f64>,
    /// Transition half-widths as executed, s.
    pub transition_times: Vec<f64>,
    /// Per transition 0..n.
    pub transitions: Vec<TransitionStats>,
    /// Per segment 1..n (index 0 is segment 1).
    pub segments: Vec<SegmentStats>,
    /// Maximum |q_desired − q| per joint, rad.
    pub max_error: JointVec,
    /// RMS tracking error per joint, rad.
    pub rms_error: JointVec,
    /// Position error at the end of the run, rad.
    pub final_error: JointVec,
    /// Largest distance of each TCP (left, right) from the commanded Cartesian polyline, m.
    pub tcp_path_error: Option<[f64; 2]>,
    /// Per-stroke and per-corner accuracy, for plans with a commanded TCP path.
    #[serde(default)]
    pub tcp_accuracy: Option<TcpAccuracy>,
    /// The time-optimal bound of the plan's geometric path under the controller's robot
    /// description, and the plan's gap to it (absent when it could not be computed).
    #[serde(default)]
    pub bound: Option<TimeBound>,
    /// Peak |current| per joint over the run (measured, or demanded before clipping), A.
    #[serde(default)]
    pub peak_current: JointVec,
    /// max over the run of |current| / D_limit (measured, or demanded before clipping).
    pub worst_current_ratio: f64,
    /// max over the run of |q̇| / S_limit.
    pub worst_velocity_ratio: f64,
    /// Control periods executed.
    pub steps: u64,
    /// Where the samples were written (CSV), if anywhere.
    pub samples_file: Option<String>,
}

impl RunRecord {
    /// Whether the run may be used as data: completed, no trip.
    pub fn usable(&self) -> bool {
        self.outcome == RunOutcome::Completed
    }

    /// Whether the run stayed within every current and velocity limit.
    pub fn within_limits(&self) -> bool {
        self.usable() && self.worst_current_ratio <= 1.0 && self.worst_velocity_ratio <= 1.0
    }
}

wire_message!(RunRecord, Json, version 4, oldest 1);

/// A request to stop the run in progress, as a query on `{p}/controller/stop` (a ROS 2
/// action's cancel, an operator's stop button). The run ends as an aborted run does: drives
/// off, brakes on, its record with outcome aborted and the reason `cancelled by {by}`. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StopRequest {
    /// Schema version.
    pub schema: u16,
    /// Stop only this run (refused if another one is in progress); any run when absent.
    #[serde(default)]
    pub run_id: Option<u64>,
    /// Who asks, for the record's reason (`cancelled by …`).
    pub by: String,
}

wire_message!(StopRequest, Json, version 1, oldest 1);

/// The controller's answer to a [`StopRequest`]: an ordinary reply when a run was stopped,
/// an error reply carrying the same JSON when there was none to stop. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StopReply {
    /// Schema version.
    pub schema: u16,
    /// The run stopped (or in progress, when refused; 0 when none was).
    pub run_id: u64,
    /// Whether the run was stopped.
    pub stopped: bool,
    /// Why not, when refused.
    pub reason: Option<String>,
}

wire_message!(StopReply, Json, version 1, oldest 1);

//! Plans (optimiser, ROS 2 bridge → controller) and the controller's answer. Their
//! validation, which needs the motion a plan describes, is in [`crate::plan_check`].

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::robot::JointVec;

/// Commanded TCP positions (left, right) at one via point, m.
pub type TcpPoint = [[f64; 3]; 2];

/// Longest plan accepted, in via points (bounds the work a single message can cause).
pub const MAX_VIA_POINTS: usize = 10_000;
/// Longest plan accepted, total time p_tot in seconds.
pub const MAX_PLAN_SECONDS: f64 = 3600.0;

/// A task constraint on the timing of a plan's segments. Segments are numbered 1..n as in
/// [`Plan`]. Each is kept by segment times no shorter than a bound — a minimum, or the
/// longest time among the pieces of one stroke — so there is always a slower plan that keeps
/// them all.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Constraint {
    /// Segment `segment` lasts at least `seconds` (τ_i ≥ seconds).
    MinTime {
        /// Segment 1..n.
        segment: usize,
        /// Shortest segment time, s.
        seconds: f64,
    },
    /// Neither TCP moves faster than `speed` along segment `segment` (at its constant
    /// velocity, evaluated along the straight joint line by the Jacobian: see
    /// [`crate::cartesian::tcp_speed_floor`]).
    MaxTcpSpeed {
        /// Segment 1..n.
        segment: usize,
        /// Highest TCP speed, m/s.
        speed: f64,
    },
    /// Segments `first..=last` are the equal pieces of one straight Cartesian stroke,
    /// traversed at one speed: their times are equal (within 1e-9 relative).
    SameSpeed {
        /// First segment of the stroke.
        first: usize,
        /// Last segment of the stroke.
        last: usize,
    },
    /// Segment `segment` is an exact stop: its via points are equal, so the arms come to
    /// rest exactly at that point, and they stay there at least `dwell` seconds
    /// (τ_i − T_{i−1} − T_i ≥ dwell; 0 for a stop without a dwell).
    Stop {
        /// Segment 1..n.
        segment: usize,
        /// Shortest rest, s.
        dwell: f64,
    },
}

impl Constraint {
    /// The segment (1..n) the constraint concerns.
    pub fn segment(&self) -> usize {
        match self {
            Constraint::MinTime { segment, .. }
            | Constraint::MaxTcpSpeed { segment, .. }
            | Constraint::Stop { segment, .. } => *segment,
            Constraint::SameSpeed { first, .. } => *first,
        }
    }

    /// The last segment the constraint concerns.
    pub fn last_segment(&self) -> usize {
        match self {
            Constraint::SameSpeed { last, .. } => *last,
            other => other.segment(),
        }
    }

    /// The constraint's value (seconds, m/s or seconds of dwell; 1 for a stroke).
    pub(crate) fn value(&self) -> f64 {
        match self {
            Constraint::MinTime { seconds, .. } => *seconds,
            Constraint::MaxTcpSpeed { speed, .. } => *speed,
            Constraint::Stop { dwell, .. } => *dwell,
            Constraint::SameSpeed { .. } => 1.0,
        }
    }
}

/// A path through via points with RCCL timing (optimizer/user → controller). JSON.
///
/// Via points P_0..P_n; segment i (1..n) runs from P_{i−1} to P_i in τ_i =
/// `segment_times[i−1]`; transition i (0..n) has half-width T_i = `transition_times[i]`.
/// The path starts and ends at rest; p_tot = T_0 + Σ τ_i + T_n (paper, eq. 3.1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// Schema version.
    pub schema: u16,
    /// Run id: the record is published on `{p}/run/{run_id}/record`.
    pub run_id: u64,
    /// Via points P_0..P_n, rad.
    pub via: Vec<JointVec>,
    /// Segment times τ_1..τ_n, s.
    pub segment_times: Vec<f64>,
    /// Transition half-widths T_0..T_n, s.
    pub transition_times: Vec<f64>,
    /// Point-mass payload at the left and right TCP during the run, kg.
    #[serde(default)]
    pub payload: [f64; 2],
    /// Commanded TCP positions (left, right) at each via point, when the path came from a
    /// Cartesian task: the record then reports the TCP path error against this polyline,
    /// per stroke and per corner (see [`crate::cartesian`]).
    #[serde(default)]
    pub tcp_path: Option<Vec<TcpPoint>>,
    /// Task constraints every timing of this path must keep (checked by the controller,
    /// kept by the optimiser).
    #[serde(default)]
    pub constraints: Vec<Constraint>,
    /// A re-timing of the path these segment times trace (e.g. a time-optimal one): when
    /// present the controller follows it instead of the segment times (see
    /// [`crate::motion`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<PathTiming>,
    /// Free text: task name, optimiser iteration, …
    #[serde(default)]
    pub label: String,
}

/// A time parameterisation of a plan's geometric path: the path speed ṡ at grid points of
/// the path parameter s (the plan's own RCCL time), with s̈ constant between them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PathTiming {
    /// Grid s_0 = 0 < … < s_N = p_tot of the plan's own timing, s.
    pub s: Vec<f64>,
    /// Path speed ṡ_k ≥ 0 at each grid point (0 at both ends), dimensionless.
    pub sd: Vec<f64>,
}

impl Plan {
    /// The TCP speed limit of segment `segment` (1-based), if the plan has one.
    pub fn tcp_speed_limit(&self, segment: usize) -> Option<f64> {
        self.constraints.iter().find_map(|c| match c {
            Constraint::MaxTcpSpeed { segment: s, speed } if *s == segment => Some(*speed),
            _ => None,
        })
    }

    /// Total time p_tot = T_0 + Σ τ_i + T_n, s.
    pub fn p_tot(&self) -> f64 {
        let (first, last) = (
            self.transition_times.first().copied().unwrap_or(0.0),
            self.transition_times.last().copied().unwrap_or(0.0),
        );
        first + self.segment_times.iter().sum::<f64>() + last
    }

    /// Joint displacement δq_i = P_i − P_{i−1} of segment i (1-based).
    pub fn displacement(&self, i: usize) -> JointVec {
        std::array::from_fn(|j| self.via[i][j] - self.via[i - 1][j])
    }

    /// Constant-velocity time τ_i − T_{i−1} − T_i of segment i (1-based), s.
    pub fn cruise_time(&self, i: usize) -> f64 {
        self.segment_times[i - 1] - self.transition_times[i - 1] - self.transition_times[i]
    }

    /// Whether segment i (1-based) has zero displacement (a stop: the arms rest there).
    pub fn is_stop(&self, i: usize) -> bool {
        self.via[i] == self.via[i - 1]
    }
}

wire_message!(Plan, Json, version 3, oldest 1, check);

/// The controller's answer to a plan sent as a query on `{p}/plan`. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PlanReply {
    /// Schema version.
    pub schema: u16,
    /// Run id of the plan (0 when the plan did not decode).
    pub run_id: u64,
    /// Whether the run will be executed.
    pub accepted: bool,
    /// Why not, when refused.
    pub reason: Option<String>,
    /// Refused only for now (the controller is busy): send the same plan again later.
    #[serde(default)]
    pub retry: bool,
}

wire_message!(PlanReply, Json, version 3, oldest 1);

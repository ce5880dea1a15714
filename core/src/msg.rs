//! The wire messages of the cell. Only this module defines wire types; every message
//! carries its kind's version ([`Message::VERSION`]) in its `schema` field, and each kind's
//! versions (written, oldest read) stand in its `wire_message!` line (the rule in
//! [`crate::codec`]).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::{Format, Message, all_finite};

/// Implements [`Message`] for a wire type with a `schema: u16` field: its format, the
/// version this build writes, the oldest it reads, and optionally its inherent `check`
/// (content checks beyond the type system) as the validation.
macro_rules! wire_message {
    ($ty:ident, $format:ident, version $version:literal, oldest $oldest:literal $(, $check:ident)?) => {
        impl Message for $ty {
            const KIND: &'static str = stringify!($ty);
            const FORMAT: Format = Format::$format;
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
use crate::robot::{JOINTS, JointVec, Robot};

mod info;
pub use info::{
    Clock, ControllerInfo, DetectionBench, EmbeddedBench, PhysicsBench, RobustBench, ShadowInfo,
    ShadowStats, StreamCounts, StreamLoadLine, TwinInfo, TwinNode, TwinStats, ViewerInfo,
    ViewerStats,
};

/// Status bits of the twin, carried in every [`JointState`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct StateFlags(pub u32);

impl StateFlags {
    /// Drives enabled: the current loops follow the commanded currents.
    pub const ENABLED: StateFlags = StateFlags(1 << 0);
    /// Holding brakes engaged (drives off, joints held).
    pub const BRAKES: StateFlags = StateFlags(1 << 1);
    /// A protective stop (IEC 60204-1 category 0) is latched; it clears only when a command
    /// with `enable = false` is followed by one with `enable = true`, or on reset.
    pub const PROTECTIVE_STOP: StateFlags = StateFlags(1 << 2);
    /// The latched stop was caused by the command watchdog (real-time mode).
    pub const WATCHDOG: StateFlags = StateFlags(1 << 3);
    /// The twin steps on the wall clock (otherwise lockstep).
    pub const REALTIME: StateFlags = StateFlags(1 << 4);
    /// A drive's current loop hit the bus voltage during the last period.
    pub const VOLTAGE_SATURATED: StateFlags = StateFlags(1 << 5);

    /// Whether every bit of `other` is set.
    pub fn contains(self, other: StateFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// Sets or clears the bits of `other`.
    pub fn set(&mut self, other: StateFlags, on: bool) {
        if on {
            self.0 |= other.0;
        } else {
            self.0 &= !other.0;
        }
    }
}

/// Measured state of the robot after control period `step` (twin → controller, viewer).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Schema version.
    pub schema: u16,
    /// Control period index k; the twin waits for the command of the same k in lockstep.
    pub step: u64,
    /// Simulated time, s.
    pub sim_time: f64,
    /// Joint positions from the encoders, rad.
    pub q: JointVec,
    /// Joint velocities (encoder difference over the period), rad/s.
    pub qd: JointVec,
    /// Measured motor currents, A.
    pub current: JointVec,
    /// Motor torque at the joint, N·Kt·i, N·m.
    pub torque: JointVec,
    /// Status bits.
    pub flags: StateFlags,
}

wire_message!(JointState, Postcard, version 3, oldest 1, check);

impl JointState {
    /// Content checks beyond the type system.
    fn check(&self) -> Result<(), String> {
        check_per_period(
            self.sim_time,
            [&self.q, &self.qd, &self.current, &self.torque],
        )
    }
}

/// Checks a per-period message: finite time and finite joint vectors.
fn check_per_period(sim_time: f64, vectors: [&JointVec; 4]) -> Result<(), String> {
    if sim_time.is_finite() && vectors.iter().all(|v| all_finite(v.iter())) {
        Ok(())
    } else {
        Err("non-finite value".into())
    }
}

/// Current setpoints for control period `step` (controller → twin).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointCommand {
    /// Schema version.
    pub schema: u16,
    /// The state step this command answers.
    pub step: u64,
    /// Motor current setpoint per joint, A (the drive clips it to its current limit).
    pub current: JointVec,
    /// Drives enabled; `false` disables the drives and engages the brakes.
    pub enable: bool,
}

wire_message!(JointCommand, Postcard, version 3, oldest 1, check);

impl JointCommand {
    /// Content checks beyond the type system.
    fn check(&self) -> Result<(), String> {
        if !all_finite(&self.current) {
            return Err("non-finite current setpoint".into());
        }
        Ok(())
    }
}

/// Checks point-mass payloads (left, right TCP): finite and ≥ 0 kg.
pub fn check_payload(payload: &[f64; 2]) -> Result<(), String> {
    if payload.iter().all(|m| m.is_finite() && *m >= 0.0) {
        Ok(())
    } else {
        Err(format!(
            "payload masses must be finite and ≥ 0 kg, got {payload:?}"
        ))
    }
}

/// Reset request to the twin's `reset` queryable (simulation only). JSON.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ResetRequest {
    /// Schema version.
    pub schema: u16,
    /// Rest configuration; the current one when absent.
    #[serde(default)]
    pub q: Option<JointVec>,
    /// Point-mass payload at the left and right TCP, kg; unchanged when absent.
    #[serde(default)]
    pub payload: Option<[f64; 2]>,
}

wire_message!(ResetRequest, Json, version 3, oldest 1, check);

impl ResetRequest {
    /// Content checks beyond the type system.
    fn check(&self) -> Result<(), String> {
        if self.q.is_some_and(|q| !all_finite(&q)) {
            return Err("non-finite rest position".into());
        }
        self.payload.as_ref().map_or(Ok(()), check_payload)
    }
}

/// The twin's answer to a reset: the state it now rests in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ResetReply {
    /// Schema version.
    pub schema: u16,
    /// Step of the first state after the reset (steps keep counting across resets).
    pub step: u64,
    /// Rest configuration, rad.
    pub q: JointVec,
    /// Payload at the left and right TCP, kg.
    pub payload: [f64; 2],
}

wire_message!(ResetReply, Json, version 3, oldest 1);

/// Summary of one joint in [`ComponentInfo`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointInfo {
    /// Joint name, `left_1` … `right_4`: the one scheme of the URDF, the viewer's entity
    /// paths and the reports.
    pub name: String,
    /// What the joint's drive is called in the drive table (`shoulder`); empty from a
    /// component built before this field.
    #[serde(default)]
    pub drive: String,
    /// Position limits, rad.
    pub lower: f64,
    /// Upper position limit, rad.
    pub upper: f64,
    /// Velocity limit, rad/s.
    pub velocity_limit: f64,
    /// Current limit, A.
    pub current_limit: f64,
    /// Gear ratio.
    pub gear: f64,
}

/// The real-time measures a twin or controller took at start-up (in its `info`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RealtimeMeasures {
    /// SCHED_FIFO priority of the loop thread, if taken.
    pub fifo_priority: Option<u8>,
    /// SCHED_FIFO priority of Zenoh's threads, if taken.
    pub zenoh_priority: Option<u8>,
    /// Whether all memory is locked (`mlockall`).
    pub memory_locked: bool,
    /// CPUs the process is pinned to (empty: not pinned).
    pub cpus: Vec<usize>,
    /// The measures the host refused, each with why and what it costs.
    pub refused: Vec<String>,
}

/// Reply of every component's `info` queryable. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ComponentInfo {
    /// Schema version.
    pub schema: u16,
    /// Component name.
    pub component: String,
    /// Crate version.
    pub version: String,
    /// Cell name.
    pub cell: String,
    /// Component-specific configuration and live counters: one of [`TwinInfo`],
    /// [`ControllerInfo`], [`ViewerInfo`], [`ShadowInfo`] (read it with
    /// [`ComponentInfo::config_as`]); `null` if the component could not serialise it (logged
    /// there).
    pub config: serde_json::Value,
    /// URDF robot name.
    pub robot: String,
    /// The joints, ordered left 1–4, right 1–4.
    pub joints: Vec<JointInfo>,
}

impl ComponentInfo {
    /// The `config` as the component's info struct `T` ([`TwinInfo`], …).
    pub fn config_as<T: serde::de::DeserializeOwned>(&self) -> Result<T, crate::DecodeError> {
        serde_json::from_value(self.config.clone()).map_err(|e| crate::DecodeError::Invalid {
            kind: Self::KIND,
            reason: format!("{} info: {e}", self.component),
        })
    }

    /// Info of `component` running `robot`, with its own configuration.
    pub fn new(component: &str, cell: &str, robot: &Robot, config: serde_json::Value) -> Self {
        let joints = (0..JOINTS)
            .map(|j| JointInfo {
                name: crate::robot::joint_name(j),
                drive: robot.drives[j].name.clone(),
                lower: robot.limits[j].lower,
                upper: robot.limits[j].upper,
                velocity_limit: robot.limits[j].velocity,
                current_limit: robot.drives[j].current_limit,
                gear: robot.drives[j].gear,
            })
            .collect();
        ComponentInfo {
            schema: ComponentInfo::VERSION,
            component: component.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            cell: cell.into(),
            config,
            robot: robot.name.clone(),
            joints,
        }
    }
}

wire_message!(ComponentInfo, Json, version 3, oldest 1);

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
    fn value(&self) -> f64 {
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

    /// Executed duration: the timing's when the plan carries one, else p_tot. The plan must
    /// have passed [`Message::validate`] (a plan with an empty timing counts as untimed).
    pub fn duration(&self) -> f64 {
        if self.timing.as_ref().is_some_and(|t| t.s.len() >= 2) {
            crate::motion::Motion::new(self).duration()
        } else {
            self.p_tot()
        }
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

    /// The constraint checks that need no robot: indices, values, stops that do not move,
    /// minimum times and dwells kept (with a relative slack of 1e-12 for rounding).
    fn check_constraints(&self) -> Result<(), String> {
        let n = self.segment_times.len();
        if self.constraints.len() > 3 * n {
            return Err(format!(
                "{} constraints for {n} segments (at most 3 per segment)",
                self.constraints.len()
            ));
        }
        for c in &self.constraints {
            let (i, value) = (c.segment(), c.value());
            for k in [i, c.last_segment()] {
                if !(1..=n).contains(&k) || k < i {
                    return Err(format!("{c:?} names segment {k}, the plan has 1..{n}"));
                }
            }
            let valid = match c {
                Constraint::Stop { .. } => value.is_finite() && value >= 0.0,
                _ => value.is_finite() && value > 0.0,
            };
            if !valid {
                return Err(format!("{c:?} has an invalid value"));
            }
            let slack = 1.0 - 1e-12;
            match c {
                Constraint::MinTime { seconds, .. }
                    if self.segment_times[i - 1] < seconds * slack =>
                {
                    return Err(format!(
                        "segment {i} lasts {} s, its minimum time is {seconds} s",
                        self.segment_times[i - 1]
                    ));
                }
                Constraint::SameSpeed { first, last } => {
                    let times = &self.segment_times[first - 1..*last];
                    let (lo, hi) = times
                        .iter()
                        .fold((f64::MAX, 0.0f64), |(lo, hi), t| (lo.min(*t), hi.max(*t)));
                    if hi > lo * (1.0 + 1e-9) {
                        return Err(format!(
                            "segments {first}..={last} are one stroke but last {lo} to {hi} s"
                        ));
                    }
                }
                Constraint::Stop { .. } if !self.is_stop(i) => {
                    return Err(format!("segment {i} is a stop but its via points differ"));
                }
                Constraint::Stop { dwell, .. } if self.cruise_time(i) < dwell * slack - 1e-12 => {
                    return Err(format!(
                        "segment {i} rests {} s, its dwell is {dwell} s",
                        self.cruise_time(i)
                    ));
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// The checks that need the robot: every via point within the position limits, every
    /// TCP speed limit kept, and for a timed plan the joint velocity limits and TCP speed
    /// limits at every grid point of its timing.
    pub fn check_limits(&self, robot: &Robot) -> Result<(), String> {
        self.check_position_limits(robot)?;
        if let Some(timing) = &self.timing {
            self.check_timed_speeds(robot, timing)?;
        }
        for c in &self.constraints {
            if let Constraint::MaxTcpSpeed { segment, speed } = c {
                let floor = crate::cartesian::tcp_speed_floor(robot, self, *segment, *speed);
                if self.segment_times[segment - 1] < floor * (1.0 - 1e-12) {
                    return Err(format!(
                        "segment {segment} lasts {} s: its TCP speed limit {speed} m/s needs {floor} s",
                        self.segment_times[segment - 1]
                    ));
                }
            }
        }
        Ok(())
    }

    /// A timing's joint velocities and TCP speeds at its grid points and interval middles
    /// ([`crate::motion::grid_velocities`]), against the robot's velocity limits and the
    /// plan's TCP speed limits.
    fn check_timed_speeds(&self, robot: &Robot, timing: &PathTiming) -> Result<(), String> {
        for (k, (segment, q, qd)) in crate::motion::grid_velocities(self, timing)
            .iter()
            .enumerate()
        {
            for (j, (v, l)) in qd.iter().zip(&robot.limits).enumerate() {
                if v.abs() > l.velocity {
                    return Err(format!(
                        "timing sample {k}: joint {} at {v:.4} rad/s exceeds {:.4}",
                        j + 1,
                        l.velocity
                    ));
                }
            }
            if let Some(limit) = self.tcp_speed_limit(*segment) {
                let speed = crate::cartesian::tcp_speed(robot, q, qd);
                if speed > limit {
                    return Err(format!(
                        "timing sample {k}: TCP at {speed:.4} m/s in segment {segment}, its limit is {limit} m/s"
                    ));
                }
            }
        }
        Ok(())
    }

    fn check_position_limits(&self, robot: &Robot) -> Result<(), String> {
        for (i, p) in self.via.iter().enumerate() {
            for (j, (q, l)) in p.iter().zip(&robot.limits).enumerate() {
                if !(l.lower..=l.upper).contains(q) {
                    return Err(format!(
                        "via point {i} joint {} at {q:.4} rad is outside [{:.4}, {:.4}]",
                        j + 1,
                        l.lower,
                        l.upper
                    ));
                }
            }
        }
        Ok(())
    }
}

wire_message!(Plan, Json, version 3, oldest 1, check);

impl Plan {
    /// Content checks beyond the type system.
    fn check(&self) -> Result<(), String> {
        let n = self.via.len();
        if !(2..=MAX_VIA_POINTS).contains(&n) {
            return Err(format!(
                "a plan needs 2 to {MAX_VIA_POINTS} via points, got {n}"
            ));
        }
        if self.segment_times.len() != n - 1 || self.transition_times.len() != n {
            return Err(format!(
                "{n} via points need {} segment times and {n} transition times, got {} and {}",
                n - 1,
                self.segment_times.len(),
                self.transition_times.len()
            ));
        }
        if !self.via.iter().all(all_finite) {
            return Err("non-finite via point".into());
        }
        let times = self.segment_times.iter().chain(&self.transition_times);
        if let Some(t) = times.clone().find(|t| !t.is_finite() || **t <= 0.0) {
            return Err(format!("times must be finite and positive, got {t}"));
        }
        for (i, tau) in self.segment_times.iter().enumerate() {
            let need = self.transition_times[i] + self.transition_times[i + 1];
            if *tau < need * (1.0 - 1e-12) {
                return Err(format!(
                    "segment {} lasts {tau} s, less than its transitions T_{} + T_{} = {need} s",
                    i + 1,
                    i,
                    i + 1
                ));
            }
        }
        if self.p_tot() > MAX_PLAN_SECONDS {
            return Err(format!(
                "plan lasts {} s, more than {MAX_PLAN_SECONDS} s",
                self.p_tot()
            ));
        }
        check_payload(&self.payload)?;
        self.check_constraints()?;
        if let Some(timing) = &self.timing {
            crate::motion::check_timing(self, timing, MAX_PLAN_SECONDS)?;
        }
        if let Some(path) = &self.tcp_path {
            if path.len() != n {
                return Err(format!(
                    "tcp_path has {} points for {n} via points",
                    path.len()
                ));
            }
            if !path.iter().flatten().all(all_finite) {
                return Err("non-finite tcp_path point".into());
            }
        }
        Ok(())
    }
}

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

/// Desired motion of one control period (controller → viewer). Postcard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Setpoint {
    /// Schema version.
    pub schema: u16,
    /// The state step this setpoint belongs to.
    pub step: u64,
    /// Run id.
    pub run_id: u64,
    /// Time since the start of the run, s.
    pub time: f64,
    /// Segment i (1..n) whose nominal span [t_{i−1}, t_i) contains the time; 0 before the
    /// first via time, n + 1 after the last.
    pub segment: u32,
    /// Desired positions, rad.
    pub q: JointVec,
    /// Desired velocities, rad/s.
    pub qd: JointVec,
    /// Desired accelerations, rad/s².
    pub qdd: JointVec,
    /// Current setpoints sent to the drives, A.
    pub current: JointVec,
}

wire_message!(Setpoint, Postcard, version 3, oldest 1);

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

/// What the shadow twin predicted against what the robot did, one per control period it
/// could follow (shadow → viewer, anyone), on `{p}/shadow/residual`. Postcard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShadowResidual {
    /// Schema version.
    pub schema: u16,
    /// The state step these residuals belong to.
    pub step: u64,
    /// Simulated time of that state, s.
    pub sim_time: f64,
    /// Predicted − measured joint position, rad (prediction one period ahead).
    pub q: JointVec,
    /// Predicted − measured joint velocity (encoder difference), rad/s.
    pub qd: JointVec,
    /// Predicted − measured motor current, A.
    pub current: JointVec,
    /// External torque estimate of the momentum observer, N·m.
    pub external_torque: JointVec,
}

wire_message!(ShadowResidual, Postcard, version 3, oldest 3, check);

impl ShadowResidual {
    /// Content checks beyond the type system.
    fn check(&self) -> Result<(), String> {
        check_per_period(
            self.sim_time,
            [&self.q, &self.qd, &self.current, &self.external_torque],
        )
    }
}

/// What kind of divergence from the model the shadow twin saw.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AlarmClass {
    /// An external torque on the arm (contact, collision); `joint` is the contact link.
    Collision,
    /// The load at a TCP changed; `value` is the estimated mass change, kg.
    PayloadChange,
    /// A joint's friction changed; `value` is the friction torque not in the model, N·m.
    FrictionChange,
    /// An encoder reading jumped; `value` is the jump, rad.
    EncoderJump,
    /// The model no longer predicts the robot; `value` is the worst position residual, rad.
    ModelLost,
    /// A joint's drive delivers a torque off its model in proportion to its own current (a
    /// torque-constant or current-sensor gain change); `value` is the relative gain change.
    DriveFault,
}

impl AlarmClass {
    /// Every class.
    pub const ALL: [AlarmClass; 6] = [
        AlarmClass::Collision,
        AlarmClass::PayloadChange,
        AlarmClass::FrictionChange,
        AlarmClass::EncoderJump,
        AlarmClass::ModelLost,
        AlarmClass::DriveFault,
    ];

    /// The snake_case name used on the wire and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            AlarmClass::Collision => "collision",
            AlarmClass::PayloadChange => "payload_change",
            AlarmClass::FrictionChange => "friction_change",
            AlarmClass::EncoderJump => "encoder_jump",
            AlarmClass::ModelLost => "model_lost",
            AlarmClass::DriveFault => "drive_fault",
        }
    }
}

impl std::str::FromStr for AlarmClass {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        AlarmClass::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| format!("unknown alarm class `{s}`"))
    }
}

/// The robot stopped behaving like its model (shadow → controller, viewer, anyone), on
/// `{p}/shadow/alarm`. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ShadowAlarm {
    /// Schema version.
    pub schema: u16,
    /// What diverged.
    pub class: AlarmClass,
    /// Joint 0–7 concerned (for a payload change: the arm's last joint).
    pub joint: usize,
    /// The state step at which the alarm was raised.
    pub step: u64,
    /// Simulated time of that state, s.
    pub sim_time: f64,
    /// The estimate that crossed the threshold (unit by class, see [`AlarmClass`]).
    pub value: f64,
    /// The threshold it crossed (same unit; for a payload change the smallest mass change
    /// the shadow can tell at this pose).
    pub threshold: f64,
    /// False for a new alarm; true for a later, better estimate of the value of the alarm
    /// of the same class and joint (a payload change is re-estimated over 200 ms).
    #[serde(default)]
    pub refined: bool,
}

wire_message!(ShadowAlarm, Json, version 4, oldest 3, check);

impl ShadowAlarm {
    /// Content checks beyond the type system.
    fn check(&self) -> Result<(), String> {
        if self.joint >= JOINTS
            || ![self.sim_time, self.value, self.threshold]
                .iter()
                .all(|v| v.is_finite())
        {
            return Err("joint out of range or non-finite value".into());
        }
        Ok(())
    }
}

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
        of::<OptimizerStatus>(),
        of::<ShadowAlarm>(),
        of::<ResetRequest>(),
        of::<ResetReply>(),
        of::<ComponentInfo>(),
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
mod tests {
    use super::*;
    use crate::{DecodeError, Message};

    fn state() -> JointState {
        JointState {
            schema: JointState::VERSION,
            step: 42,
            sim_time: 0.042,
            q: [0.1; 8],
            qd: [0.0; 8],
            current: [1.0; 8],
            torque: [2.0; 8],
            flags: StateFlags::ENABLED,
        }
    }

    #[test]
    fn round_trip_and_rejections() {
        let s = state();
        assert_eq!(JointState::decode(&s.encode()).unwrap(), s);
        let mut bytes = s.encode();
        bytes.push(0);
        assert!(matches!(
            JointState::decode(&bytes),
            Err(DecodeError::Malformed { .. })
        ));
        let bytes = s.encode();
        assert!(JointState::decode(&bytes[..bytes.len() - 3]).is_err());
        let old = JointState {
            schema: 9,
            ..s.clone()
        };
        assert!(matches!(
            JointState::decode(&old.encode()),
            Err(DecodeError::Schema { got: 9, .. })
        ));
        let nan = JointState {
            sim_time: f64::NAN,
            ..s
        };
        assert!(matches!(
            JointState::decode(&nan.encode()),
            Err(DecodeError::Invalid { .. })
        ));
    }

    fn plan() -> Plan {
        Plan {
            schema: Plan::VERSION,
            run_id: 3,
            via: vec![[0.0; 8], [0.5; 8], [0.2; 8]],
            segment_times: vec![1.0, 1.0],
            transition_times: vec![0.3, 0.4, 0.3],
            payload: [0.0; 2],
            tcp_path: None,
            constraints: Vec::new(),
            timing: None,
            label: String::new(),
        }
    }

    /// A plan with a stop: P_1 = P_2, segment 2 rests 0.3 s between its transitions.
    fn plan_with_stop() -> Plan {
        Plan {
            via: vec![[0.0; 8], [0.5; 8], [0.5; 8], [0.2; 8]],
            segment_times: vec![1.0, 1.0, 1.0],
            transition_times: vec![0.3, 0.4, 0.3, 0.3],
            constraints: vec![
                Constraint::Stop {
                    segment: 2,
                    dwell: 0.3,
                },
                Constraint::MinTime {
                    segment: 3,
                    seconds: 1.0,
                },
            ],
            ..plan()
        }
    }

    #[test]
    fn constraints_are_validated_with_reasons() {
        let ok = plan_with_stop();
        assert_eq!(Plan::decode(&ok.encode()).unwrap(), ok);
        let with = |c: Constraint| Plan {
            constraints: vec![c],
            ..plan_with_stop()
        };
        let cases = [
            (
                with(Constraint::Stop {
                    segment: 1,
                    dwell: 0.0,
                }),
                "via points differ",
            ),
            (
                with(Constraint::Stop {
                    segment: 2,
                    dwell: 0.4,
                }),
                "its dwell is 0.4",
            ),
            (
                with(Constraint::MinTime {
                    segment: 1,
                    seconds: 1.5,
                }),
                "minimum time is 1.5",
            ),
            (
                with(Constraint::MinTime {
                    segment: 4,
                    seconds: 1.0,
                }),
                "names segment 4",
            ),
            (
                with(Constraint::MaxTcpSpeed {
                    segment: 1,
                    speed: -1.0,
                }),
                "invalid value",
            ),
        ];
        for (bad, why) in cases {
            let reason = bad.validate().unwrap_err();
            assert!(reason.contains(why), "{reason}");
            assert!(Plan::decode(&bad.encode()).is_err());
        }
        // A TCP speed limit needs the robot: 0.5 rad on every joint in 1 s is far faster
        // than 1 mm/s.
        let fast = with(Constraint::MaxTcpSpeed {
            segment: 1,
            speed: 1e-3,
        });
        assert_eq!(fast.validate(), Ok(()));
        let reason = fast.check_limits(&Robot::reference()).unwrap_err();
        assert!(reason.contains("TCP speed limit"), "{reason}");
        // An unknown kind of constraint is malformed, not ignored.
        let unknown = br#"{"schema":3,"run_id":1,"via":[[0,0,0,0,0,0,0,0],[1,0,0,0,0,0,0,0]],"segment_times":[1],"transition_times":[0.2,0.2],"constraints":[{"kind":"max_jerk","segment":1}]}"#;
        assert!(matches!(
            Plan::decode(unknown),
            Err(DecodeError::Malformed { .. })
        ));
    }

    #[test]
    fn a_plan_of_the_first_schema_is_read_and_an_unknown_version_refused_naming_both() {
        // Schema 1 had no constraints and no timing: it reads with none, as it meant.
        let first = r#"{"schema":1,"run_id":1,"via":[[0,0,0,0,0,0,0,0],[1,0,0,0,0,0,0,0]],"segment_times":[1],"transition_times":[0.2,0.2]}"#;
        let plan = Plan::decode(first.as_bytes()).unwrap();
        assert_eq!(plan.schema, Plan::VERSION);
        assert!(plan.constraints.is_empty() && plan.timing.is_none());
        let newer = first.replace(r#""schema":1"#, r#""schema":4"#);
        let err = Plan::decode(newer.as_bytes()).unwrap_err();
        assert!(matches!(err, DecodeError::Schema { got: 4, .. }));
        assert!(
            err.to_string()
                .contains("Plan has schema version 4, newer than this build's 3"),
            "{err}"
        );
        let older = first.replace(r#""schema":1"#, r#""schema":0"#);
        let err = Plan::decode(older.as_bytes()).unwrap_err();
        assert!(
            err.to_string()
                .contains("schema version 0, older than the oldest this build reads (1"),
            "{err}"
        );
    }

    #[test]
    fn plans_are_validated_with_reasons() {
        let ok = plan();
        assert_eq!(Plan::decode(&ok.encode()).unwrap(), ok);
        assert!((ok.p_tot() - 2.6).abs() < 1e-12);
        let cases: Vec<(Plan, &str)> = vec![
            (
                Plan {
                    segment_times: vec![1.0],
                    ..plan()
                },
                "segment times",
            ),
            (
                Plan {
                    segment_times: vec![1.0, 0.6],
                    ..plan()
                },
                "less than its transitions",
            ),
            (
                Plan {
                    transition_times: vec![0.3, -0.4, 0.3],
                    ..plan()
                },
                "positive",
            ),
            (
                Plan {
                    via: vec![[0.0; 8]],
                    segment_times: vec![],
                    transition_times: vec![1.0],
                    ..plan()
                },
                "via points",
            ),
            (
                Plan {
                    payload: [f64::NAN, 0.0],
                    ..plan()
                },
                "payload",
            ),
            (
                Plan {
                    via: vec![[0.0; 8], [f64::INFINITY; 8], [0.0; 8]],
                    ..plan()
                },
                "non-finite",
            ),
        ];
        for (bad, why) in cases {
            let reason = bad.validate().unwrap_err();
            assert!(reason.contains(why), "{reason}");
            // Over the wire it is refused too (JSON cannot even carry NaN: malformed).
            assert!(Plan::decode(&bad.encode()).is_err());
        }
        let mut far = plan();
        far.via[1][2] = 3.0;
        let robot = Robot::reference();
        assert!(far.check_limits(&robot).unwrap_err().contains("joint 3"));
        assert!(plan().check_limits(&robot).is_ok());
        let seven = br#"{"schema":3,"run_id":1,"via":[[0,0,0,0,0,0,0],[0,0,0,0,0,0,0]],"segment_times":[1],"transition_times":[0.2,0.2]}"#;
        assert!(matches!(
            Plan::decode(seven),
            Err(DecodeError::Malformed { .. })
        ));
    }

    #[test]
    fn json_reset_requests_are_checked() {
        let ok = br#"{"schema":3,"q":[0,0,0,0,0,0,0,0],"payload":[0.5,0]}"#;
        assert_eq!(ResetRequest::decode(ok).unwrap().payload, Some([0.5, 0.0]));
        let seven = br#"{"schema":3,"q":[0,0,0,0,0,0,0]}"#;
        assert!(ResetRequest::decode(seven).is_err());
        let negative = br#"{"schema":3,"payload":[-1,0]}"#;
        assert!(matches!(
            ResetRequest::decode(negative),
            Err(DecodeError::Invalid { .. })
        ));
        let future = br#"{"schema":4,"payload":[1,0],"extra":true}"#;
        assert!(matches!(
            ResetRequest::decode(future),
            Err(DecodeError::Schema { got: 4, .. })
        ));
        assert!(ResetRequest::decode(b"\xff\x00garbage").is_err());
    }
}

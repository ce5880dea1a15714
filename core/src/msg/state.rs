//! The twin's stream and what commands it: the state of every period, the current
//! setpoints, resets, and the controller's setpoints (planned, streamed).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::all_finite;
use crate::robot::JointVec;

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
pub(super) fn check_per_period(sim_time: f64, vectors: [&JointVec; 4]) -> Result<(), String> {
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

/// States (or setpoints) gathered into one batch message in lockstep: at most this many
/// periods, so that an observer gets one message in this many instead of one every period.
pub const PER_BATCH: usize = 16;
/// A lockstep loop that has published nothing for this long sends its partial batches: an
/// observer is never further behind an idle loop (the end of a run, a pause) than this.
pub const BATCH_IDLE: std::time::Duration = std::time::Duration::from_millis(2);
/// Most items a batch message may hold (a decoder refuses more).
pub const MAX_BATCH: usize = 256;

/// Consecutive twin states in one message, for observers (viewer, recorders), on
/// `{p}/twin/states`: every state the twin publishes on `{p}/twin/state`, in order. In
/// lockstep a batch holds [`PER_BATCH`] states, or fewer when the loop idles for
/// [`BATCH_IDLE`] (sent then); a state at start, after a reset or republished by an idle
/// twin goes alone, as does each state in real time, right after its own publication. The controller closes its loop on the
/// single states; an observer of the batches costs the loop one delivery every
/// [`PER_BATCH`] periods instead of one every period. Postcard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateBatch {
    /// Schema version.
    pub schema: u16,
    /// The states, oldest first.
    pub states: Vec<JointState>,
}

wire_message!(StateBatch, Postcard, version 1, oldest 1, check);

impl StateBatch {
    /// Content checks: 1 to [`MAX_BATCH`] states, each valid.
    fn check(&self) -> Result<(), String> {
        check_batch_len(self.states.len())?;
        self.states.iter().try_for_each(JointState::check)
    }
}

/// Consecutive controller setpoints in one message, for observers, on
/// `{p}/controller/setpoints`: the setpoints of `{p}/controller/setpoint`, gathered as
/// [`StateBatch`] gathers states. Postcard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SetpointBatch {
    /// Schema version.
    pub schema: u16,
    /// The setpoints, oldest first.
    pub setpoints: Vec<Setpoint>,
}

wire_message!(SetpointBatch, Postcard, version 1, oldest 1, check);

impl SetpointBatch {
    /// Content checks: 1 to [`MAX_BATCH`] setpoints.
    fn check(&self) -> Result<(), String> {
        check_batch_len(self.setpoints.len())
    }
}

fn check_batch_len(n: usize) -> Result<(), String> {
    if (1..=MAX_BATCH).contains(&n) {
        Ok(())
    } else {
        Err(format!("a batch holds 1 to {MAX_BATCH} items, got {n}"))
    }
}

/// One streamed position setpoint of all joints (a ROS 2 `ros2_control` command stream, put
/// on `{p}/controller/stream`). The first setpoint of a run id, with the controller idle,
/// starts a streaming run from where the robot is; each later one replaces the target the
/// joint controllers servo to. The run ends on a setpoint with `end`, or aborts with drives
/// off when no setpoint comes for the controller's stream timeout. Postcard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StreamSetpoint {
    /// Schema version.
    pub schema: u16,
    /// The streaming run this setpoint belongs to.
    pub run_id: u64,
    /// Counts up within the run (an older or repeated one is ignored).
    pub seq: u64,
    /// Target joint positions, rad.
    pub q: JointVec,
    /// The last setpoint: the run ends here (drives off, brakes on).
    pub end: bool,
}

wire_message!(StreamSetpoint, Postcard, version 1, oldest 1, check);

impl StreamSetpoint {
    /// Content checks beyond the type system.
    fn check(&self) -> Result<(), String> {
        if !all_finite(&self.q) {
            return Err("non-finite streamed position".into());
        }
        Ok(())
    }
}

//! The wire messages of DESIGN.md §3. Only this module defines wire types; every message
//! carries [`SCHEMA_VERSION`](crate::SCHEMA_VERSION) in its `schema` field.

use serde::{Deserialize, Serialize};

use crate::codec::{Format, Message, all_finite};
use crate::robot::{ARM_JOINTS, JOINTS, JointVec, Robot};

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

impl Message for JointState {
    const KIND: &'static str = "JointState";
    const FORMAT: Format = Format::Postcard;
    fn schema(&self) -> u16 {
        self.schema
    }
    fn validate(&self) -> Result<(), String> {
        let values = [&self.q, &self.qd, &self.current, &self.torque];
        if !self.sim_time.is_finite() || !values.iter().all(|v| all_finite(v.iter())) {
            return Err("non-finite value".into());
        }
        Ok(())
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

impl Message for JointCommand {
    const KIND: &'static str = "JointCommand";
    const FORMAT: Format = Format::Postcard;
    fn schema(&self) -> u16 {
        self.schema
    }
    fn validate(&self) -> Result<(), String> {
        if !all_finite(&self.current) {
            return Err("non-finite current setpoint".into());
        }
        Ok(())
    }
}

/// Reset request to the twin's `reset` queryable (simulation only). JSON.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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

impl Message for ResetRequest {
    const KIND: &'static str = "ResetRequest";
    const FORMAT: Format = Format::Json;
    fn schema(&self) -> u16 {
        self.schema
    }
    fn validate(&self) -> Result<(), String> {
        if self.q.is_some_and(|q| !all_finite(&q)) {
            return Err("non-finite rest position".into());
        }
        if self
            .payload
            .is_some_and(|p| p.iter().any(|m| !m.is_finite() || *m < 0.0))
        {
            return Err("payload masses must be finite and ≥ 0".into());
        }
        Ok(())
    }
}

/// The twin's answer to a reset: the state it now rests in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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

impl Message for ResetReply {
    const KIND: &'static str = "ResetReply";
    const FORMAT: Format = Format::Json;
    fn schema(&self) -> u16 {
        self.schema
    }
}

/// Summary of one joint in [`ComponentInfo`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointInfo {
    /// Joint name from the drive table, prefixed by the arm (`left_shoulder`).
    pub name: String,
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

/// Reply of every component's `info` queryable. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComponentInfo {
    /// Schema version.
    pub schema: u16,
    /// Component name.
    pub component: String,
    /// Crate version.
    pub version: String,
    /// Cell name.
    pub cell: String,
    /// Component-specific configuration and live counters.
    pub config: serde_json::Value,
    /// URDF robot name.
    pub robot: String,
    /// The joints, ordered left 1–4, right 1–4.
    pub joints: Vec<JointInfo>,
}

impl ComponentInfo {
    /// Info of `component` running `robot`, with its own configuration.
    pub fn new(component: &str, cell: &str, robot: &Robot, config: serde_json::Value) -> Self {
        let joints = (0..JOINTS)
            .map(|j| {
                let arm = if j < ARM_JOINTS { "left" } else { "right" };
                JointInfo {
                    name: format!("{arm}_{}", robot.drives[j].name),
                    lower: robot.limits[j].lower,
                    upper: robot.limits[j].upper,
                    velocity_limit: robot.limits[j].velocity,
                    current_limit: robot.drives[j].current_limit,
                    gear: robot.drives[j].gear,
                }
            })
            .collect();
        ComponentInfo {
            schema: crate::SCHEMA_VERSION,
            component: component.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            cell: cell.into(),
            config,
            robot: robot.name.clone(),
            joints,
        }
    }
}

impl Message for ComponentInfo {
    const KIND: &'static str = "ComponentInfo";
    const FORMAT: Format = Format::Json;
    fn schema(&self) -> u16 {
        self.schema
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DecodeError, SCHEMA_VERSION};

    fn state() -> JointState {
        JointState {
            schema: SCHEMA_VERSION,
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

    #[test]
    fn json_reset_requests_are_checked() {
        let ok = br#"{"schema":1,"q":[0,0,0,0,0,0,0,0],"payload":[0.5,0]}"#;
        assert_eq!(ResetRequest::decode(ok).unwrap().payload, Some([0.5, 0.0]));
        let seven = br#"{"schema":1,"q":[0,0,0,0,0,0,0]}"#;
        assert!(ResetRequest::decode(seven).is_err());
        let negative = br#"{"schema":1,"payload":[-1,0]}"#;
        assert!(matches!(
            ResetRequest::decode(negative),
            Err(DecodeError::Invalid { .. })
        ));
        let future = br#"{"schema":2,"payload":[1,0],"extra":true}"#;
        assert!(matches!(
            ResetRequest::decode(future),
            Err(DecodeError::Schema { got: 2, .. })
        ));
        assert!(ResetRequest::decode(b"\xff\x00garbage").is_err());
    }
}

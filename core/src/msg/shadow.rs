//! The shadow twin's residuals and alarms.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::state::check_per_period;
use crate::robot::{JOINTS, JointVec};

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

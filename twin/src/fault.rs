//! Fault injection for tests of the shadow twin (`octotwin-twin --fault SPEC`): a fault the
//! plant develops at a given time into each run, unknown to everyone else.
//!
//! `SPEC` is `KIND:TARGET:AT:VALUE`, with `AT` in seconds after the last reset (the
//! controller resets the twin at the start of every run, so `AT` is a time into the run):
//!
//! | kind       | target         | value                                       |
//! |------------|----------------|---------------------------------------------|
//! | `torque`   | joint 0–7      | external torque step at that joint, N·m (a collision) |
//! | `payload`  | arm 0 (left), 1 | point mass added at that TCP, kg (negative: dropped) |
//! | `friction` | joint 0–7      | factor on that joint's Coulomb and viscous friction |
//! | `encoder`  | joint 0–7      | offset added to that encoder's reading, rad |
//! | `kt`       | joint 0–7      | factor on that motor's torque constant (0.75: 25 % weaker); the reported torque keeps the nominal one |
//!
//! A fault stays until the next reset, which clears it and arms it again for the next run.

use std::str::FromStr;

use anyhow::{Context, bail, ensure};
use octotwin_core::robot::JOINTS;
use serde::Serialize;

/// What goes wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// An external torque step at a joint (a contact).
    Torque,
    /// A payload change at a TCP.
    Payload,
    /// A friction change at a joint.
    Friction,
    /// An encoder offset at a joint.
    Encoder,
    /// A change of a motor's torque constant (a drive fault).
    Kt,
}

/// One injected fault (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Fault {
    /// What goes wrong.
    pub kind: FaultKind,
    /// Joint 0–7, or arm 0–1 for a payload change.
    pub target: usize,
    /// Onset, s after the last reset.
    pub at: f64,
    /// Size (unit by kind: N·m, kg, factor, rad, factor).
    pub value: f64,
}

impl FromStr for Fault {
    type Err = anyhow::Error;

    fn from_str(spec: &str) -> anyhow::Result<Fault> {
        let parts: Vec<&str> = spec.split(':').collect();
        let [kind, target, at, value] = parts[..] else {
            bail!("fault `{spec}` is not KIND:TARGET:AT:VALUE");
        };
        let kind = match kind {
            "torque" => FaultKind::Torque,
            "payload" => FaultKind::Payload,
            "friction" => FaultKind::Friction,
            "encoder" => FaultKind::Encoder,
            "kt" => FaultKind::Kt,
            other => {
                bail!("unknown fault kind `{other}` (torque, payload, friction, encoder, kt)")
            }
        };
        let target: usize = target.parse().context("fault target")?;
        let at: f64 = at.parse().context("fault time")?;
        let value: f64 = value.parse().context("fault value")?;
        let targets = if kind == FaultKind::Payload {
            2
        } else {
            JOINTS
        };
        ensure!(
            target < targets,
            "fault target {target} is not below {targets}"
        );
        ensure!(at.is_finite() && at >= 0.0, "fault time must be ≥ 0 s");
        ensure!(value.is_finite(), "fault value must be finite");
        if kind == FaultKind::Friction {
            ensure!(value >= 0.0, "a friction factor must be ≥ 0");
        }
        if kind == FaultKind::Kt {
            ensure!(value > 0.0, "a torque-constant factor must be > 0");
        }
        Ok(Fault {
            kind,
            target,
            at,
            value,
        })
    }
}

/// A fault and whether it has struck in the current run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArmedFault {
    /// The fault.
    pub fault: Fault,
    /// Simulated time of its onset in the current run, once it struck.
    pub onset: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        let f: Fault = "torque:2:0.8:40".parse().unwrap();
        assert_eq!(
            f,
            Fault {
                kind: FaultKind::Torque,
                target: 2,
                at: 0.8,
                value: 40.0
            }
        );
        assert!("payload:1:0.5:-0.5".parse::<Fault>().is_ok());
        assert_eq!(
            "kt:1:1.0:0.75".parse::<Fault>().unwrap().kind,
            FaultKind::Kt
        );
        for bad in [
            "torque:8:0.1:1",
            "payload:2:0.1:1",
            "friction:0:0.1:-1",
            "kt:0:0.1:0",
            "encoder:0:-1:0.1",
            "torque:0:0.1",
            "spin:0:0.1:1",
            "torque:0:0.1:nan",
        ] {
            assert!(bad.parse::<Fault>().is_err(), "{bad} accepted");
        }
    }
}

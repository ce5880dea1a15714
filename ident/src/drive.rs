//! The current that acted at each sample instant, from the commanded and measured currents.
//!
//! A samples row holds the current measured at the end of the period before it and the
//! setpoint the controller sent after it. Over a period the drive's current loop tracks the
//! setpoint sent at its start; the measured current adds the sensor's noise (σ = 0.01 A in
//! the reference drive table, 0.3–0.5 N·m at the joint). Per joint and run the measured
//! current is fitted, by least squares over every sample, as the drive's response to its
//! setpoints u:
//!
//! i[s] = u[s−1] + a₁·(u[s−2] − u[s−1]) + a₂·(u[s−3] − u[s−1]) + b·q̈[s]
//!
//! a₁, a₂ take up a drive that lags by one or two more periods; b the current loop's error
//! while the back-EMF ramps (its integral action removes a constant EMF, not a changing one:
//! on the elbow this error alone makes the rotor inertia look 2.7 % heavier when the
//! setpoint is taken for the current). The gain at rest is one by construction: free
//! weights on the last setpoints with a velocity term trade with the friction feed-forward
//! inside the setpoint (tried: the waist's identified viscous friction moved 5–10 %). Three coefficients fitted over
//! thousands of samples carry almost none of the sensor noise, so the fitted current keeps
//! what in the measurement repeats with the setpoints and the motion and drops the noise.
//!
//! The torque at a sample instant is the mean of the currents of the periods on either side
//! of it ([`at_instants`]).

use nalgebra::{SMatrix, SVector};
use octotwin_core::samples::SampleRow;
use serde::{Deserialize, Serialize};

/// A joint's drive response fitted from one run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DriveResponse {
    /// a₁, a₂: weight of the setpoints one and two periods older.
    pub lag: [f64; 2],
    /// b: current per joint acceleration, A·s²/rad.
    pub ramp: f64,
}

impl DriveResponse {
    /// The response that is the setpoint of the period before.
    pub const IDEAL: DriveResponse = DriveResponse {
        lag: [0.0; 2],
        ramp: 0.0,
    };

    /// Fits joint `j`'s response over `rows`, `qdd` the joint's acceleration per sample.
    /// A run whose setpoints never change (a singular fit) gets [`DriveResponse::IDEAL`].
    pub fn fit(rows: &[SampleRow], qdd: &[f64], j: usize) -> DriveResponse {
        let mut m = SMatrix::<f64, 3, 3>::zeros();
        let mut v = SVector::<f64, 3>::zeros();
        for s in 3..rows.len() {
            let (x, base) = regressors(rows, qdd, j, s);
            m += x * x.transpose();
            v += x * (rows[s].current[j] - base);
        }
        match m.lu().solve(&v) {
            Some(c) if c.iter().all(|x| x.is_finite()) => DriveResponse {
                lag: [c[0], c[1]],
                ramp: c[2],
            },
            _ => DriveResponse::IDEAL,
        }
    }

    /// The fitted current at the end of the period before sample `s`.
    pub fn current(&self, rows: &[SampleRow], qdd: &[f64], j: usize, s: usize) -> f64 {
        let (x, base) = regressors(rows, qdd, j, s);
        base + self.lag[0] * x[0] + self.lag[1] * x[1] + self.ramp * x[2]
    }
}

/// The model's regressors at sample `s` and its base term u[s−1] (earlier setpoints than
/// the run's first repeat it).
fn regressors(rows: &[SampleRow], qdd: &[f64], j: usize, s: usize) -> (SVector<f64, 3>, f64) {
    let u = |back: usize| rows[s.saturating_sub(back)].current_cmd[j];
    let base = u(1);
    (SVector::from([u(2) - base, u(3) - base, qdd[s]]), base)
}

/// The current at each sample instant from the currents of the periods ending there:
/// the mean of sample `s`'s and sample `s + 1`'s (the last sample repeats).
pub fn at_instants(per_period: &[f64]) -> Vec<f64> {
    let n = per_period.len();
    (0..n)
        .map(|s| 0.5 * (per_period[s] + per_period[(s + 1).min(n.saturating_sub(1))]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(cmd: impl Fn(usize) -> f64, measured: impl Fn(usize, f64) -> f64) -> Vec<SampleRow> {
        let mut out: Vec<SampleRow> = Vec::new();
        for s in 0..2000 {
            let mut r = SampleRow {
                t: s as f64 * 1e-3,
                segment: 0,
                q_des: [0.0; 8],
                q: [0.0; 8],
                qd_des: [0.0; 8],
                qd: [0.0; 8],
                qdd_des: [0.0; 8],
                current: [0.0; 8],
                current_cmd: [0.0; 8],
                torque: [0.0; 8],
            };
            r.current_cmd[2] = cmd(s);
            r.current[2] = measured(s, if s > 0 { cmd(s - 1) } else { cmd(0) });
            out.push(r);
        }
        out
    }

    fn setpoint(s: usize) -> f64 {
        let t = s as f64 * 1e-3;
        (7.0 * t).sin() + 0.3 * (53.0 * t).cos() + if s.is_multiple_of(7) { 0.1 } else { 0.0 }
    }

    fn noise(s: usize) -> f64 {
        // A deterministic zero-mean sequence, |x| ≤ 0.01.
        0.01 * ((s as f64 * 12.9898).sin() * 43_758.545)
            .fract()
            .mul_add(2.0, -1.0)
            * 0.5
    }

    #[test]
    fn an_ideal_drive_is_found_ideal_through_the_noise() {
        let rows = rows(setpoint, |s, previous| previous + noise(s));
        let qdd = vec![0.0; rows.len()];
        let d = DriveResponse::fit(&rows, &qdd, 2);
        assert!(d.lag.iter().all(|a| a.abs() < 2e-3), "{d:?}");
        for s in [10, 500, 1999] {
            let err = d.current(&rows, &qdd, 2, s) - setpoint(s - 1);
            assert!(err.abs() < 2e-3, "{err}");
        }
    }

    #[test]
    fn a_drive_a_period_late_and_a_ramp_error_are_recovered() {
        let qdd: Vec<f64> = (0..2000).map(|s| (3.0 * s as f64 * 1e-3).cos()).collect();
        let rows = rows(setpoint, |s, _| {
            setpoint(s.saturating_sub(2)) - 0.05 * (3.0 * s as f64 * 1e-3).cos() + noise(s)
        });
        let d = DriveResponse::fit(&rows, &qdd, 2);
        assert!(
            (d.lag[0] - 1.0).abs() < 1e-2 && d.lag[1].abs() < 1e-2,
            "{d:?}"
        );
        assert!((d.ramp + 0.05).abs() < 1e-3, "{d:?}");
    }

    #[test]
    fn constant_setpoints_give_the_ideal_response() {
        let rows = rows(|_| 1.0, |_, p| p);
        let d = DriveResponse::fit(&rows, &vec![0.0; rows.len()], 2);
        assert_eq!(d, DriveResponse::IDEAL);
    }

    #[test]
    fn instants_average_the_periods_either_side() {
        assert_eq!(at_instants(&[1.0, 3.0, 5.0]), vec![2.0, 4.0, 5.0]);
        assert!(at_instants(&[]).is_empty());
    }
}

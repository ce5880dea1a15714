//! The parameterised profile ṡ(s) and the joint trajectory it times.

use octotwin_core::robot::{JOINTS, JointVec};

use crate::ToppError;
use crate::path::Path;

/// A time parameterisation of a [`Path`] on its grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Profile {
    /// Grid s_0..s_N (the path's).
    pub s: Vec<f64>,
    /// Path speed ṡ_i = √x_i at each grid point (0 at the ends and at stops).
    pub sd: Vec<f64>,
    /// Path acceleration s̈ = u_i = (x_{i+1} − x_i)/(2Δ_i), constant on interval i (N values).
    pub sdd: Vec<f64>,
    /// Time at each grid point, s: t_0 = 0, t_{i+1} = t_i + 2Δ_i/(√x_i + √x_{i+1}).
    pub time: Vec<f64>,
    /// Total time t_N, s.
    pub duration: f64,
    /// Part of the duration spent in dwells (intervals between two stops, timed by Δs), s.
    pub dwell_seconds: f64,
}

/// The timed trajectory at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedSample {
    /// Time since the start, s.
    pub t: f64,
    /// Path parameter.
    pub s: f64,
    /// Path speed ṡ.
    pub sd: f64,
    /// Path acceleration s̈.
    pub sdd: f64,
    /// Position, rad.
    pub q: JointVec,
    /// Velocity q̇ = q′ṡ, rad/s.
    pub qd: JointVec,
    /// Acceleration q̈ = q′s̈ + q″ṡ², rad/s².
    pub qdd: JointVec,
}

impl Profile {
    /// The profile of the squared speeds `x` on the grid of `path`.
    pub(crate) fn new(path: &Path, x: &[f64]) -> Result<Profile, ToppError> {
        let s = path.s().to_vec();
        let sd: Vec<f64> = x.iter().map(|v| v.max(0.0).sqrt()).collect();
        let mut time = Vec::with_capacity(s.len());
        let mut sdd = Vec::with_capacity(s.len() - 1);
        let mut dwell = 0.0;
        time.push(0.0);
        for i in 0..s.len() - 1 {
            let delta = s[i + 1] - s[i];
            let dt = if path.is_dwell(i) {
                dwell += delta;
                sdd.push(0.0);
                delta
            } else if sd[i] + sd[i + 1] > 0.0 {
                sdd.push((x[i + 1] - x[i]) / (2.0 * delta));
                2.0 * delta / (sd[i] + sd[i + 1])
            } else {
                return Err(ToppError::Infeasible {
                    index: i,
                    s: s[i],
                    reason: "the path cannot move here (no admissible speed)".into(),
                });
            };
            time.push(time[i] + dt);
        }
        let duration = time[time.len() - 1];
        Ok(Profile {
            s,
            sd,
            sdd,
            time,
            duration,
            dwell_seconds: dwell,
        })
    }

    /// The trajectory at time `t` (clamped to [0, duration]): within interval i,
    /// ṡ = ṡ_i + u_i·τ and s = s_i + ṡ_i·τ + u_i·τ²/2 (τ = t − t_i), q from the path's C²
    /// interpolant; a dwell holds q(s_i) at rest.
    pub fn sample(&self, path: &Path, t: f64) -> TimedSample {
        let t = t.clamp(0.0, self.duration);
        let n = self.s.len() - 1;
        let i = self.time.partition_point(|&ti| ti <= t).clamp(1, n) - 1;
        let tau = t - self.time[i];
        if path.is_dwell(i) {
            return TimedSample {
                t,
                s: self.s[i],
                sd: 0.0,
                sdd: 0.0,
                q: *path.q(i),
                qd: [0.0; JOINTS],
                qdd: [0.0; JOINTS],
            };
        }
        let u = self.sdd[i];
        let sd = (self.sd[i] + u * tau).max(0.0);
        let s =
            (self.s[i] + self.sd[i] * tau + 0.5 * u * tau * tau).clamp(self.s[i], self.s[i + 1]);
        let (q, dq, ddq) = path.eval(i, s);
        TimedSample {
            t,
            s,
            sd,
            sdd: u,
            q,
            qd: std::array::from_fn(|j| dq[j] * sd),
            qdd: std::array::from_fn(|j| dq[j] * u + ddq[j] * sd * sd),
        }
    }

    /// Samples every `dt` seconds from 0 to the duration (the last one at the duration), e.g.
    /// dt = 1 ms for the controller's period. `dt` must be positive and finite.
    pub fn sample_every(&self, path: &Path, dt: f64) -> Result<Vec<TimedSample>, ToppError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ToppError::InvalidArgument(format!(
                "sampling step must be positive and finite, got {dt}"
            )));
        }
        let steps = (self.duration / dt).ceil() as usize;
        Ok((0..=steps)
            .map(|k| self.sample(path, (k as f64 * dt).min(self.duration)))
            .collect())
    }
}

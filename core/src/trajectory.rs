//! RCCL-style trajectory generator: straight joint-space segments at constant velocity,
//! joined around each via point by a quartic transition (Paul 1979) that is continuous to
//! the second derivative.
//!
//! Timeline: the straight line of segment i passes P_{i−1} at t_{i−1} and P_i at t_i, with
//! t_0 = T_0 and t_i = t_{i−1} + τ_i. Before t_0 and after t_n the "segments" are at rest
//! at P_0 and P_n. Transition i occupies [t_i − T_i, t_i + T_i]; with s = (t − t_i)/T_i and
//! Δv = v_{i+1} − v_i its acceleration is the parabola
//!   q̈ = (3/4)·(Δv/T_i)·(1 − s²),
//! zero at both ends and peaking at (3/4)·|Δv|/T_i. (The paper prints 0.92 for this factor;
//! for a parabolic acceleration profile the exact value is 3/4, used here.) Integrating
//! twice from the incoming line gives
//!   q̇ = v_i + Δv·(3/4)·(s − s³/3 + 2/3),
//!   q  = P_i + v_i·(t − t_i) + Δv·T_i·(3/4)·(s²/2 − s⁴/12 + 2s/3 + 1/4),
//! which meets the outgoing line with equal position, velocity and (zero) acceleration at
//! s = 1, and misses the via point by (3/16)·|Δv|·T_i at s = 0.

use crate::msg::Plan;
use crate::{JOINTS, JointVec};

/// Desired motion at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Position, rad.
    pub q: JointVec,
    /// Velocity, rad/s.
    pub qd: JointVec,
    /// Acceleration, rad/s².
    pub qdd: JointVec,
    /// Segment i (1..n) whose nominal span [t_{i−1}, t_i) holds the instant; 0 before t_0,
    /// n + 1 from t_n on.
    pub segment: usize,
    /// The transition whose window holds the instant, if any.
    pub transition: Option<usize>,
}

/// A plan turned into a function of time.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    via: Vec<JointVec>,
    /// Segment velocities v_0..v_{n+1} (v_0 = v_{n+1} = 0).
    velocity: Vec<JointVec>,
    /// Via times t_0..t_n.
    via_time: Vec<f64>,
    half_width: Vec<f64>,
}

impl Trajectory {
    /// The trajectory of a plan (which must have passed [`crate::Message::validate`]).
    pub fn new(plan: &Plan) -> Trajectory {
        let n = plan.via.len() - 1;
        let mut velocity = vec![[0.0; JOINTS]; n + 2];
        for (i, v) in velocity.iter_mut().enumerate().take(n + 1).skip(1) {
            let dq = plan.displacement(i);
            let tau = plan.segment_times[i - 1];
            *v = std::array::from_fn(|j| dq[j] / tau);
        }
        let mut via_time = Vec::with_capacity(n + 1);
        let mut t = plan.transition_times[0];
        via_time.push(t);
        for tau in &plan.segment_times {
            t += tau;
            via_time.push(t);
        }
        Trajectory {
            via: plan.via.clone(),
            velocity,
            via_time,
            half_width: plan.transition_times.clone(),
        }
    }

    /// Number of segments n.
    pub fn segments(&self) -> usize {
        self.via.len() - 1
    }

    /// Total time p_tot = t_n + T_n, s.
    pub fn duration(&self) -> f64 {
        self.via_time[self.segments()] + self.half_width[self.segments()]
    }

    /// Via time t_i, s.
    pub fn via_time(&self, i: usize) -> f64 {
        self.via_time[i]
    }

    /// Window [t_i − T_i, t_i + T_i] of transition i, s.
    pub fn transition_window(&self, i: usize) -> (f64, f64) {
        (
            self.via_time[i] - self.half_width[i],
            self.via_time[i] + self.half_width[i],
        )
    }

    /// Constant-velocity part [t_{i−1} + T_{i−1}, t_i − T_i] of segment i (1-based), s.
    pub fn cruise_window(&self, i: usize) -> (f64, f64) {
        (self.transition_window(i - 1).1, self.transition_window(i).0)
    }

    /// The windows where the trajectory rests exactly (q̇ = 0), merged and sorted: the
    /// cruise of every zero-length segment and every transition between two of them or
    /// between one and the rest before or after the motion.
    pub fn rest_windows(&self) -> Vec<(f64, f64)> {
        let n = self.segments();
        let still = |i: usize| self.velocity[i].iter().all(|v| *v == 0.0);
        let mut windows: Vec<(f64, f64)> = (1..=n)
            .filter(|&i| still(i))
            .map(|i| self.cruise_window(i))
            .chain(
                (0..=n)
                    .filter(|&i| still(i) && still(i + 1))
                    .map(|i| self.transition_window(i)),
            )
            .collect();
        windows.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut merged: Vec<(f64, f64)> = Vec::with_capacity(windows.len());
        for (a, b) in windows {
            match merged.last_mut() {
                Some(last) if a <= last.1 + 1e-12 => last.1 = last.1.max(b),
                _ => merged.push((a, b)),
            }
        }
        merged
    }

    /// Velocity change Δv = v_{i+1} − v_i across transition i.
    fn delta_v(&self, i: usize) -> JointVec {
        std::array::from_fn(|j| self.velocity[i + 1][j] - self.velocity[i][j])
    }

    /// Analytic peak |q̈| of transition i: (3/4)·|Δv|/T_i.
    pub fn peak_acceleration(&self, i: usize) -> JointVec {
        self.delta_v(i)
            .map(|dv| 0.75 * dv.abs() / self.half_width[i])
    }

    /// Distance by which transition i misses via point P_i: (3/16)·|Δv|·T_i.
    pub fn via_miss(&self, i: usize) -> JointVec {
        self.delta_v(i)
            .map(|dv| 3.0 / 16.0 * dv.abs() * self.half_width[i])
    }

    /// Desired motion at time `t` since the start (clamped to [0, p_tot]).
    pub fn sample(&self, t: f64) -> Sample {
        let n = self.segments();
        // NaN counts as the start (defence in depth: callers pass finite times).
        let t = if t.is_nan() {
            0.0
        } else {
            t.clamp(0.0, self.duration())
        };
        // k: first via time after t, so t_{k−1} ≤ t < t_k.
        let k = self.via_time.partition_point(|&tv| tv <= t);
        let segment = k;
        let transition = if k >= 1 && t <= self.via_time[k - 1] + self.half_width[k - 1] {
            Some(k - 1)
        } else if k <= n && t >= self.via_time[k] - self.half_width[k] {
            Some(k)
        } else {
            None
        };
        match transition {
            Some(i) => self.blend(i, t, segment),
            None => {
                // Constant velocity on segment k (1..n): the line through P_{k−1} at t_{k−1}.
                let v = self.velocity[k];
                let dt = t - self.via_time[k - 1];
                Sample {
                    q: std::array::from_fn(|j| self.via[k - 1][j] + v[j] * dt),
                    qd: v,
                    qdd: [0.0; JOINTS],
                    segment,
                    transition: None,
                }
            }
        }
    }

    fn blend(&self, i: usize, t: f64, segment: usize) -> Sample {
        let half = self.half_width[i];
        let dt = t - self.via_time[i];
        let s = dt / half;
        let (s2, s3) = (s * s, s * s * s);
        let v_in = self.velocity[i];
        let dv = self.delta_v(i);
        let pos = 0.75 * (s2 / 2.0 - s2 * s2 / 12.0 + 2.0 * s / 3.0 + 0.25);
        let vel = 0.75 * (s - s3 / 3.0 + 2.0 / 3.0);
        let acc = 0.75 * (1.0 - s2) / half;
        Sample {
            q: std::array::from_fn(|j| self.via[i][j] + v_in[j] * dt + dv[j] * half * pos),
            qd: std::array::from_fn(|j| v_in[j] + dv[j] * vel),
            qdd: std::array::from_fn(|j| dv[j] * acc),
            segment,
            transition: Some(i),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Message;

    fn plan() -> Plan {
        let mut a = [0.0; JOINTS];
        let mut b = [0.0; JOINTS];
        let mut c = [0.0; JOINTS];
        for j in 0..JOINTS {
            a[j] = 0.1 * j as f64;
            b[j] = a[j] + 0.6 - 0.15 * j as f64;
            c[j] = b[j] - 0.4 + 0.1 * j as f64;
        }
        Plan {
            schema: Plan::VERSION,
            run_id: 1,
            via: vec![a, b, c, b],
            segment_times: vec![1.2, 0.9, 1.5],
            transition_times: vec![0.4, 0.3, 0.35, 0.5],
            payload: [0.0; 2],
            tcp_path: None,
            constraints: Vec::new(),
            timing: None,
            label: String::new(),
        }
    }

    #[test]
    fn total_time_and_rest_at_both_ends() {
        let p = plan();
        let traj = Trajectory::new(&p);
        assert!((traj.duration() - p.p_tot()).abs() < 1e-12);
        assert!((p.p_tot() - (0.4 + 1.2 + 0.9 + 1.5 + 0.5)).abs() < 1e-12);
        let start = traj.sample(0.0);
        let end = traj.sample(traj.duration());
        for j in 0..JOINTS {
            assert!((start.q[j] - p.via[0][j]).abs() < 1e-12 && start.qd[j].abs() < 1e-12);
            assert!((end.q[j] - p.via[3][j]).abs() < 1e-12 && end.qd[j].abs() < 1e-12);
        }
    }

    #[test]
    fn continuous_to_the_second_derivative_at_every_junction() {
        let traj = Trajectory::new(&plan());
        let eps = 1e-9;
        for i in 0..=traj.segments() {
            let (a, b) = traj.transition_window(i);
            for t in [a, b] {
                let (l, r) = (traj.sample(t - eps), traj.sample(t + eps));
                for j in 0..JOINTS {
                    assert!((l.q[j] - r.q[j]).abs() < 1e-8, "q jump at {t}");
                    assert!((l.qd[j] - r.qd[j]).abs() < 1e-7, "q̇ jump at {t}");
                    assert!((l.qdd[j] - r.qdd[j]).abs() < 1e-6, "q̈ jump at {t}");
                }
            }
        }
        // The derivatives are those of q: central differences over the whole path.
        let h = 1e-5;
        let mut t = h;
        while t < traj.duration() - h {
            let (m, c, p) = (traj.sample(t - h), traj.sample(t), traj.sample(t + h));
            for j in 0..JOINTS {
                assert!(
                    ((p.q[j] - m.q[j]) / (2.0 * h) - c.qd[j]).abs() < 1e-6,
                    "q̇ at {t}"
                );
                assert!(
                    ((p.qd[j] - m.qd[j]) / (2.0 * h) - c.qdd[j]).abs() < 1e-4,
                    "q̈ at {t}"
                );
            }
            t += 0.0013;
        }
    }

    #[test]
    fn analytic_peak_acceleration_and_via_miss_match_samples() {
        let p = plan();
        let traj = Trajectory::new(&p);
        for i in 0..=traj.segments() {
            let (a, b) = traj.transition_window(i);
            let mut peak = [0.0f64; JOINTS];
            for step in 0..=2000 {
                let s = traj.sample(a + (b - a) * step as f64 / 2000.0);
                for j in 0..JOINTS {
                    peak[j] = peak[j].max(s.qdd[j].abs());
                }
            }
            let at_via = traj.sample(traj.via_time(i));
            let (want_peak, want_miss) = (traj.peak_acceleration(i), traj.via_miss(i));
            for j in 0..JOINTS {
                assert!((peak[j] - want_peak[j]).abs() < 1e-9 * (1.0 + want_peak[j]));
                let miss = (at_via.q[j] - p.via[i][j]).abs();
                assert!((miss - want_miss[j]).abs() < 1e-12, "via {i} joint {j}");
            }
        }
    }

    #[test]
    fn constant_velocity_between_transitions() {
        let p = plan();
        let traj = Trajectory::new(&p);
        let (a, b) = traj.cruise_window(2);
        let s = traj.sample(0.5 * (a + b));
        assert_eq!(s.transition, None);
        assert_eq!(s.segment, 2);
        let dq = p.displacement(2);
        for j in 0..JOINTS {
            assert!((s.qd[j] - dq[j] / 0.9).abs() < 1e-12);
            assert_eq!(s.qdd[j], 0.0);
        }
    }
}

//! From a time-optimal profile to a timing a controller can follow.
//!
//! The time-optimal profile is bang-bang: its path acceleration s̈ jumps from the largest to
//! the smallest admissible value, so the drives' currents would have to step by twice their
//! limit within one control period. No drive does that: the current lags, the joint
//! controllers make up the tracking error with current beyond the plan, and the limit
//! monitor trips or the run ends over a limit (measured on the B-shape while this was built:
//! 1.11 × D_limit with the profile as it is). So the executed timing averages the joints' speed along the path,
//! σ̇ = |q̇| = |q′|·ṡ, over a window W = [`SMOOTHING_WINDOW`] in time, piece by piece between
//! the path's stops:
//!   σ̇_f(t) = (1/W)·∫_{t−W/2}^{t+W/2} σ̇(τ) dτ,
//! which keeps the arc length of each piece (it lasts W longer), makes the acceleration
//! continuous, and keeps the stops. The path parameter follows from the smoothed arc length
//! through the profile's own σ(s), its speed ṡ by central differences in time. (Averaging ṡ
//! itself would not do: near a stop q′ vanishes and ṡ grows without bound while the joints
//! barely move.) The average may exceed a limit where the profile dipped, so each piece is
//! then slowed down uniformly, ṡ → λ·ṡ (s̈ → λ²·s̈), with the largest λ ≤ 1 at which every
//! limit holds with the margin at every sample.

use octotwin_core::dynamics::RobotModel;
use octotwin_core::msg::PathTiming;
use octotwin_core::robot::{JOINTS, JointVec, Robot};

use crate::path::Path;
use crate::profile::Profile;
use crate::{Limits, ToppError};

/// Width W of the moving average of the path speed, s.
pub const SMOOTHING_WINDOW: f64 = 0.01;
/// Sampling step of the smoothed timing, s.
const STEP: f64 = 5e-4;

/// The executable timing of `profile` on `path` (see the module docs) and the largest
/// slow-down it needed (the smallest λ of its pieces).
pub fn executable_timing(
    robot: &Robot,
    payload: [f64; 2],
    path: &Path,
    profile: &Profile,
    limits: &Limits,
) -> Result<(PathTiming, f64), ToppError> {
    let check = Checker::new(robot, payload, path, limits);
    let start = |i: usize| PathTiming {
        s: vec![path.s()[i]],
        sd: vec![0.0],
    };
    let mut timing = start(0);
    let mut slowest: f64 = 1.0;
    for (a, b) in moving_pieces(path) {
        let mut piece = start(a);
        smooth_piece(path, profile, a, b, &mut piece);
        // Pieces start and end at rest: each is slowed down on its own.
        let lambda = slow_down(|l| check.worst(&piece, l));
        slowest = slowest.min(lambda);
        if timing.s.last().is_some_and(|s| *s < piece.s[0]) {
            // A dwell: the path rests from the last point to this piece's start.
            timing.s.push(piece.s[0]);
            timing.sd.push(0.0);
        }
        timing.s.extend_from_slice(&piece.s[1..]);
        timing.sd.extend(piece.sd[1..].iter().map(|v| v * lambda));
    }
    let end = path.s()[path.len() - 1];
    if timing.s.last().is_some_and(|s| *s < end) {
        // The path ends in a dwell: rest there to its end.
        timing.s.push(end);
        timing.sd.push(0.0);
    }
    Ok((timing, slowest))
}

/// Grid index ranges [a, b] between consecutive stops, dwells left out.
fn moving_pieces(path: &Path) -> Vec<(usize, usize)> {
    let stops: Vec<usize> = (0..path.len()).filter(|&i| path.is_stop(i)).collect();
    stops
        .windows(2)
        .filter(|w| !(w[1] == w[0] + 1 && path.is_dwell(w[0])))
        .map(|w| (w[0], w[1]))
        .collect()
}

/// Appends the smoothed piece between stops `a` and `b` to `timing`, whose last point is
/// the stop at `a`.
fn smooth_piece(path: &Path, profile: &Profile, a: usize, b: usize, timing: &mut PathTiming) {
    let (ta, tb) = (profile.time[a], profile.time[b]);
    let (sa, sb) = (path.s()[a], path.s()[b]);
    let k = ((tb - ta) / STEP).ceil().max(2.0) as usize;
    let dt = (tb - ta) / k as f64;
    // The profile in time: parameter s and joint-space speed σ̇ = |q′|·ṡ, and the arc length
    // σ(t) travelled (trapezoid rule), which maps σ back to s.
    let (mut along, mut speed) = (Vec::with_capacity(k + 1), Vec::with_capacity(k + 1));
    for m in 0..=k {
        let p = profile.sample(path, ta + m as f64 * dt);
        along.push(p.s);
        speed.push(norm(&p.qd));
    }
    speed[0] = 0.0;
    speed[k] = 0.0;
    let arc = cumulative(&speed, dt);
    let filtered = moving_average(
        &speed,
        ((0.5 * SMOOTHING_WINDOW / dt).round() as usize).max(1),
    );
    let mut filtered_arc = cumulative(&filtered, dt);
    let scale = arc[k] / filtered_arc[filtered_arc.len() - 1];
    filtered_arc.iter_mut().for_each(|v| *v *= scale);
    // The smoothed arc length mapped back to the parameter, and the path speed by central
    // differences in time: near a stop |q′| vanishes and σ̇/|q′| is ill-conditioned, while
    // the differences stay consistent with the constant-s̈ intervals the controller follows.
    let last = filtered.len() - 1;
    let params: Vec<f64> = (0..=last)
        .map(|n| match n {
            0 => sa,
            n if n == last => sb,
            n => parameter_at(&arc, &along, filtered_arc[n]).clamp(sa, sb),
        })
        .collect();
    for n in 1..=last {
        let sd = if n == last {
            0.0
        } else {
            (params[n + 1] - params[n - 1]) / (2.0 * dt)
        };
        timing.s.push(params[n]);
        timing.sd.push(sd);
    }
    dedup_tail(timing);
}

/// Euclidean norm of a joint vector.
fn norm(v: &JointVec) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Running trapezoid integral of samples `v` spaced `dt`, starting at 0.
fn cumulative(v: &[f64], dt: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(v.len());
    out.push(0.0);
    for w in v.windows(2) {
        let last = out[out.len() - 1];
        out.push(last + 0.5 * (w[0] + w[1]) * dt);
    }
    out
}

/// Centred moving average over 2·half + 1 samples of `v` padded with zeros on both sides:
/// `v.len() + 2·half` values, the support widened by `half` samples at each end.
fn moving_average(v: &[f64], half: usize) -> Vec<f64> {
    let at = |m: isize| {
        usize::try_from(m)
            .ok()
            .and_then(|m| v.get(m))
            .copied()
            .unwrap_or(0.0)
    };
    let h = half as isize;
    let width = (2 * half + 1) as f64;
    let mut sum: f64 = (-2 * h..=0).map(at).sum();
    let mut out = Vec::with_capacity(v.len() + 2 * half);
    for centre in -h..(v.len() as isize + h) {
        out.push(sum / width);
        sum += at(centre + h + 1) - at(centre - h);
    }
    out
}

/// The parameter where the arc length reaches `target` (linear between samples).
fn parameter_at(arc: &[f64], along: &[f64], target: f64) -> f64 {
    let m = arc.partition_point(|v| *v < target).clamp(1, arc.len() - 1);
    let (a0, a1) = (arc[m - 1], arc[m]);
    let f = if a1 > a0 {
        ((target - a0) / (a1 - a0)).clamp(0.0, 1.0)
    } else {
        1.0
    };
    along[m - 1] + f * (along[m] - along[m - 1])
}

/// Drops grid points that do not advance (rounding at the piece's end).
fn dedup_tail(timing: &mut PathTiming) {
    let mut k = 1;
    while k < timing.s.len() {
        if timing.s[k] <= timing.s[k - 1] {
            let sd = timing.sd[k].min(timing.sd[k - 1]);
            timing.s.remove(k);
            timing.sd[k - 1] = sd;
        } else {
            k += 1;
        }
    }
}

/// The largest λ in (0, 1] with `worst(λ)` ≤ 1 (bisection; worst grows with λ).
fn slow_down(worst: impl Fn(f64) -> f64) -> f64 {
    if worst(1.0) <= 1.0 {
        return 1.0;
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        if worst(mid) <= 1.0 {
            lo = mid
        } else {
            hi = mid
        }
    }
    lo
}

/// The limits with the margin at any point of a timing.
struct Checker<'a> {
    robot: &'a Robot,
    model: RobotModel,
    payload: [f64; 2],
    path: &'a Path,
    limits: &'a Limits,
}

impl<'a> Checker<'a> {
    fn new(robot: &'a Robot, payload: [f64; 2], path: &'a Path, limits: &'a Limits) -> Self {
        Checker {
            robot,
            model: RobotModel::new(robot),
            payload,
            path,
            limits,
        }
    }

    /// Worst ratio to its limit (with the margin) of current, velocity, voltage and path
    /// speed cap over every interval end of `timing` with speeds scaled by λ.
    fn worst(&self, timing: &PathTiming, lambda: f64) -> f64 {
        let mut worst: f64 = 0.0;
        for k in 0..timing.s.len() - 1 {
            let (s0, s1) = (timing.s[k], timing.s[k + 1]);
            let (v0, v1) = (lambda * timing.sd[k], lambda * timing.sd[k + 1]);
            let u = (v1 * v1 - v0 * v0) / (2.0 * (s1 - s0));
            for (s, v) in [(s0, v0), (s1, v1)] {
                worst = worst.max(self.ratio(s, v, u));
            }
        }
        worst
    }

    fn ratio(&self, s: f64, sd: f64, sdd: f64) -> f64 {
        let grid = self.path.s();
        let i = grid.partition_point(|g| *g <= s).clamp(1, grid.len() - 1) - 1;
        let (q, dq, ddq) = self.path.eval(i, s);
        let qd: JointVec = std::array::from_fn(|j| dq[j] * sd);
        let qdd: JointVec = std::array::from_fn(|j| dq[j] * sdd + ddq[j] * sd * sd);
        let tau = self
            .model
            .terms(&q, &qd, &qdd, self.payload)
            .inverse_dynamics;
        let m = self.limits.scale();
        let cap = self.path.x_cap(i).min(self.path.x_cap(i + 1));
        let mut worst = if cap.is_finite() { sd * sd / cap } else { 0.0 };
        for j in 0..JOINTS {
            let d = &self.robot.drives[j];
            let friction = d.viscous * qd[j] + d.coulomb * qd[j].signum() * f64::from(qd[j] != 0.0);
            let current = (tau[j] + friction) / d.torque_per_amp();
            let volt = d.resistance * current + d.kb * d.gear * qd[j];
            let i_max = m * self.limits.current_scale[j] * d.current_limit;
            worst = worst
                .max(current.abs() / i_max)
                .max(qd[j].abs() / (m * self.robot.limits[j].velocity));
            if self.limits.voltage {
                worst = worst.max(volt.abs() / (m * self.robot.electronics.bus_voltage));
            }
        }
        worst
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time_optimal;

    fn elbow_move() -> (Robot, octotwin_core::msg::Plan) {
        let robot = Robot::reference();
        let home = [0.1, 0.3, -0.6, 0.4, -0.1, 0.3, -0.6, 0.4];
        let mut out = home;
        out[2] += 1.5;
        let text = format!("{{\"via\": [{home:?}, {out:?}]}}");
        let plan = octotwin_core::tasks::from_json(&robot, &text).unwrap().plan;
        (robot, plan)
    }

    #[test]
    fn smoothing_a_single_move_costs_little_and_keeps_every_limit() {
        let (robot, plan) = elbow_move();
        let limits = Limits::default();
        let (path, profile) = time_optimal(&robot, &plan, &limits, 1000).unwrap();
        let (timing, lambda) =
            executable_timing(&robot, plan.payload, &path, &profile, &limits).unwrap();
        // Independently of the checker: the motion the controller follows, sampled every
        // millisecond, within every current and velocity limit by the model.
        let timed = octotwin_core::msg::Plan {
            timing: Some(timing),
            ..plan.clone()
        };
        octotwin_core::Message::validate(&timed).unwrap();
        let motion = octotwin_core::motion::Motion::new(&timed);
        let model = RobotModel::new(&robot);
        let steps = (motion.duration() / 1e-3) as usize;
        let mut worst: f64 = 0.0;
        for k in 0..=steps {
            let d = motion.sample(k as f64 * 1e-3);
            let tau = model
                .terms(&d.q, &d.qd, &d.qdd, plan.payload)
                .inverse_dynamics;
            for j in 0..JOINTS {
                let drive = &robot.drives[j];
                let friction = drive.viscous * d.qd[j] + drive.coulomb * d.qd[j].signum();
                let current = (tau[j] + friction) / drive.torque_per_amp();
                worst = worst
                    .max(current.abs() / drive.current_limit)
                    .max(d.qd[j].abs() / robot.limits[j].velocity);
            }
        }
        println!(
            "λ {lambda}, worst ratio {worst} at 1 kHz, {} s",
            motion.duration()
        );
        assert!(worst <= 1.0, "worst ratio {worst}");
        assert!(lambda >= 0.95, "λ = {lambda}");
    }
}

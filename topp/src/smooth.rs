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
//! which keeps the arc length of each piece, makes the acceleration continuous, and keeps
//! the stops. Where a piece leaves or reaches a stop the window is narrower, W_e =
//! [`END_WINDOW`], and opens out to W as the piece moves off (the current steps there by one
//! limit at most, at no speed), so each piece lasts W_e longer, not W. The path parameter follows from the smoothed arc length
//! through the profile's own σ(s), its speed ṡ by central differences in time. (Averaging ṡ
//! itself would not do: near a stop q′ vanishes and ṡ grows without bound while the joints
//! barely move.) The average may exceed a limit where the profile dipped: there the profile
//! is parameterised again with local speed caps ([`crate::timed_plan`]) until its smoothed
//! timing holds every limit, and what is left (nothing on the tasks' paths) slows each piece
//! down uniformly, ṡ → λ·ṡ (s̈ → λ²·s̈), with the largest λ ≤ 1 at which every limit holds
//! with the margin at every sample.

use octotwin_core::dynamics::RobotModel;
use octotwin_core::msg::PathTiming;
use octotwin_core::robot::{JOINTS, JointVec, Robot};

use crate::path::Path;
use crate::profile::Profile;
use crate::{Limits, ToppError};

/// Width W of the moving average of the path speed, s.
/// Three control periods: the joint controllers hold each current for one period and
/// feed forward the motion at its middle, so a current that ramps over a few periods is
/// followed (the mid-period value of a ramp is its mean), while a step within one is not
/// (measured on the B-shape, the peg and the repeatability task: 2 ms leaves a first run
/// over a limit where the profile meets the velocity limit, each millisecond more costs
/// about 0.6 % of the duration, every piece lasting W longer).
pub const SMOOTHING_WINDOW: f64 = 3.0 * octotwin_core::CONTROL_PERIOD;
/// Width of the average where a piece starts from and ends at rest, s: one control period.
/// There the current steps by at most one limit (from the static current to full
/// acceleration), at no speed, so no voltage is needed for it, and the window opens from
/// this width to [`SMOOTHING_WINDOW`] as the piece moves off; each piece then lasts one
/// period longer instead of three (measured on the paper rule's B-shape, ten stops: its
/// first run 2.2 % above the bound instead of 3.1 %, its peak current 0.982 of the limit
/// instead of 0.991; two periods gained 0.05 %, as the local caps then slowed the corners).
pub const END_WINDOW: f64 = octotwin_core::CONTROL_PERIOD;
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
    executable_timing_on(&[(robot, payload)], path, profile, limits)
}

/// [`executable_timing`] within the limits on every plant (robot, payload) of `plants`.
pub(crate) fn executable_timing_on(
    plants: &[(&Robot, [f64; 2])],
    path: &Path,
    profile: &Profile,
    limits: &Limits,
) -> Result<(PathTiming, f64), ToppError> {
    let check = Checker::new(plants, path, limits);
    let mut timing = PathTiming {
        s: vec![path.s()[0]],
        sd: vec![0.0],
    };
    let mut slowest: f64 = 1.0;
    for piece in smoothed_pieces(path, profile) {
        // Pieces start and end at rest: each is slowed down on its own.
        let lambda = slow_down(|l| check.worst(&piece, l));
        slowest = slowest.min(lambda);
        append(&mut timing, &piece, lambda);
    }
    let end = path.s()[path.len() - 1];
    if timing.s.last().is_some_and(|s| *s < end) {
        // The path ends in a dwell: rest there to its end.
        timing.s.push(end);
        timing.sd.push(0.0);
    }
    Ok((timing, slowest))
}

/// Appends `piece` (which starts at rest) with its speeds scaled by `lambda` to `timing`.
fn append(timing: &mut PathTiming, piece: &PathTiming, lambda: f64) {
    if timing.s.last().is_some_and(|s| *s < piece.s[0]) {
        // A dwell: the path rests from the last point to this piece's start.
        timing.s.push(piece.s[0]);
        timing.sd.push(0.0);
    }
    timing.s.extend_from_slice(&piece.s[1..]);
    timing.sd.extend(piece.sd[1..].iter().map(|v| v * lambda));
}

/// Each moving piece of `profile` smoothed ([`smooth_piece`]), unscaled.
fn smoothed_pieces(path: &Path, profile: &Profile) -> Vec<PathTiming> {
    moving_pieces(path)
        .into_iter()
        .map(|(a, b)| {
            let mut piece = PathTiming {
                s: vec![path.s()[a]],
                sd: vec![0.0],
            };
            smooth_piece(path, profile, a, b, &mut piece);
            piece
        })
        .collect()
}

/// The worst ratio to its limit (with the margin) that the smoothed `profile` reaches in
/// each grid interval of `path` (0 where it reaches none: dwells).
pub(crate) fn smoothed_excess(
    plants: &[(&Robot, [f64; 2])],
    path: &Path,
    profile: &Profile,
    limits: &Limits,
) -> Vec<f64> {
    let check = Checker::new(plants, path, limits);
    let mut worst = vec![0.0f64; path.len() - 1];
    for piece in smoothed_pieces(path, profile) {
        for (s, ratio) in check.ratios(&piece, 1.0) {
            let i = check.interval(s);
            worst[i] = worst[i].max(ratio);
        }
    }
    worst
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
    let samples = |width: f64| ((0.5 * width / dt).round() as usize).max(1);
    let half = samples(SMOOTHING_WINDOW);
    let filtered = moving_average(&speed, half, samples(END_WINDOW).min(half));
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

/// Centred moving average of `v` padded with zeros: `v.len() + 2·end` values, the support
/// widened by `end` ≤ `half` samples at each end. Output n averages the 2·h_n + 1 samples
/// around its centre n − end, h_n = min(half, end + distance of n to the nearer end): the
/// full window inside, a narrower one that opens out of each end.
fn moving_average(v: &[f64], half: usize, end: usize) -> Vec<f64> {
    let at = |m: isize| {
        usize::try_from(m)
            .ok()
            .and_then(|m| v.get(m))
            .copied()
            .unwrap_or(0.0)
    };
    let len = v.len() + 2 * end;
    (0..len)
        .map(|n| {
            let h = half.min(end + n.min(len - 1 - n)) as isize;
            let centre = n as isize - end as isize;
            (centre - h..=centre + h).map(at).sum::<f64>() / (2 * h + 1) as f64
        })
        .collect()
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

/// The limits with the margin at any point of a timing, on every plant.
struct Checker<'a> {
    plants: Vec<(&'a Robot, RobotModel, [f64; 2])>,
    path: &'a Path,
    limits: &'a Limits,
}

impl<'a> Checker<'a> {
    fn new(plants: &[(&'a Robot, [f64; 2])], path: &'a Path, limits: &'a Limits) -> Self {
        Checker {
            plants: plants
                .iter()
                .map(|&(robot, payload)| (robot, RobotModel::new(robot), payload))
                .collect(),
            path,
            limits,
        }
    }

    /// Worst ratio to its limit (with the margin) of current, velocity, voltage and path
    /// speed cap over every interval end of `timing` with speeds scaled by λ.
    fn worst(&self, timing: &PathTiming, lambda: f64) -> f64 {
        self.ratios(timing, lambda)
            .map(|(_, r)| r)
            .fold(0.0, f64::max)
    }

    /// (s, worst ratio) at both ends of every interval of `timing`, speeds scaled by λ.
    fn ratios<'t>(
        &'t self,
        timing: &'t PathTiming,
        lambda: f64,
    ) -> impl Iterator<Item = (f64, f64)> + 't {
        (0..timing.s.len() - 1).flat_map(move |k| {
            let (s0, s1) = (timing.s[k], timing.s[k + 1]);
            let (v0, v1) = (lambda * timing.sd[k], lambda * timing.sd[k + 1]);
            let u = (v1 * v1 - v0 * v0) / (2.0 * (s1 - s0));
            [(s0, self.ratio(s0, v0, u)), (s1, self.ratio(s1, v1, u))]
        })
    }

    /// The grid interval of the path holding `s`.
    fn interval(&self, s: f64) -> usize {
        let grid = self.path.s();
        grid.partition_point(|g| *g <= s).clamp(1, grid.len() - 1) - 1
    }

    fn ratio(&self, s: f64, sd: f64, sdd: f64) -> f64 {
        let i = self.interval(s);
        let (q, dq, ddq) = self.path.eval(i, s);
        let qd: JointVec = std::array::from_fn(|j| dq[j] * sd);
        let qdd: JointVec = std::array::from_fn(|j| dq[j] * sdd + ddq[j] * sd * sd);
        let m = self.limits.scale();
        let cap = self.path.x_cap(i).min(self.path.x_cap(i + 1));
        let mut worst = if cap.is_finite() { sd * sd / cap } else { 0.0 };
        for (robot, model, payload) in &self.plants {
            let tau = model.terms(&q, &qd, &qdd, *payload).inverse_dynamics;
            for j in 0..JOINTS {
                let d = &robot.drives[j];
                let friction =
                    d.viscous * qd[j] + d.coulomb * qd[j].signum() * f64::from(qd[j] != 0.0);
                let current = (tau[j] + friction) / d.torque_per_amp();
                let volt = d.resistance * current + d.kb * d.gear * qd[j];
                let i_max = m * self.limits.current_scale[j] * d.current_limit;
                worst = worst
                    .max(current.abs() / i_max)
                    .max(qd[j].abs() / (m * robot.limits[j].velocity));
                if self.limits.voltage {
                    worst = worst.max(volt.abs() / (m * robot.electronics.bus_voltage));
                }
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

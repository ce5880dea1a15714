//! Geometric joint paths q(s) sampled on the parameterisation grid.

use octotwin_core::Message;
use octotwin_core::cartesian::tcp_speed;
use octotwin_core::msg::Plan;
use octotwin_core::robot::{JOINTS, JointVec, Robot};
use octotwin_core::trajectory::Trajectory;
use octotwin_core::tuning::TCP_SPEED_MARGIN;

use crate::ToppError;

/// |q′| below this fraction of the path's largest |q′| counts as zero (a stop).
const STOP_TOLERANCE: f64 = 1e-9;
/// Fewest grid intervals given to one moving piece of a plan.
const MIN_PIECE_INTERVALS: usize = 4;
/// Grid intervals inside each transition window of a plan.
const TRANSITION_INTERVALS: usize = 4;

/// A joint path sampled on a grid s_0 < … < s_N: positions q, first and second derivatives
/// q′ = dq/ds and q″ = d²q/ds². The samples are the parameterisation grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Path {
    s: Vec<f64>,
    q: Vec<JointVec>,
    dq: Vec<JointVec>,
    ddq: Vec<JointVec>,
    stop: Vec<bool>,
    /// Largest x = ṡ² allowed at each grid point by limits outside the joints (TCP speed).
    x_cap: Vec<f64>,
}

fn check_finite(what: &'static str, v: &[JointVec]) -> Result<(), ToppError> {
    match v.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
        Some(index) => Err(ToppError::NonFinite { what, index }),
        None => Ok(()),
    }
}

impl Path {
    /// A path from samples (s_k, q(s_k), q′(s_k), q″(s_k)). Refused: fewer than two points,
    /// mismatched lengths, NaN or infinity, s not strictly increasing, a path that does not
    /// move, and a motion between two adjacent stops (points with q′ = 0) with no grid point
    /// inside it.
    pub fn from_samples(
        s: Vec<f64>,
        q: Vec<JointVec>,
        dq: Vec<JointVec>,
        ddq: Vec<JointVec>,
    ) -> Result<Path, ToppError> {
        let n = s.len();
        if n != q.len() || n != dq.len() || n != ddq.len() {
            return Err(ToppError::LengthMismatch {
                s: n,
                q: q.len(),
                dq: dq.len(),
                ddq: ddq.len(),
            });
        }
        if n < 2 {
            return Err(ToppError::TooFewPoints(n));
        }
        if let Some(index) = s.iter().position(|v| !v.is_finite()) {
            return Err(ToppError::NonFinite { what: "s", index });
        }
        check_finite("q", &q)?;
        check_finite("q′", &dq)?;
        check_finite("q″", &ddq)?;
        if let Some(k) = s.windows(2).position(|w| w[1] <= w[0]) {
            return Err(ToppError::NotIncreasing {
                index: k + 1,
                value: s[k + 1],
                previous: s[k],
            });
        }
        let stop = stops(&q, &dq)?;
        let path = Path {
            x_cap: vec![f64::INFINITY; n],
            s,
            q,
            dq,
            ddq,
            stop,
        };
        path.check_resolved()?;
        Ok(path)
    }

    /// Every pair of adjacent stops must enclose no motion: the path may only dwell there.
    fn check_resolved(&self) -> Result<(), ToppError> {
        let scale = self.q.iter().flatten().fold(1.0f64, |m, v| m.max(v.abs()));
        for i in 0..self.len() - 1 {
            let moved =
                (0..JOINTS).any(|j| (self.q[i + 1][j] - self.q[i][j]).abs() > 1e-12 * scale);
            if self.stop[i] && self.stop[i + 1] && moved {
                return Err(ToppError::UnresolvedMotion { index: i });
            }
        }
        Ok(())
    }

    /// The geometric path of an RCCL plan, parameterised by the plan's own time: s = t,
    /// q′ = q̇(t), q″ = q̈(t) from [`Trajectory::sample`] (C² by construction).
    ///
    /// The plan's stops are found analytically: rests before and after the motion, dwell
    /// segments (a repeated via point) and the transitions between two of them, and the instant
    /// inside a transition where every joint reverses together (v_{i+1} antiparallel to v_i).
    /// Each moving piece between stops gets grid intervals in proportion to its duration,
    /// `grid_points` in all (at least four per piece), and every transition window in motion
    /// four more intervals of its own, however short it is; a dwell is one grid interval
    /// between its two stops, so it keeps its duration in the parameterised profile.
    pub fn from_plan(plan: &Plan, grid_points: usize) -> Result<Path, ToppError> {
        plan.validate().map_err(ToppError::InvalidPlan)?;
        if grid_points < 2 {
            return Err(ToppError::TooFewPoints(grid_points));
        }
        let traj = Trajectory::new(plan);
        let pieces = moving_pieces(plan, &traj);
        let moving: f64 = pieces.iter().map(|(a, b)| b - a).sum();
        if pieces.is_empty() || moving <= 0.0 {
            return Err(ToppError::Stationary(
                "every via point of the plan is the same".into(),
            ));
        }
        let mut times = plan_grid(&pieces, moving, traj.duration(), grid_points);
        resolve_transitions(&traj, &mut times);
        let (mut s, mut q, mut dq, mut ddq) = (vec![], vec![], vec![], vec![]);
        for (t, rest) in times {
            let sample = traj.sample(t);
            s.push(t);
            q.push(sample.q);
            dq.push(if rest { [0.0; JOINTS] } else { sample.qd });
            ddq.push(sample.qdd);
        }
        Path::from_samples(s, q, dq, ddq)
    }

    /// The same path with the plan's TCP speed limits imposed at every grid point of a
    /// limited segment (the segment of the plan's own timing that holds the point): |J_v·q′|·ṡ
    /// ≤ (1 − [`TCP_SPEED_MARGIN`])·limit for both arms, the margin the optimiser plans TCP
    /// speeds with.
    pub fn with_tcp_speed_limits(mut self, robot: &Robot, plan: &Plan) -> Path {
        let traj = Trajectory::new(plan);
        for k in 0..self.len() {
            let Some(speed) = plan.tcp_speed_limit(traj.sample(self.s[k]).segment) else {
                continue;
            };
            let rate = tcp_speed(robot, &self.q[k], &self.dq[k]);
            if rate > 0.0 {
                let cap = (1.0 - TCP_SPEED_MARGIN) * speed / rate;
                self.x_cap[k] = self.x_cap[k].min(cap * cap);
            }
        }
        self
    }

    /// Lowers the largest x = ṡ² allowed at grid point i to `x` (if that is lower).
    pub(crate) fn cap(&mut self, i: usize, x: f64) {
        self.x_cap[i] = self.x_cap[i].min(x);
    }

    /// Largest x = ṡ² the path's own limits (TCP speed) allow at grid point i.
    pub fn x_cap(&self, i: usize) -> f64 {
        self.x_cap[i]
    }

    /// Number of grid points N + 1.
    pub fn len(&self) -> usize {
        self.s.len()
    }

    /// Always false: a path has at least two points.
    pub fn is_empty(&self) -> bool {
        self.s.is_empty()
    }

    /// Grid s_0..s_N.
    pub fn s(&self) -> &[f64] {
        &self.s
    }

    /// Position at grid point i, rad.
    pub fn q(&self, i: usize) -> &JointVec {
        &self.q[i]
    }

    /// q′ at grid point i.
    pub fn dq(&self, i: usize) -> &JointVec {
        &self.dq[i]
    }

    /// q″ at grid point i.
    pub fn ddq(&self, i: usize) -> &JointVec {
        &self.ddq[i]
    }

    /// Whether grid point i is a stop (q′ = 0 for every joint): the profile rests there.
    pub fn is_stop(&self, i: usize) -> bool {
        self.stop[i]
    }

    /// Whether the interval [s_i, s_{i+1}] is a dwell: both ends are stops.
    pub fn is_dwell(&self, i: usize) -> bool {
        self.stop[i] && self.stop[i + 1]
    }

    /// (q, q′, q″) at `s` inside interval i (s_i ≤ s ≤ s_{i+1}): the quintic Hermite
    /// polynomial matching q, q′, q″ at both ends, so the interpolant is C².
    pub fn eval(&self, i: usize, s: f64) -> (JointVec, JointVec, JointVec) {
        let h = self.s[i + 1] - self.s[i];
        let t = ((s - self.s[i]) / h).clamp(0.0, 1.0);
        let (mut q, mut dq, mut ddq) = ([0.0; JOINTS], [0.0; JOINTS], [0.0; JOINTS]);
        for j in 0..JOINTS {
            let (p0, p1) = (self.q[i][j], self.q[i + 1][j]);
            let (v0, v1) = (h * self.dq[i][j], h * self.dq[i + 1][j]);
            let (a0, a1) = (h * h * self.ddq[i][j], h * h * self.ddq[i + 1][j]);
            let d = p1 - p0;
            // q(t) = Σ c_k t^k with the quintic Hermite coefficients.
            let c = [
                p0,
                v0,
                0.5 * a0,
                10.0 * d - 6.0 * v0 - 4.0 * v1 - 1.5 * a0 + 0.5 * a1,
                -15.0 * d + 8.0 * v0 + 7.0 * v1 + 1.5 * a0 - a1,
                6.0 * d - 3.0 * v0 - 3.0 * v1 - 0.5 * a0 + 0.5 * a1,
            ];
            q[j] = c.iter().rev().fold(0.0, |acc, ck| acc * t + ck);
            let d1 = [c[1], 2.0 * c[2], 3.0 * c[3], 4.0 * c[4], 5.0 * c[5]];
            dq[j] = d1.iter().rev().fold(0.0, |acc, ck| acc * t + ck) / h;
            let d2 = [2.0 * c[2], 6.0 * c[3], 12.0 * c[4], 20.0 * c[5]];
            ddq[j] = d2.iter().rev().fold(0.0, |acc, ck| acc * t + ck) / (h * h);
        }
        (q, dq, ddq)
    }
}

/// Which grid points are stops; refuses a path that never moves.
fn stops(q: &[JointVec], dq: &[JointVec]) -> Result<Vec<bool>, ToppError> {
    let peak = |v: &JointVec| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let scale = dq.iter().map(peak).fold(0.0, f64::max);
    let first = q[0];
    let moves = q.iter().any(|p| p != &first);
    if scale == 0.0 || !moves {
        let what = if moves {
            "q′ is zero everywhere"
        } else {
            "q is the same at every grid point"
        };
        return Err(ToppError::Stationary(what.into()));
    }
    Ok(dq
        .iter()
        .map(|v| peak(v) <= STOP_TOLERANCE * scale)
        .collect())
}

/// Segment velocities v_0..v_{n+1} of a plan (rest before and after).
fn segment_velocities(plan: &Plan) -> Vec<JointVec> {
    let n = plan.via.len() - 1;
    let mut v = vec![[0.0; JOINTS]; n + 2];
    for i in 1..=n {
        let dq = plan.displacement(i);
        v[i] = dq.map(|d| d / plan.segment_times[i - 1]);
    }
    v
}

/// The plan's time intervals of motion, between its merged rests.
fn moving_pieces(plan: &Plan, traj: &Trajectory) -> Vec<(f64, f64)> {
    let v = segment_velocities(plan);
    let n = traj.segments();
    let zero = |w: &JointVec| w.iter().all(|x| *x == 0.0);
    let mut rests = vec![(0.0, 0.0), (traj.duration(), traj.duration())];
    for i in 1..=n {
        if zero(&v[i]) {
            rests.push(traj.cruise_window(i));
        }
    }
    for i in 0..=n {
        if zero(&v[i]) && zero(&v[i + 1]) {
            rests.push(traj.transition_window(i));
        } else if let Some(sigma) = reversal(&v[i], &v[i + 1]) {
            let (a, b) = traj.transition_window(i);
            let t = 0.5 * (a + b) + sigma * 0.5 * (b - a);
            rests.push((t, t));
        }
    }
    rests.sort_by(|x, y| x.0.total_cmp(&y.0));
    let eps = 1e-12 * traj.duration().max(1.0);
    let mut pieces = Vec::new();
    let mut end = rests[0].1;
    for &(a, b) in &rests[1..] {
        if a > end + eps {
            pieces.push((end, a));
        }
        end = end.max(b);
    }
    pieces
}

/// Where inside a transition from v_in to v_out every joint's velocity vanishes at once
/// (v_out antiparallel to v_in), as σ ∈ (−1, 1): q̇ = v_in + Δv·G(σ) with
/// G(σ) = (3/4)(σ − σ³/3 + 2/3) increasing from 0 to 1, so G(σ) = −(v_in·Δv)/|Δv|².
fn reversal(v_in: &JointVec, v_out: &JointVec) -> Option<f64> {
    let dv: JointVec = std::array::from_fn(|j| v_out[j] - v_in[j]);
    let dot = |a: &JointVec, b: &JointVec| (0..JOINTS).map(|j| a[j] * b[j]).sum::<f64>();
    let (nv, nout) = (dot(v_in, v_in).sqrt(), dot(v_out, v_out).sqrt());
    if nv == 0.0 || nout == 0.0 {
        return None;
    }
    let g = -dot(v_in, &dv) / dot(&dv, &dv);
    let residual: f64 = (0..JOINTS)
        .map(|j| (v_in[j] + g * dv[j]).powi(2))
        .sum::<f64>()
        .sqrt();
    if !(g > 0.0 && g < 1.0) || residual > 1e-9 * nv.max(nout) {
        return None;
    }
    let big_g = |s: f64| 0.75 * (s - s * s * s / 3.0 + 2.0 / 3.0);
    let (mut lo, mut hi) = (-1.0f64, 1.0f64);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if big_g(mid) < g { lo = mid } else { hi = mid }
    }
    Some(0.5 * (lo + hi))
}

/// Adds [`TRANSITION_INTERVALS`] grid intervals inside every transition window that lies in
/// a moving piece: a transition can be far shorter than the uniform spacing (the densified
/// strokes of a Cartesian task), and its q″ must be seen by the parameterisation, or the
/// profile crosses it at full speed with an unbounded acceleration.
fn resolve_transitions(traj: &Trajectory, times: &mut Vec<(f64, bool)>) {
    let mut extra = Vec::new();
    for i in 0..=traj.segments() {
        let (a, b) = traj.transition_window(i);
        for m in 0..=TRANSITION_INTERVALS {
            extra.push(a + (b - a) * m as f64 / TRANSITION_INTERVALS as f64);
        }
    }
    let moving = |t: f64| {
        let k = times.partition_point(|p| p.0 < t);
        k > 0 && k < times.len() && times[k].0 > t && !(times[k - 1].1 && times[k].1)
    };
    let mut added: Vec<(f64, bool)> = extra
        .into_iter()
        .filter(|t| moving(*t))
        .map(|t| (t, false))
        .collect();
    times.append(&mut added);
    times.sort_by(|x, y| x.0.total_cmp(&y.0));
    let eps = 1e-9 * traj.duration().max(1.0);
    times.dedup_by(|later, earlier| {
        let same = later.0 - earlier.0 <= eps;
        if same {
            earlier.1 |= later.1;
        }
        same
    });
}

/// Appends grid time `t`, or marks the last point a rest if `t` is not later.
fn push(t: f64, rest: bool, out: &mut Vec<(f64, bool)>) {
    match out.last_mut() {
        Some(last) if t <= last.0 => last.1 |= rest,
        _ => out.push((t, rest)),
    }
}

/// Grid times with a rest flag: t = 0, each moving piece on its own uniform grid (ends are
/// rests), t = p_tot; shared ends (a reversal) appear once.
fn plan_grid(pieces: &[(f64, f64)], moving: f64, duration: f64, points: usize) -> Vec<(f64, bool)> {
    let mut out: Vec<(f64, bool)> = vec![(0.0, true)];
    for &(a, b) in pieces {
        let share = ((points - 1) as f64 * (b - a) / moving).round() as usize;
        let k = share.max(MIN_PIECE_INTERVALS);
        for m in 0..=k {
            let t = if m == k {
                b
            } else {
                a + (b - a) * m as f64 / k as f64
            };
            push(t, m == 0 || m == k, &mut out);
        }
    }
    push(duration, true, &mut out);
    out
}

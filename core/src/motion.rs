//! What the controller follows: a plan's RCCL trajectory, either with the plan's own timing
//! or re-timed along the same geometric path by a [`PathTiming`] (e.g. a time-optimal one).
//!
//! # Re-timing
//!
//! The RCCL trajectory q(s) of the plan's own timing (s in its seconds, [`Trajectory`]) is the
//! geometric path; a timing gives the path speed ṡ_k ≥ 0 at grid points s_0 = 0 < … < s_N =
//! p_tot, with the path acceleration constant on each interval,
//!   u_k = (ṡ_{k+1}² − ṡ_k²)/(2Δ_k),  Δ_k = s_{k+1} − s_k,  duration 2Δ_k/(ṡ_k + ṡ_{k+1}).
//! Within interval k, τ after its start, ṡ = ṡ_k + u_k·τ and s = s_k + ṡ_k·τ + u_k·τ²/2, and the
//! joints follow q̇ = q′·ṡ, q̈ = q′·s̈ + q″·ṡ² (q′, q″ the RCCL velocity and acceleration at s).
//! An interval with ṡ = 0 at both ends is a dwell: it is only allowed inside one window where
//! the path rests exactly ([`Trajectory::rest_windows`]), and lasts Δ_k (the parameter
//! advances as time there, which keeps the plan's dwells). Path speeds are at most
//! [`MAX_PATH_SPEED`], and every interval's s̈ and duration must be finite.
//!
//! Everything in executed time — via times, transition and cruise windows — is the RCCL
//! instant mapped through the timing, so a record's segment statistics mean the same thing
//! for either kind of plan.

use crate::JointVec;
use crate::msg::{Constraint, PathTiming, Plan};
use crate::trajectory::{Sample, Trajectory};

/// Most grid points of a [`PathTiming`].
pub const MAX_TIMING_POINTS: usize = 100_000;
/// Largest path speed ṡ of a timing: a thousand times the plan's own timing (time-optimal
/// timings of safe plans run at ṡ of 3 to 15).
pub const MAX_PATH_SPEED: f64 = 1e3;

/// A re-timing of a plan's path, ready to sample.
#[derive(Clone, Debug, PartialEq)]
struct Retiming {
    s: Vec<f64>,
    sd: Vec<f64>,
    /// Path acceleration per interval (0 in a dwell).
    sdd: Vec<f64>,
    /// Executed time at each grid point.
    time: Vec<f64>,
}

/// A plan turned into a function of executed time.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    path: Trajectory,
    timing: Option<Retiming>,
}

impl Motion {
    /// The motion of a plan (which must have passed [`crate::Message::validate`]).
    pub fn new(plan: &Plan) -> Motion {
        let path = Trajectory::new(plan);
        let timing = plan.timing.as_ref().map(Retiming::new);
        Motion { path, timing }
    }

    /// Whether the plan carries its own timing.
    pub fn is_retimed(&self) -> bool {
        self.timing.is_some()
    }

    /// The geometric path: the RCCL trajectory of the plan's own segment times.
    pub fn path(&self) -> &Trajectory {
        &self.path
    }

    /// Number of segments n.
    pub fn segments(&self) -> usize {
        self.path.segments()
    }

    /// Total executed time, s.
    pub fn duration(&self) -> f64 {
        match &self.timing {
            Some(r) => r.time[r.time.len() - 1],
            None => self.path.duration(),
        }
    }

    /// Executed time of RCCL instant `s`.
    fn time_at(&self, s: f64) -> f64 {
        self.timing.as_ref().map_or(s, |r| r.time_at(s))
    }

    /// Executed time at which the path passes via time t_i.
    pub fn via_time(&self, i: usize) -> f64 {
        self.time_at(self.path.via_time(i))
    }

    /// Executed window of transition i.
    pub fn transition_window(&self, i: usize) -> (f64, f64) {
        let (a, b) = self.path.transition_window(i);
        (self.time_at(a), self.time_at(b))
    }

    /// Executed constant-velocity window of segment i (1-based) of the geometric path.
    pub fn cruise_window(&self, i: usize) -> (f64, f64) {
        let (a, b) = self.path.cruise_window(i);
        (self.time_at(a), self.time_at(b))
    }

    /// Desired motion at executed time `t` (clamped to [0, duration]).
    pub fn sample(&self, t: f64) -> Sample {
        let Some(r) = &self.timing else {
            return self.path.sample(t);
        };
        let (s, sd, sdd) = r.at(t);
        let g = self.path.sample(s);
        Sample {
            q: g.q,
            qd: std::array::from_fn(|j| g.qd[j] * sd),
            qdd: std::array::from_fn(|j| g.qd[j] * sdd + g.qdd[j] * sd * sd),
            ..g
        }
    }
}

impl Retiming {
    fn new(timing: &PathTiming) -> Retiming {
        let (s, sd) = (timing.s.clone(), timing.sd.clone());
        let mut time = vec![0.0];
        let mut sdd = Vec::with_capacity(s.len());
        for k in 0..s.len() - 1 {
            let delta = s[k + 1] - s[k];
            let (u, dt) = interval(delta, sd[k], sd[k + 1]);
            sdd.push(u);
            time.push(time[k] + dt);
        }
        Retiming { s, sd, sdd, time }
    }

    /// (s, ṡ, s̈) at executed time `t`.
    fn at(&self, t: f64) -> (f64, f64, f64) {
        let n = self.s.len() - 1;
        let t = t.clamp(0.0, self.time[n]);
        let k = self.time.partition_point(|&tk| tk <= t).clamp(1, n) - 1;
        let tau = t - self.time[k];
        if self.sd[k] + self.sd[k + 1] == 0.0 {
            return ((self.s[k] + tau).min(self.s[k + 1]), 0.0, 0.0);
        }
        let u = self.sdd[k];
        let sd = (self.sd[k] + u * tau).max(0.0);
        let s = self.s[k] + 0.5 * tau * (self.sd[k] + sd);
        (s.clamp(self.s[k], self.s[k + 1]), sd, u)
    }

    /// Executed time at which the parameter reaches `s` (the inverse of [`Retiming::at`]).
    fn time_at(&self, s: f64) -> f64 {
        let n = self.s.len() - 1;
        let s = s.clamp(0.0, self.s[n]);
        let k = self.s.partition_point(|&sk| sk <= s).clamp(1, n) - 1;
        let (ds, v, u) = (s - self.s[k], self.sd[k], self.sdd[k]);
        let tau = if v + self.sd[k + 1] == 0.0 {
            ds
        } else {
            // ds = v·τ + u·τ²/2, the root with ṡ = v + u·τ ≥ 0: τ = 2·ds/(v + √(v² + 2u·ds)),
            // exact for any u, u = 0 included.
            2.0 * ds / (v + (v * v + 2.0 * u * ds).max(0.0).sqrt()).max(f64::MIN_POSITIVE)
        };
        (self.time[k] + tau).min(self.time[k + 1])
    }
}

/// Path acceleration and duration of one interval of Δ between speeds a and b.
fn interval(delta: f64, a: f64, b: f64) -> (f64, f64) {
    if a + b == 0.0 {
        (0.0, delta)
    } else {
        ((b * b - a * a) / (2.0 * delta), 2.0 * delta / (a + b))
    }
}

/// The checks of a plan's timing that need no robot: sizes, finiteness, a grid that spans
/// the plan's path, rests at both ends, dwells only where the path rests, the plan's length
/// limit, and the dwell and minimum-time constraints in executed time.
pub fn check_timing(plan: &Plan, timing: &PathTiming, max_seconds: f64) -> Result<(), String> {
    let (s, sd) = (&timing.s, &timing.sd);
    let n = s.len();
    if !(2..=MAX_TIMING_POINTS).contains(&n) || sd.len() != n {
        return Err(format!(
            "a timing needs 2 to {MAX_TIMING_POINTS} grid points with one speed each, got {n} and {}",
            sd.len()
        ));
    }
    if !s.iter().chain(sd).all(|v| v.is_finite()) {
        return Err("non-finite timing value".into());
    }
    let p_tot = plan.p_tot();
    if s[0] != 0.0 || (s[n - 1] - p_tot).abs() > 1e-9 * p_tot.max(1.0) {
        return Err(format!(
            "the timing's grid spans [{}, {}], the path [0, {p_tot}]",
            s[0],
            s[n - 1]
        ));
    }
    if let Some(k) = s.windows(2).position(|w| w[1] <= w[0]) {
        return Err(format!("timing grid not increasing at point {}", k + 1));
    }
    if let Some(k) = sd.iter().position(|v| *v < 0.0) {
        return Err(format!("negative path speed at timing point {k}"));
    }
    if let Some(k) = sd.iter().position(|v| *v > MAX_PATH_SPEED) {
        return Err(format!(
            "path speed {} at timing point {k} is over {MAX_PATH_SPEED}",
            sd[k]
        ));
    }
    if sd[0] != 0.0 || sd[n - 1] != 0.0 {
        return Err("a timing must start and end at rest (path speed 0)".into());
    }
    check_intervals(s, sd)?;
    let path = Trajectory::new(plan);
    check_dwells(&path, s, sd)?;
    let motion = Motion {
        path,
        timing: Some(Retiming::new(timing)),
    };
    if motion.duration() > max_seconds {
        return Err(format!(
            "timed plan lasts {} s, more than {max_seconds} s",
            motion.duration()
        ));
    }
    check_timed_constraints(plan, &motion)
}

/// A zero-speed interval must lie inside one window where the path rests
/// ([`Trajectory::rest_windows`]), to rounding.
fn check_dwells(path: &Trajectory, s: &[f64], sd: &[f64]) -> Result<(), String> {
    let rests = path.rest_windows();
    let eps = 1e-9 * path.duration().max(1.0);
    for k in 0..s.len() - 1 {
        let inside = rests
            .iter()
            .any(|(a, b)| s[k] >= a - eps && s[k + 1] <= b + eps);
        if sd[k] + sd[k + 1] == 0.0 && !inside {
            return Err(format!(
                "timing interval {k} has zero speed at both ends but the path moves there"
            ));
        }
    }
    Ok(())
}

/// Each interval's path acceleration and duration must be finite (a path speed near the
/// largest float overflows them).
fn check_intervals(s: &[f64], sd: &[f64]) -> Result<(), String> {
    for k in 0..s.len() - 1 {
        let (u, dt) = interval(s[k + 1] - s[k], sd[k], sd[k + 1]);
        if !(u.is_finite() && dt.is_finite()) {
            return Err(format!(
                "timing interval {k} has no finite acceleration or duration"
            ));
        }
    }
    Ok(())
}

/// Rounding allowed in executed-time windows (mapped through the timing and back), s.
const TIME_ROUNDING: f64 = 1e-6;

/// Minimum times and dwells in executed time, to [`TIME_ROUNDING`]. (`same_speed`
/// constrains the segment times of the plan's own timing, which fix the path; a re-timing
/// keeps that path.)
fn check_timed_constraints(plan: &Plan, motion: &Motion) -> Result<(), String> {
    for c in &plan.constraints {
        match *c {
            Constraint::MinTime { segment, seconds } => {
                let span = motion.via_time(segment) - motion.via_time(segment - 1);
                if span < seconds - TIME_ROUNDING {
                    return Err(format!(
                        "timed segment {segment} lasts {span} s, its minimum time is {seconds} s"
                    ));
                }
            }
            Constraint::Stop { segment, dwell } => {
                let (a, b) = motion.cruise_window(segment);
                if b - a < dwell - TIME_ROUNDING {
                    return Err(format!(
                        "timed segment {segment} rests {} s, its dwell is {dwell} s",
                        b - a
                    ));
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// Segment, position and joint velocity q′·ṡ at every grid point of a timing, and at every
/// interval's middle with the faster of its two ends' path speeds (a bound on what the
/// interval reaches there).
pub fn grid_velocities(plan: &Plan, timing: &PathTiming) -> Vec<(usize, JointVec, JointVec)> {
    let path = Trajectory::new(plan);
    let at = |s: f64, sd: f64| {
        let g = path.sample(s);
        (g.segment, g.q, g.qd.map(|v| v * sd))
    };
    let (s, sd) = (&timing.s, &timing.sd);
    let mut out = Vec::with_capacity(2 * s.len());
    for k in 0..s.len() {
        out.push(at(s[k], sd[k]));
        if k + 1 < s.len() {
            out.push(at(0.5 * (s[k] + s[k + 1]), sd[k].max(sd[k + 1])));
        }
    }
    out
}

impl Plan {
    /// Executed duration: the timing's when the plan carries one, else p_tot. The plan must
    /// have passed [`crate::Message::validate`] (a plan with an empty timing counts as untimed).
    pub fn duration(&self) -> f64 {
        if self.timing.as_ref().is_some_and(|t| t.s.len() >= 2) {
            Motion::new(self).duration()
        } else {
            self.p_tot()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{JOINTS, Message};

    fn plan() -> Plan {
        let a = [0.0; JOINTS];
        let b: JointVec = std::array::from_fn(|j| 0.3 - 0.05 * j as f64);
        Plan {
            schema: Plan::VERSION,
            run_id: 1,
            via: vec![a, b, b, a],
            segment_times: vec![1.0, 0.8, 1.2],
            transition_times: vec![0.3, 0.2, 0.2, 0.3],
            payload: [0.0; 2],
            tcp_path: None,
            constraints: vec![Constraint::Stop {
                segment: 2,
                dwell: 0.4,
            }],
            timing: None,
            label: String::new(),
        }
    }

    /// The timing ṡ = 1 everywhere except at the ends reproduces the plan's own motion
    /// away from the first and last interval.
    fn unit_timing(plan: &Plan, points: usize) -> PathTiming {
        let p = plan.p_tot();
        let s: Vec<f64> = (0..points)
            .map(|k| p * k as f64 / (points - 1) as f64)
            .collect();
        let rests = Trajectory::new(plan).rest_windows();
        let sd = s
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let rest = rests.iter().any(|(a, b)| (*a..=*b).contains(t));
                if k == 0 || k == points - 1 || rest {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        PathTiming { s, sd }
    }

    #[test]
    fn a_scaled_timing_runs_the_same_path_slower() {
        let p = plan();
        // ṡ = 1/2 along the whole path (from and to rest in one interval each).
        let points = 3001;
        let mut timing = unit_timing(&p, points);
        timing.sd.iter_mut().for_each(|v| *v *= 0.5);
        let m = Motion::new(&Plan {
            timing: Some(timing.clone()),
            ..p.clone()
        });
        assert!(m.is_retimed());
        assert!(check_timing(&p, &timing, 3600.0).is_ok());
        let path = Trajectory::new(&p);
        // Mid-segment 1: executed time ≈ 2·s, velocity halved, same position.
        let s_mid = 0.5 * (path.via_time(0) + path.via_time(1));
        let t = m.time_at(s_mid);
        let (g, r) = (path.sample(s_mid), m.sample(t));
        for j in 0..JOINTS {
            assert!((r.q[j] - g.q[j]).abs() < 1e-9, "q");
            assert!((r.qd[j] - 0.5 * g.qd[j]).abs() < 1e-9, "q̇");
        }
        assert_eq!(r.segment, g.segment);
        // The whole motion roughly doubles; the dwell keeps its duration.
        let (a, b) = m.cruise_window(2);
        let (pa, pb) = path.cruise_window(2);
        // Within the grid's resolution: the intervals into and out of the rest are slower.
        assert!(((b - a) - (pb - pa)).abs() < 10.0 * p.p_tot() / points as f64);
        assert!(m.duration() > 1.6 * p.p_tot() && m.duration() < 2.0 * p.p_tot());
        let end = m.sample(m.duration());
        assert!(end.qd.iter().all(|v| v.abs() < 1e-12));
        assert!((0..JOINTS).all(|j| (end.q[j] - p.via[3][j]).abs() < 1e-9));
    }

    #[test]
    fn an_exact_stop_without_dwell_passes_despite_rounding() {
        // Segment 2 is all transitions: the stop has no cruise, its window maps to ~0 s.
        let mut p = plan();
        p.segment_times[1] = 0.4;
        p.constraints = vec![Constraint::Stop {
            segment: 2,
            dwell: 0.0,
        }];
        for points in [101, 997, 3001] {
            let mut timing = unit_timing(&p, points);
            timing.sd.iter_mut().for_each(|v| *v *= 3.7);
            assert_eq!(check_timing(&p, &timing, 3600.0), Ok(()), "{points} points");
        }
    }

    #[test]
    fn time_at_inverts_the_sampling() {
        let p = plan();
        let mut timing = unit_timing(&p, 401);
        for (k, v) in timing.sd.iter_mut().enumerate() {
            *v *= 1.0 + 0.5 * (k as f64 * 0.1).sin();
        }
        let r = Retiming::new(&timing);
        for k in 0..200 {
            let t = r.time[r.time.len() - 1] * k as f64 / 199.0;
            let (s, _, _) = r.at(t);
            assert!((r.time_at(s) - t).abs() < 1e-9, "t {t}");
        }
        // Against an independent integral: t(s) = ∫ ds/ṡ over one interval that starts at
        // rest (ṡ = √(2u·(s − s_k)), so t = √(2(s − s_k)/u)) and one that cruises (u = 0).
        let timing = PathTiming {
            s: vec![0.0, 1.0, 2.0, 3.0],
            sd: vec![0.0, 2.0, 2.0, 0.0],
        };
        let r = Retiming::new(&timing);
        let u = 2.0; // (2² − 0²)/(2·1)
        for ds in [0.1, 0.5, 0.9] {
            assert!((r.time_at(ds) - (2.0 * ds / u).sqrt()).abs() < 1e-12);
            assert!((r.time_at(1.0 + ds) - (1.0 + ds / 2.0)).abs() < 1e-12);
        }
    }

    #[test]
    fn bad_timings_are_refused_with_a_reason() {
        let p = plan();
        let good = unit_timing(&p, 101);
        assert_eq!(check_timing(&p, &good, 3600.0), Ok(()));
        type Spoil = Box<dyn Fn(&mut PathTiming)>;
        let cases: Vec<(&str, Spoil)> = vec![
            (
                "grid points",
                Box::new(|t| t.sd.pop().map(|_| ()).unwrap_or(())),
            ),
            ("non-finite", Box::new(|t| t.sd[5] = f64::NAN)),
            ("spans", Box::new(|t| *t.s.last_mut().unwrap() += 0.1)),
            ("not increasing", Box::new(|t| t.s[7] = t.s[6])),
            ("negative", Box::new(|t| t.sd[9] = -1.0)),
            ("rest", Box::new(|t| *t.sd.last_mut().unwrap() = 0.5)),
            (
                "moves there",
                Box::new(|t| (t.sd[10], t.sd[11]) = (0.0, 0.0)),
            ),
            (
                "rests",
                Box::new(|t| {
                    let n = t.sd.len();
                    t.sd[1..n - 1].iter_mut().for_each(|v| *v = 10.0)
                }),
            ),
        ];
        for (expect, spoil) in cases {
            let mut t = good.clone();
            spoil(&mut t);
            let err = check_timing(&p, &t, 3600.0).expect_err(expect);
            assert!(err.contains(expect), "{expect}: {err}");
        }
        // Two points at rest: the whole path "dwelt" through; a path speed that overflows.
        let still = PathTiming {
            s: vec![0.0, p.p_tot()],
            sd: vec![0.0, 0.0],
        };
        let err = check_timing(&p, &still, 3600.0).unwrap_err();
        assert!(err.contains("moves there"), "{err}");
        let mut huge = good.clone();
        huge.sd[1] = 1e200;
        let err = check_timing(&p, &huge, 3600.0).unwrap_err();
        assert!(err.contains("is over"), "{err}");
        let slow = PathTiming {
            sd: good.sd.iter().map(|v| v * 1e-4).collect(),
            ..good
        };
        assert!(
            check_timing(&p, &slow, 3600.0)
                .unwrap_err()
                .contains("lasts")
        );
    }
}

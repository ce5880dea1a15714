//! The reachability passes: controllable sets backwards, the greedy profile forwards.

use octotwin_core::Robot;
use octotwin_core::dynamics::RobotModel;

use crate::lp::StageLp;
use crate::path::Path;
use crate::profile::Profile;
use crate::stage::{self, Drives, ROWS_PER_STAGE, Row, Stage};
use crate::{Limits, ToppError};

/// The time-optimal rest-to-rest profile ṡ(s) of `path` for `robot` carrying `payload` (kg at
/// the left and right TCP) under `limits`. See the crate documentation for the method.
pub fn parameterize(
    robot: &Robot,
    model: &RobotModel,
    payload: [f64; 2],
    path: &Path,
    limits: &Limits,
) -> Result<Profile, ToppError> {
    parameterize_all(&[(robot, model, payload)], path, limits)
}

/// [`parameterize`] with the current and voltage rows of every plant (robot, model, payload)
/// at every grid point: the profile holds the limits on each of them.
pub(crate) fn parameterize_all(
    plants: &[(&Robot, &RobotModel, [f64; 2])],
    path: &Path,
    limits: &Limits,
) -> Result<Profile, ToppError> {
    limits.check()?;
    let mut sets = Vec::with_capacity(plants.len());
    for &(robot, model, payload) in plants {
        check_inputs(robot, payload, path)?;
        let stages = stage::stages(robot, model, payload, path, limits);
        sets.push((stages, Drives::new(robot, limits)));
    }
    // The velocity bound of each grid point: the lowest of the plants' (they share limits).
    let x_max: Vec<f64> = (0..path.len())
        .map(|i| {
            sets.iter()
                .map(|(st, _)| st[i].x_max)
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    // First linearisation at the velocity bound (1 where that bound is infinite or 0).
    let mut x_bar: Vec<f64> = x_max
        .iter()
        .map(|&x| if x.is_finite() && x > 0.0 { x } else { 1.0 })
        .collect();
    let mut best: Option<Profile> = None;
    let mut solver = Solver::new(path.len());
    for _ in 0..=limits.refinements {
        solver.build_rows(&sets, &x_bar);
        let x = solver.solve(path, &x_max)?;
        let profile = Profile::new(path, &x)?;
        let improved = best.as_ref().is_none_or(|b| profile.duration < b.duration);
        let converged = best
            .as_ref()
            .is_some_and(|b| b.duration - profile.duration <= 1e-6 * b.duration);
        x_bar = x
            .iter()
            .zip(&x_bar)
            .map(|(&x, &old)| if x > 0.0 { x } else { old })
            .collect();
        if improved {
            best = Some(profile);
        }
        if converged {
            break;
        }
    }
    // `refinements + 1 ≥ 1` passes ran, each either returned an error or set `best`.
    best.ok_or_else(|| ToppError::Infeasible {
        index: 0,
        s: path.s()[0],
        reason: "no pass produced a profile".into(),
    })
}

fn check_inputs(robot: &Robot, payload: [f64; 2], path: &Path) -> Result<(), ToppError> {
    if !payload.iter().all(|m| m.is_finite() && *m >= 0.0) {
        return Err(ToppError::NonFinite {
            what: "payload",
            index: 0,
        });
    }
    for i in 0..path.len() {
        for (j, (q, l)) in path.q(i).iter().zip(&robot.limits).enumerate() {
            if !(l.lower..=l.upper).contains(q) {
                return Err(ToppError::OutsideLimits {
                    joint: j + 1,
                    index: i,
                    q: *q,
                    lower: l.lower,
                    upper: l.upper,
                });
            }
        }
    }
    Ok(())
}

/// Rows of every stage and the scratch problem, reused across passes.
struct Solver {
    rows: Vec<Row>,
    offsets: Vec<usize>,
    lp: StageLp,
    sets: Vec<(f64, f64)>,
}

impl Solver {
    fn new(points: usize) -> Solver {
        Solver {
            rows: Vec::with_capacity(points * ROWS_PER_STAGE),
            offsets: Vec::with_capacity(points + 1),
            lp: StageLp::default(),
            sets: vec![(0.0, 0.0); points],
        }
    }

    /// The rows of every plant's stage at each grid point, linearised at `x_bar`.
    fn build_rows(&mut self, sets: &[(Vec<Stage>, Drives)], x_bar: &[f64]) {
        self.rows.clear();
        self.offsets.clear();
        self.offsets.push(0);
        for (i, &xb) in x_bar.iter().enumerate() {
            for (stages, drives) in sets {
                stages[i].rows(drives, xb, &mut self.rows);
            }
            self.offsets.push(self.rows.len());
        }
    }

    fn stage_rows(&self, i: usize) -> &[Row] {
        &self.rows[self.offsets[i]..self.offsets[i + 1]]
    }

    /// Loads the problem of interval i (interpolation discretisation): stage i's rows on
    /// (u, x), stage i+1's rows on (u, x + 2Δu), x ∈ [0, x̂_i], x + 2Δu ∈ `next`.
    fn load(&mut self, x_max: &[f64], path: &Path, i: usize, next: (f64, f64)) {
        let two_delta = 2.0 * (path.s()[i + 1] - path.s()[i]);
        let mut lp = std::mem::take(&mut self.lp);
        lp.reset(x_max[i]);
        for &r in self.stage_rows(i) {
            lp.add(r);
        }
        for &r in self.stage_rows(i + 1) {
            // a·u + b·(x + 2Δu) = (a + 2Δb)·u + b·x.
            lp.add(Row {
                alpha: r.alpha + two_delta * r.beta,
                ..r
            });
        }
        let hi = next.1.min(x_max[i + 1]);
        lp.add_next(two_delta, (next.0, hi));
        self.lp = lp;
    }

    /// Backward pass for the controllable sets K_i, then the greedy forward pass; returns x_i.
    fn solve(&mut self, path: &Path, x_max: &[f64]) -> Result<Vec<f64>, ToppError> {
        let n = path.len() - 1;
        self.sets[n] = (0.0, 0.0);
        for i in (0..n).rev() {
            self.load(x_max, path, i, self.sets[i + 1]);
            self.sets[i] = self
                .lp
                .x_range()
                .ok_or_else(|| infeasible(path, i, "empty controllable set"))?;
        }
        if self.sets[0].0 > 0.0 {
            return Err(infeasible(path, 0, "the start at rest is not controllable"));
        }
        let mut x = vec![0.0; n + 1];
        for i in 0..n {
            self.load(x_max, path, i, self.sets[i + 1]);
            let (u_max, _) = self.lp.u_bounds(x[i]);
            let two_delta = 2.0 * (path.s()[i + 1] - path.s()[i]);
            let (lo, hi) = self.sets[i + 1];
            x[i + 1] = (x[i] + two_delta * u_max).clamp(lo, hi).max(0.0);
        }
        Ok(x)
    }
}

fn infeasible(path: &Path, index: usize, reason: &str) -> ToppError {
    ToppError::Infeasible {
        index,
        s: path.s()[index],
        reason: reason.into(),
    }
}

//! Time-optimal timings run on the cell: the TOPP-RA timing of a plan's path under the robot
//! description (`octotwin-topp`), sent as a timed plan, and the same timing corrected run
//! after run from the measured peak currents, because the description is never exact and
//! the joint controllers add current of their own.
//!
//! # Correction
//!
//! Each joint's current limit in the parameterisation carries a factor k_j (1 at the
//! start). After a run with measured peak current p_j, aimed at the usable limit
//! (1 − m)·D_limit_j,
//!   k_j ← clamp(k_j·(1 − m)·D_limit_j / p_j, [`MIN_SCALE`], 1),
//! so a joint that draws more than planned gets a lower limit next time and one that draws
//! less gets its limit back, never above the usable one. The loop stops when no factor
//! moves by more than the tolerance (converged if that run was within every limit, stalled
//! if not: the same plan would run again), or at the run budget; the best is the fastest
//! run within every limit.

use std::time::{Duration, Instant};

use octotwin_core::client::fresh_run_id;
use octotwin_core::msg::{Plan, RunOutcome, RunRecord};
use octotwin_core::{JOINTS, JointVec, Robot};

use crate::cell::Cell;
use crate::tuner::{Iteration, max_error};

/// Grid points of the time-optimal timing sent to the controller.
pub const GRID_POINTS: usize = 1000;
/// Lowest current-limit factor the correction may reach.
pub const MIN_SCALE: f64 = 0.2;

/// The result of running time-optimal timings of one path.
#[derive(Clone, Debug)]
pub struct Retimed {
    /// Every run.
    pub history: Vec<Iteration>,
    /// Fastest plan within every limit and its record.
    pub best: Option<(Plan, RunRecord)>,
    /// Why it stopped.
    pub reason: String,
    /// Wall time of the loop.
    pub wall: Duration,
}

/// Options of the retiming loop.
#[derive(Clone, Copy, Debug)]
pub struct RetimeOptions {
    /// Safety margin m of the parameterisation.
    pub margin: f64,
    /// Most runs (1: the timing alone, no correction).
    pub max_runs: u32,
    /// Largest relative change of any factor that still counts as moving.
    pub tolerance: f64,
}

/// The correction of the per-joint current factors after a run with peak currents `peak`.
pub fn corrected_scale(scale: &JointVec, peak: &JointVec, robot: &Robot, margin: f64) -> JointVec {
    let limits = robot.current_limits();
    std::array::from_fn(|j| {
        let target = (1.0 - margin) * limits[j];
        if peak[j] > 0.0 && peak[j].is_finite() {
            (scale[j] * target / peak[j]).clamp(MIN_SCALE, 1.0)
        } else {
            scale[j]
        }
    })
}

/// Runs the time-optimal timing of `start`'s path, corrected from each run's peak currents
/// for up to `options.max_runs` runs.
pub fn retime(
    cell: &mut dyn Cell,
    robot: &Robot,
    start: &Plan,
    options: &RetimeOptions,
) -> anyhow::Result<Retimed> {
    let began = Instant::now();
    let (mut scale, mut history, mut best) = ([1.0; JOINTS], Vec::new(), None::<(Plan, RunRecord)>);
    let mut aborted = 0;
    let mut reason = "run budget used".to_string();
    for run in 1..=options.max_runs {
        let limits = octotwin_topp::Limits {
            margin: options.margin,
            current_scale: scale,
            ..Default::default()
        };
        let (mut plan, _) = octotwin_topp::timed_plan(robot, start, &limits, GRID_POINTS)?;
        plan.run_id = fresh_run_id() * 1000 + u64::from(run);
        plan.label = format!("{} topp run {run}", start.label);
        let record = cell.run(&plan, &mut aborted)?;
        let accepted = record.within_limits();
        history.push(Iteration {
            run,
            p_tot: plan.duration(),
            current_ratio: record.worst_current_ratio,
            velocity_ratio: record.worst_velocity_ratio,
            max_error: max_error(&record),
            bound: record.bound,
            tripped: record.outcome == RunOutcome::Tripped,
            accepted,
            step: 0.0,
        });
        if accepted
            && best
                .as_ref()
                .is_none_or(|(b, _)| plan.duration() < b.duration())
        {
            best = Some((plan.clone(), record.clone()));
        }
        let next = corrected_scale(&scale, &record.peak_current, robot, options.margin);
        let moved = (0..JOINTS).any(|j| (next[j] / scale[j] - 1.0).abs() > options.tolerance);
        scale = next;
        if !moved {
            // Accepted: converged. Not accepted with the same factors: the next plan would be
            // this one again (the run is over a limit the current correction does not touch).
            reason = if accepted {
                "converged: the current factors no longer move".into()
            } else {
                "stalled: over a limit the current correction does not change".into()
            };
            break;
        }
    }
    Ok(Retimed {
        history,
        best,
        reason,
        wall: began.elapsed(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_correction_meets_the_usable_limit_and_stays_within_its_range() {
        let robot = Robot::reference();
        let limits = robot.current_limits();
        let m = 0.05;
        // Joint 0 drew 10 % over its usable limit, joint 1 half of it, joint 2 nothing.
        let mut peak = limits.map(|l| (1.0 - m) * l);
        peak[0] *= 1.1;
        peak[1] *= 0.5;
        peak[2] = 0.0;
        let scale = [0.9; JOINTS];
        let next = corrected_scale(&scale, &peak, &robot, m);
        assert!((next[0] - 0.9 / 1.1).abs() < 1e-12);
        assert_eq!(
            next[1], 1.0,
            "a lower draw restores the limit, never above 1"
        );
        assert_eq!(next[2], 0.9, "an idle joint keeps its factor");
        assert!((next[3] - 0.9).abs() < 1e-12, "on target: unchanged");
        peak[4] = 1e9;
        assert_eq!(corrected_scale(&scale, &peak, &robot, m)[4], MIN_SCALE);
    }
}

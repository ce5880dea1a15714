//! Time-optimal timings run on the cell: the TOPP-RA timing of a plan's path under the robot
//! description (`octotwin-topp`), sent as a timed plan, and the same timing corrected run
//! after run from the measured peak currents, because the description is never exact.
//!
//! # The first run: what the controller adds to the planned current
//!
//! The limit monitor's peak is the larger of the measured and the demanded current, and the
//! demand is the feed-forward (the planned current) plus the joint controller's PID. On the
//! description's own plant the PID acts on the encoder: its position is rounded to whole
//! counts r_j = 2π/(counts·N_j), so the position error is off by up to r_j/2 and the
//! one-period velocity difference by up to r_j/h. That adds up to
//!   δ_j = (Kp_j·r_j/2 + Kd_j·r_j/h) / (N_j·Kt_j)
//! to the demand in any period, whatever the timing (measured: the planned current plus
//! 0.067·D_limit on the shoulder, where δ = 0.066·D_limit). The rest the drives add — the
//! current loop's lag behind a current ramp, the voltage it needs for it at speed — was
//! measured at up to [`LAG_ALLOWANCE`] of the limit with the three-period smoothing of
//! `octotwin-topp`. So the first timing plans each joint's current at the lower of the
//! optimiser's aim (1 − m)·D_limit and D_limit·(1 − [`LAG_ALLOWANCE`]) − δ_j
//! ([`first_run_limits`]): the shoulders, whose δ is largest, lose 3 %.
//!
//! # Correction
//!
//! Each joint's current limit in the parameterisation carries a factor k_j (above). After a
//! run with measured peak current p_j, aimed at (1 − [`CORRECTION_MARGIN`])·D_limit_j,
//!   k_j ← clamp(k_j·((1 − c)·D_limit_j / p_j)^s, [`MIN_SCALE`], 1),
//! so a joint that draws more than planned gets a lower limit next time and one that draws
//! less gets its limit back, never above the optimiser's aim. The step s starts at 1 and
//! halves after each run over a limit, and the correction is then taken from the best
//! accepted run's factors and peaks, as the update rules back off (before any run was
//! accepted, the whole correction from the last run's peaks): the measured peak is not
//! proportional to the planned one (the encoder's rounding adds to it whatever the plan), so
//! the whole correction from an accepted run can overshoot the limit, and the whole
//! correction from the run over it undershoots by as much. The loop stops when no factor
//! moves by more than the tolerance (converged if that run was within every limit, stalled
//! if not: the same plan would run again), or at the run budget; the best is the fastest
//! run within every limit. This is the optimiser's `topp` method ([`Method::Topp`]).

use std::time::Duration;

use octotwin_controller::joint::JointControllers;
use octotwin_controller::lifecycle::LifecycleConfig;
use octotwin_core::client::fresh_run_id;
use octotwin_core::msg::{Plan, RunRecord};
use octotwin_core::{JointVec, Robot};

use crate::node::{LoopOptions, optimize};
use crate::runner::PlanRunner;
use crate::tuner::{Iteration, Method, Settings};

/// Grid points of the time-optimal timing sent to the controller.
pub const GRID_POINTS: usize = 1000;
/// Lowest current-limit factor the correction may reach.
pub const MIN_SCALE: f64 = 0.2;
/// What the drives add to the planned current beyond the encoder's rounding, as a fraction
/// of the limit: measured (see the module docs).
pub const LAG_ALLOWANCE: f64 = 0.02;
/// How far below each current limit the correction aims the measured peak.
pub const CORRECTION_MARGIN: f64 = 0.01;

/// The demand the joint controllers `controllers`, run every `period`, add to the planned
/// current of each joint through the encoder's rounding alone (δ_j of the module docs), A.
pub fn encoder_allowance(robot: &Robot, controllers: &JointControllers, period: f64) -> JointVec {
    let counts = robot.electronics.encoder_counts_per_rev;
    std::array::from_fn(|j| {
        let g = &controllers.gains()[j];
        let r = robot.drives[j].encoder_resolution(counts);
        (0.5 * g.kp + g.kd / period) * r / g.torque_per_amp
    })
}

/// What a plant that is not the description adds to the demand beyond its own dynamics, as
/// a fraction of the limit, when a timing is planned on the plants themselves (`--robust`):
/// the feed-forward is the description's, and the joint controllers make up the difference
/// with a lag. Measured on four `as-built` plants (seeds 1–4), B-shape, peg and
/// repeatability paths: planned with no allowance a first run reached 1.006 of a limit,
/// with 1 % 1.005 (the encoder's rounding makes the peak no monotone function of the plan),
/// with 2 % at most 0.990.
pub const PLANT_ALLOWANCE: f64 = 0.02;

/// The limits of a timing's first run with margin `margin` against the controllers that
/// `octotwin-controller` makes by default (see the module docs).
pub fn first_run_limits(robot: &Robot, margin: f64) -> octotwin_topp::Limits {
    limits_with(robot, margin, LAG_ALLOWANCE)
}

/// [`first_run_limits`] for a timing planned on drawn plants as well as the description
/// ([`octotwin_topp::timed_plan_on`]): [`PLANT_ALLOWANCE`] more below each limit.
pub fn robust_first_run_limits(robot: &Robot, margin: f64) -> octotwin_topp::Limits {
    limits_with(robot, margin, LAG_ALLOWANCE + PLANT_ALLOWANCE)
}

/// The current factors of (1 − `allowance`)·D_limit − δ_j against the aim (1 − m)·D_limit.
fn limits_with(robot: &Robot, margin: f64, allowance: f64) -> octotwin_topp::Limits {
    let config = LifecycleConfig::default();
    let delta = encoder_allowance(robot, &config.controllers(robot), config.run.period);
    let limits = robot.current_limits();
    octotwin_topp::Limits {
        margin,
        current_scale: std::array::from_fn(|j| {
            let usable = (1.0 - allowance) * limits[j] - delta[j];
            (usable / ((1.0 - margin) * limits[j])).clamp(MIN_SCALE, 1.0)
        }),
        ..Default::default()
    }
}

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

/// The correction of the per-joint current factors `scale` of a run with peak currents
/// `peak`, taken with step `step` ∈ (0, 1] in the logarithm: k·(target/peak)^step (1: the
/// whole correction; ½ after a run over a limit, as the update rules back off).
pub fn corrected_scale(scale: &JointVec, peak: &JointVec, robot: &Robot, step: f64) -> JointVec {
    let limits = robot.current_limits();
    std::array::from_fn(|j| {
        let target = (1.0 - CORRECTION_MARGIN) * limits[j];
        if peak[j] > 0.0 && peak[j].is_finite() {
            (scale[j] * (target / peak[j]).powf(step)).clamp(MIN_SCALE, 1.0)
        } else {
            scale[j]
        }
    })
}

/// Runs the time-optimal timing of `start`'s path, corrected from each run's peak currents
/// for up to `options.max_runs` runs: the optimiser's [`Method::Topp`] from `start`.
pub fn retime(
    cell: &mut dyn PlanRunner,
    robot: &Robot,
    start: &Plan,
    options: &RetimeOptions,
) -> anyhow::Result<Retimed> {
    let settings = Settings {
        margin: options.margin,
        max_runs: options.max_runs,
        tolerance: options.tolerance,
        ..Settings::new(Method::Topp)
    };
    let mut start = start.clone();
    start.run_id = fresh_run_id() * 1000;
    let loop_options = LoopOptions {
        journal: None,
        resume: false,
        progress: false,
    };
    let outcome = optimize(cell, robot, start, settings, &loop_options)?;
    Ok(Retimed {
        history: outcome.history,
        best: outcome.best,
        reason: outcome.reason,
        wall: outcome.wall,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_core::JOINTS;

    #[test]
    fn the_correction_meets_the_usable_limit_and_stays_within_its_range() {
        let robot = Robot::reference();
        let limits = robot.current_limits();
        let m = CORRECTION_MARGIN;
        // Joint 0 drew 10 % over its target, joint 1 half of it, joint 2 nothing.
        let mut peak = limits.map(|l| (1.0 - m) * l);
        peak[0] *= 1.1;
        peak[1] *= 0.5;
        peak[2] = 0.0;
        let scale = [0.9; JOINTS];
        let next = corrected_scale(&scale, &peak, &robot, 1.0);
        assert!((next[0] - 0.9 / 1.1).abs() < 1e-12);
        assert_eq!(
            next[1], 1.0,
            "a lower draw restores the limit, never above 1"
        );
        assert_eq!(next[2], 0.9, "an idle joint keeps its factor");
        assert!((next[3] - 0.9).abs() < 1e-12, "on target: unchanged");
        peak[4] = 1e9;
        assert_eq!(corrected_scale(&scale, &peak, &robot, 1.0)[4], MIN_SCALE);
        // Half the step: half the correction in the logarithm, √(1/1.1).
        let half = corrected_scale(&scale, &peak, &robot, 0.5);
        assert!((half[0] - 0.9 / 1.1f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn the_first_run_plans_below_the_limit_by_the_encoder_allowance() {
        let robot = Robot::reference();
        let config = LifecycleConfig::default();
        let controllers = config.controllers(&robot);
        let delta = encoder_allowance(&robot, &controllers, config.run.period);
        let limits = robot.current_limits();
        let first = first_run_limits(&robot, 0.05);
        for j in 0..JOINTS {
            // Known answer from the gains: one count of velocity error and half a count of
            // position error through Kd and Kp.
            let g = &controllers.gains()[j];
            let r = std::f64::consts::TAU / (4096.0 * robot.drives[j].gear);
            let expected = (0.5 * g.kp + g.kd / 1e-3) * r / g.torque_per_amp;
            assert!((delta[j] - expected).abs() < 1e-12 * expected);
            // Planned current: the lower of 95 % and the limit less both allowances.
            let planned = 0.95 * first.current_scale[j] * limits[j];
            let room = (1.0 - LAG_ALLOWANCE) * limits[j] - delta[j];
            assert!(
                (planned - room.min(0.95 * limits[j])).abs() < 1e-9,
                "joint {j}"
            );
        }
        // The shoulders' allowance is the largest (their inertia and gear): below 95 %.
        assert!(first.current_scale[1] < 1.0 && first.current_scale[5] < 1.0);
    }
}

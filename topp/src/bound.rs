//! The minimum-time bound of an RCCL plan's geometric path.

use octotwin_core::dynamics::RobotModel;
use octotwin_core::msg::Plan;
use octotwin_core::{Message, Robot};

use crate::path::Path;
use crate::{Limits, Profile, ToppError, executable_timing, parameterize};

/// The shortest time in which the twin can follow a plan's geometric path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bound {
    /// Total: moving plus dwell time, s.
    pub seconds: f64,
    /// Time-optimal time of the moving pieces (rest to rest between stops), s.
    pub moving_seconds: f64,
    /// The plan's own dwell time, kept unchanged, s.
    pub dwell_seconds: f64,
    /// Grid points used.
    pub grid_points: usize,
}

/// The time-optimal bound of `plan`'s path ([`Path::from_plan`] with `grid_points`) for
/// `robot` with the plan's payload under `limits`.
///
/// The path is the one the RCCL generator traces with the plan's own timing; another timing
/// traces a different path (the transitions' corner cutting depends on it), so this bounds
/// re-timings along this path. The plan's stops stay rests and its dwells keep their
/// duration, and its TCP speed limits hold ([`Path::with_tcp_speed_limits`]): they are task
/// constraints, not slack.
pub fn plan_bound(
    robot: &Robot,
    plan: &Plan,
    limits: &Limits,
    grid_points: usize,
) -> Result<Bound, ToppError> {
    let (path, profile) = time_optimal(robot, plan, limits, grid_points)?;
    Ok(Bound {
        seconds: profile.duration,
        moving_seconds: profile.duration - profile.dwell_seconds,
        dwell_seconds: profile.dwell_seconds,
        grid_points: path.len(),
    })
}

/// The time-optimal profile of `plan`'s path (as for [`plan_bound`]) and its grid.
pub fn time_optimal(
    robot: &Robot,
    plan: &Plan,
    limits: &Limits,
    grid_points: usize,
) -> Result<(Path, Profile), ToppError> {
    let path = Path::from_plan(plan, grid_points)?.with_tcp_speed_limits(robot, plan);
    let model = RobotModel::new(robot);
    let profile = parameterize(robot, &model, plan.payload, &path, limits)?;
    Ok((path, profile))
}

/// `plan` re-timed along its own path by its time-optimal profile made executable
/// ([`executable_timing`]): the controller follows the timing's path speed (see
/// [`octotwin_core::motion`]). Also returns the slow-down λ the smoothing needed.
pub fn timed_plan(
    robot: &Robot,
    plan: &Plan,
    limits: &Limits,
    grid_points: usize,
) -> Result<(Plan, f64), ToppError> {
    let limits = &Limits {
        velocity_window: limits.velocity_window.max(crate::EXECUTION_VELOCITY_WINDOW),
        ..*limits
    };
    let source = Plan {
        timing: None,
        ..plan.clone()
    };
    let (path, profile) = time_optimal(robot, &source, limits, grid_points)?;
    let (timing, lambda) = executable_timing(robot, plan.payload, &path, &profile, limits)?;
    let timed = Plan {
        timing: Some(timing),
        ..source
    };
    // What the controller will check, checked here: a refused timing is this crate's bug.
    timed.validate().map_err(ToppError::InvalidPlan)?;
    timed.check_limits(robot).map_err(ToppError::InvalidPlan)?;
    Ok((timed, lambda))
}

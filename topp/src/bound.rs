//! The minimum-time bound of an RCCL plan's geometric path.

use octotwin_core::dynamics::RobotModel;
use octotwin_core::msg::Plan;
use octotwin_core::{Message, Robot};

use crate::path::Path;
use crate::smooth::{executable_timing_on, smoothed_excess};
use crate::solve::parameterize_all;
use crate::{Limits, Profile, SMOOTHING_WINDOW, ToppError, parameterize};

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
    timed_plan_on(robot, &[], plan, limits, grid_points)
}

/// A plant a timing must hold on beside the description it is planned with: the robot as it
/// is (e.g. the description with a drawn plant's deviations) and the payload it carries at
/// each TCP beyond the plan's, kg.
#[derive(Clone, Debug, PartialEq)]
pub struct Plant {
    /// The robot.
    pub robot: Robot,
    /// Payload beyond the plan's at the left and right TCP, kg.
    pub extra_payload: [f64; 2],
}

/// [`timed_plan`] within the limits on `robot` and on every plant of `plants` at once: every
/// grid point carries each plant's current and voltage rows, and the smoothed timing is
/// checked on each. The controller's feed-forward stays `robot`'s; a plant's own dynamics is
/// what its drives must deliver.
pub fn timed_plan_on(
    robot: &Robot,
    plants: &[Plant],
    plan: &Plan,
    limits: &Limits,
    grid_points: usize,
) -> Result<(Plan, f64), ToppError> {
    let source = Plan {
        timing: None,
        ..plan.clone()
    };
    let path = Path::from_plan(&source, grid_points)?.with_tcp_speed_limits(robot, &source);
    let with = |extra: [f64; 2]| [0, 1].map(|a| plan.payload[a] + extra[a]);
    let all: Vec<(&Robot, [f64; 2])> = std::iter::once((robot, plan.payload))
        .chain(plants.iter().map(|p| (&p.robot, with(p.extra_payload))))
        .collect();
    let profile = smoothable_profile(&all, &path, limits)?;
    let (timing, lambda) = executable_timing_on(&all, &path, &profile, limits)?;
    let timed = Plan {
        timing: Some(timing),
        ..source
    };
    // What the controller will check, checked here: a refused timing is this crate's bug.
    timed.validate().map_err(ToppError::InvalidPlan)?;
    timed.check_limits(robot).map_err(ToppError::InvalidPlan)?;
    Ok((timed, lambda))
}

/// Most re-parameterisations with local speed caps ([`smoothable_profile`]).
const CAP_PASSES: usize = 12;

/// The time-optimal profile of `path` slowed down only where its smoothed timing
/// ([`executable_timing`]) would exceed a limit: where the smoothed timing reaches r > 1
/// times a limit in a grid interval, every grid point within the smoothing window of it gets
/// the speed cap x ≤ x_i/r² (x_i the profile's own), and the path is parameterised again
/// with the caps, up to [`CAP_PASSES`] times. A whole piece then needs no uniform slow-down
/// for a few milliseconds over a limit at one corner.
fn smoothable_profile(
    plants: &[(&Robot, [f64; 2])],
    path: &Path,
    limits: &Limits,
) -> Result<Profile, ToppError> {
    let models: Vec<RobotModel> = plants.iter().map(|(r, _)| RobotModel::new(r)).collect();
    let all: Vec<(&Robot, &RobotModel, [f64; 2])> = plants
        .iter()
        .zip(&models)
        .map(|(&(r, p), m)| (r, m, p))
        .collect();
    let mut capped = path.clone();
    let mut profile = parameterize_all(&all, &capped, limits)?;
    for _ in 0..CAP_PASSES {
        // Checked against the path's own limits, not the caps.
        let excess = smoothed_excess(plants, path, &profile, limits);
        if excess.iter().all(|r| *r <= 1.0) {
            break;
        }
        let time = &profile.time;
        for (i, r) in excess.iter().enumerate().filter(|(_, r)| **r > 1.0) {
            let lo = time.partition_point(|t| *t < time[i] - SMOOTHING_WINDOW);
            let hi = time.partition_point(|t| *t <= time[i + 1] + SMOOTHING_WINDOW);
            for k in lo..hi {
                let x = profile.sd[k] * profile.sd[k];
                if x > 0.0 {
                    capped.cap(k, x / (r * r));
                }
            }
        }
        profile = parameterize_all(&all, &capped, limits)?;
    }
    Ok(profile)
}

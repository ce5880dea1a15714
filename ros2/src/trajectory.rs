//! A `trajectory_msgs/JointTrajectory` as an octotwin plan, without I/O.
//!
//! The plan starts where the robot is (the last twin state) and has one via point per
//! trajectory point; joints the trajectory does not name hold their present angle (a
//! controller of one arm sends only that arm's joints). Segment i lasts the difference of
//! `time_from_start` between points i−1 and i, so the via points are due at the trajectory's
//! times, shifted by the start blend T_0. Each via point is blended over ±T_i with
//! T_i = [`BLEND_FRACTION`] of its shorter neighbouring segment: interior points are passed
//! within their blends (corners rounded), the last one is reached at rest. Point velocities,
//! accelerations and efforts are not used: octotwin's path timing comes from the segments.
//! Whether the plan is feasible (limits, currents) is the controller's check, as for any plan.

use octotwin_core::msg::Plan;
use octotwin_core::robot::joint_name;
use octotwin_core::{JOINTS, JointVec, Message};

use crate::msgs::JointTrajectory;

/// Blend half-width of a via point, as a fraction of its shorter neighbouring segment
/// (below one half, so that every segment keeps a cruise: τ_i ≥ T_{i−1} + T_i).
pub const BLEND_FRACTION: f64 = 0.25;

/// The plan (run `run_id`) that follows `traj` from the present angles `q_now`, or the
/// reason it cannot be one.
pub fn to_plan(traj: &JointTrajectory, q_now: &JointVec, run_id: u64) -> Result<Plan, String> {
    if traj.header.stamp.sec != 0 || traj.header.stamp.nanosec != 0 {
        return Err("a trajectory must start now (header.stamp zero)".into());
    }
    let joints = joint_indices(&traj.joint_names)?;
    if traj.points.is_empty() {
        return Err("a trajectory needs at least one point".into());
    }
    let mut via = vec![*q_now];
    let mut times = vec![0.0];
    for (k, point) in traj.points.iter().enumerate() {
        if point.positions.len() != joints.len() {
            return Err(format!(
                "point {k} has {} positions for {} joint names",
                point.positions.len(),
                joints.len()
            ));
        }
        if let Some(p) = point.positions.iter().find(|p| !p.is_finite()) {
            return Err(format!("point {k} has a non-finite position {p}"));
        }
        let t = point.time_from_start.as_secs();
        let last = times[times.len() - 1];
        if point.time_from_start.nanosec >= 1_000_000_000 || t <= last {
            return Err(format!(
                "point {k}: time_from_start {t} s must be later than {last} s (and nanosec < 1e9)"
            ));
        }
        let mut q = *q_now;
        for (&j, &p) in joints.iter().zip(&point.positions) {
            q[j] = p;
        }
        via.push(q);
        times.push(t);
    }
    let segment_times: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    let n = segment_times.len();
    let transition_times = (0..=n)
        .map(|i| {
            let before = i.checked_sub(1).map_or(f64::INFINITY, |s| segment_times[s]);
            let after = segment_times.get(i).copied().unwrap_or(f64::INFINITY);
            BLEND_FRACTION * before.min(after)
        })
        .collect();
    Ok(Plan {
        schema: Plan::VERSION,
        run_id,
        via,
        segment_times,
        transition_times,
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: format!("ROS 2 joint trajectory ({} points)", traj.points.len()),
    })
}

/// The joint index of each name, refusing unknown and repeated names.
pub fn joint_indices(names: &[String]) -> Result<Vec<usize>, String> {
    let mut indices = Vec::with_capacity(names.len());
    for name in names {
        let j = (0..JOINTS)
            .find(|j| joint_name(*j) == *name)
            .ok_or_else(|| format!("unknown joint `{name}` (the joints are left_1…right_4)"))?;
        if indices.contains(&j) {
            return Err(format!("joint `{name}` is named twice"));
        }
        indices.push(j);
    }
    if indices.is_empty() {
        return Err("a trajectory must name at least one joint".into());
    }
    Ok(indices)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Duration, JointTrajectoryPoint};
    use octotwin_core::Message;

    fn point(positions: &[f64], sec: i32, nanosec: u32) -> JointTrajectoryPoint {
        JointTrajectoryPoint {
            positions: positions.to_vec(),
            time_from_start: Duration { sec, nanosec },
            ..JointTrajectoryPoint::default()
        }
    }

    fn left_arm(points: Vec<JointTrajectoryPoint>) -> JointTrajectory {
        JointTrajectory {
            joint_names: ["left_2", "left_1"].map(String::from).to_vec(),
            points,
            ..JointTrajectory::default()
        }
    }

    #[test]
    fn points_become_via_points_and_times_segment_times() {
        let q_now = [0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4];
        let traj = left_arm(vec![point(&[0.5, -0.5], 1, 0), point(&[0.6, -0.4], 3, 0)]);
        let plan = to_plan(&traj, &q_now, 9).unwrap();
        plan.validate().unwrap();
        assert_eq!(plan.via.len(), 3);
        assert_eq!(plan.via[0], q_now);
        // left_2 is joint 1, left_1 joint 0; the others hold.
        assert_eq!(plan.via[1], [-0.5, 0.5, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4]);
        assert_eq!(plan.via[2][..2], [-0.4, 0.6]);
        assert_eq!(plan.segment_times, [1.0, 2.0]);
        assert_eq!(plan.transition_times, [0.25, 0.25, 0.5]);
        assert_eq!(plan.p_tot(), 0.25 + 3.0 + 0.5);
    }

    #[test]
    fn bad_trajectories_are_refused_with_their_reason() {
        let q = [0.0; JOINTS];
        let refuse = |traj: JointTrajectory, why: &str| {
            let err = to_plan(&traj, &q, 1).unwrap_err();
            assert!(err.contains(why), "{err} lacks {why}");
        };
        let ok = || point(&[0.1, 0.2], 1, 0);
        refuse(left_arm(vec![]), "at least one point");
        refuse(left_arm(vec![point(&[0.1], 1, 0)]), "1 positions for 2");
        refuse(left_arm(vec![point(&[f64::NAN, 0.0], 1, 0)]), "non-finite");
        refuse(
            left_arm(vec![ok(), point(&[0.1, 0.2], 1, 0)]),
            "later than 1 s",
        );
        refuse(left_arm(vec![point(&[0.1, 0.2], 0, 0)]), "later than 0 s");
        refuse(
            left_arm(vec![point(&[0.1, 0.2], 0, 1_000_000_000)]),
            "nanosec",
        );
        let mut unknown = left_arm(vec![ok()]);
        unknown.joint_names[1] = "left_9".into();
        refuse(unknown, "unknown joint `left_9`");
        let mut twice = left_arm(vec![ok()]);
        twice.joint_names[1] = "left_2".into();
        refuse(twice, "named twice");
        let mut later = left_arm(vec![ok()]);
        later.header.stamp.sec = 5;
        refuse(later, "start now");
    }
}

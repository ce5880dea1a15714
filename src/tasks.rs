//! Tasks: analytic inverse kinematics of each arm, task builders that turn Cartesian goals
//! into joint via points with a safe slow timing, and the ISO 9283 pose report.
//!
//! Shared by the launcher (`octotwin run`) and the optimiser, which start from the safe plan.

use anyhow::{Context, bail, ensure};
use nalgebra::Vector3;
use serde::Deserialize;

use crate::kinematics::arm_q;
use crate::msg::{Plan, RunRecord, TcpPoint};
use crate::robot::{ARM_JOINTS, Arm, ArmChain, JOINTS, JointVec, Robot};

/// Fraction of S_limit the safe timing cruises at.
pub const SAFE_SPEED: f64 = 0.3;
/// Safe timing: reaching full cruise speed takes at least this long, s (bounds q̈ per joint
/// to (3/4)·S_limit·SAFE_SPEED/SAFE_BLEND without knowing the dynamics).
pub const SAFE_BLEND: f64 = 0.4;
/// Rest at a stop (a repeated via point) between its two transitions, s.
pub const DWELL: f64 = 0.4;

/// A Cartesian goal for one arm: TCP position (world, m) and tool pitch (rad; 0 = tool
/// horizontal, +π/2 = pointing straight down).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Goal {
    /// TCP position in the world, m.
    pub position: Vector3<f64>,
    /// Tool pitch, rad.
    pub pitch: f64,
}

/// Geometry the analytic IK relies on, read off the chain.
struct Geometry {
    base: Vector3<f64>,
    shoulder_height: f64,
    upper: f64,
    fore: f64,
    tool: f64,
}

fn geometry(chain: &ArmChain) -> anyhow::Result<Geometry> {
    let l = &chain.links;
    let axes_ok = l[0].axis == Vector3::z() && l[1..].iter().all(|k| k.axis == Vector3::y());
    let straight = l
        .iter()
        .all(|k| k.origin.rotation == nalgebra::Matrix3::identity())
        && l[1].origin.translation.xy() == nalgebra::Vector2::zeros()
        && l[2..]
            .iter()
            .all(|k| k.origin.translation.yz() == nalgebra::Vector2::zeros())
        && chain.tcp.translation.yz() == nalgebra::Vector2::zeros();
    ensure!(
        axes_ok && straight,
        "analytic IK needs a waist about z and three pitch joints about y with links along x"
    );
    Ok(Geometry {
        base: l[0].origin.translation,
        shoulder_height: l[1].origin.translation.z,
        upper: l[2].origin.translation.x,
        fore: l[3].origin.translation.x,
        tool: chain.tcp.translation.x,
    })
}

/// Analytic inverse kinematics of one arm: waist towards the target, then the planar
/// shoulder–elbow problem for the wrist point, wrist pitch for the tool angle. Prefers the
/// elbow-up solution; errors when the target is out of reach or outside the joint limits.
pub fn inverse_kinematics(
    robot: &Robot,
    arm: Arm,
    goal: &Goal,
) -> anyhow::Result<[f64; ARM_JOINTS]> {
    let g = geometry(robot.arm(arm))?;
    let rel = goal.position - g.base;
    let q1 = rel.y.atan2(rel.x);
    let radial = rel.x.hypot(rel.y);
    // Pitch angles rotate +x towards −z; in plane coordinates (u, w) = (radial, −height)
    // they are ordinary counter-clockwise angles.
    let u = radial - g.tool * goal.pitch.cos();
    let w = -(rel.z - g.shoulder_height) - g.tool * goal.pitch.sin();
    let c3 = (u * u + w * w - g.upper * g.upper - g.fore * g.fore) / (2.0 * g.upper * g.fore);
    ensure!(
        c3.abs() <= 1.0,
        "{} arm cannot reach {:?} (wrist at {:.3} m from the shoulder, reach {:.3} m)",
        arm.name(),
        goal.position.as_slice(),
        u.hypot(w),
        g.upper + g.fore
    );
    let mut last_err = None;
    for elbow in [1.0, -1.0] {
        let q3 = elbow * c3.acos();
        let q2 = w.atan2(u) - (g.fore * q3.sin()).atan2(g.upper + g.fore * q3.cos());
        let q4 = goal.pitch - q2 - q3;
        let q = [q1, q2, q3, q4];
        let off = arm.offset();
        match (0..ARM_JOINTS).find(|&k| {
            let l = &robot.limits[off + k];
            !(l.lower..=l.upper).contains(&q[k])
        }) {
            None => return Ok(q),
            Some(k) => last_err = Some(k),
        }
    }
    bail!(
        "{} arm: target {:?} needs joint {} outside its limits",
        arm.name(),
        goal.position.as_slice(),
        last_err.unwrap_or(0) + 1
    )
}

/// Joint via points and TCP points of a dual-arm Cartesian path (one goal per arm per point).
pub fn solve_path(
    robot: &Robot,
    goals: &[[Goal; 2]],
) -> anyhow::Result<(Vec<JointVec>, Vec<TcpPoint>)> {
    let mut via = Vec::with_capacity(goals.len());
    let mut tcp = Vec::with_capacity(goals.len());
    for (i, pair) in goals.iter().enumerate() {
        let mut q = [0.0; JOINTS];
        for arm in Arm::BOTH {
            let qa = inverse_kinematics(robot, arm, &pair[arm.index()])
                .with_context(|| format!("point {i}"))?;
            q[arm.offset()..arm.offset() + ARM_JOINTS].copy_from_slice(&qa);
        }
        via.push(q);
        tcp.push(pair.map(|g| [g.position.x, g.position.y, g.position.z]));
    }
    Ok((via, tcp))
}

/// A safe slow timing for a path, from the velocity limits alone: cruise at
/// [`SAFE_SPEED`]·S_limit, blend over at least [`SAFE_BLEND`] s, rest [`DWELL`] s at stops;
/// consistent (τ_i ≥ T_{i−1} + T_i) by construction. Returns (τ_1..τ_n, T_0..T_n).
pub fn safe_timing(robot: &Robot, via: &[JointVec]) -> (Vec<f64>, Vec<f64>) {
    let speed = robot.velocity_limits();
    let n = via.len().saturating_sub(1);
    let transitions = vec![SAFE_BLEND / 2.0; n + 1];
    let segments = (1..=n)
        .map(|i| {
            let travel = (0..JOINTS)
                .map(|j| (via[i][j] - via[i - 1][j]).abs() / (SAFE_SPEED * speed[j]))
                .fold(0.0, f64::max);
            let floor = if travel == 0.0 {
                DWELL + transitions[i - 1] + transitions[i]
            } else {
                0.0
            };
            travel.max(floor).max(transitions[i - 1] + transitions[i])
        })
        .collect();
    (segments, transitions)
}

/// Which task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    /// Both TCPs trace a letter B, mirrored, in vertical planes in front of the arms.
    BShape,
    /// Approach above a hole, descend, insert, retract, with a peg as payload (both arms).
    PegInHole,
    /// ISO 9283 poses P1–P5 on the diagonal plane of a test cube, repeated N cycles.
    Repeatability,
}

/// A task turned into a plan, with what its report needs.
#[derive(Clone, Debug)]
pub struct Task {
    /// The task's safe slow plan.
    pub plan: Plan,
    /// ISO 9283 layout, for the repeatability task.
    pub iso: Option<IsoLayout>,
}

/// Commanded poses of the ISO 9283 test and where each attempt is measured.
#[derive(Clone, Debug)]
pub struct IsoLayout {
    /// P1–P5 per arm (left, right), world TCP positions, m.
    pub poses: [[Vector3<f64>; 5]; 2],
    /// For each dwell segment (index into the record's segments): which pose it measures.
    pub measurements: Vec<(usize, usize)>,
}

fn mirror(y_left: f64, arm: Arm) -> f64 {
    match arm {
        Arm::Left => y_left,
        Arm::Right => -y_left,
    }
}

fn plan_from(
    robot: &Robot,
    goals: &[[Goal; 2]],
    payload: [f64; 2],
    label: &str,
) -> anyhow::Result<Plan> {
    let (via, tcp) = solve_path(robot, goals)?;
    let (segment_times, transition_times) = safe_timing(robot, &via);
    Ok(Plan {
        schema: crate::SCHEMA_VERSION,
        run_id: 0,
        via,
        segment_times,
        transition_times,
        payload,
        tcp_path: Some(tcp),
        label: label.into(),
    })
}

/// Builds a task. `cycles` applies to the repeatability task (ISO 9283: 30).
pub fn build(robot: &Robot, kind: TaskKind, cycles: usize) -> anyhow::Result<Task> {
    match kind {
        TaskKind::BShape => {
            // Letter B, 0.30 m tall, 0.15 m wide, in the vertical plane x = 0.60 m; the
            // stroke at the arm's base y, the bowls outwards (mirrored between the arms).
            let (h, w, x, z0) = (0.30, 0.15, 0.60, 0.35);
            let outline = [
                (0.0, 0.0),
                (0.0, h),
                (0.6 * w, h),
                (w, 0.85 * h),
                (w, 0.65 * h),
                (0.6 * w, 0.5 * h),
                (w, 0.35 * h),
                (w, 0.15 * h),
                (0.6 * w, 0.0),
                (0.0, 0.0),
            ];
            let goals: Vec<[Goal; 2]> = outline
                .iter()
                .map(|&(dy, dz)| {
                    Arm::BOTH.map(|arm| Goal {
                        position: Vector3::new(x, mirror(0.30 + dy, arm), z0 + dz),
                        pitch: 0.0,
                    })
                })
                .collect();
            Ok(Task {
                plan: plan_from(robot, &goals, [0.0; 2], "b-shape")?,
                iso: None,
            })
        }
        TaskKind::PegInHole => {
            // Hole at (0.55, ±0.35, 0.20); tool pointing down; peg of 0.5 kg in each hand.
            let (x, y, z_hole) = (0.55, 0.35, 0.20);
            let heights: [f64; 6] = [0.45, 0.45, 0.30, 0.22, 0.30, 0.45];
            let offsets = [-0.15, 0.0, 0.0, 0.0, 0.0, 0.0];
            let goals: Vec<[Goal; 2]> = heights
                .iter()
                .zip(offsets)
                .map(|(&z, dx)| {
                    Arm::BOTH.map(|arm| Goal {
                        position: Vector3::new(x + dx, mirror(y, arm), z.max(z_hole)),
                        pitch: std::f64::consts::FRAC_PI_2,
                    })
                })
                .collect();
            let mut plan = plan_from(robot, &goals, [0.5, 0.5], "peg-in-hole")?;
            // Insertion (segment 3, 0.30 → 0.22 m) at a third of the safe speed.
            plan.segment_times[2] *= 3.0;
            Ok(Task { plan, iso: None })
        }
        TaskKind::Repeatability => {
            ensure!(cycles >= 2, "ISO 9283 needs at least 2 cycles");
            // Test cube of side 0.20 m centred at (0.55, ±0.30, 0.45); its diagonal plane
            // through the edges {x min, z min} and {x max, z max}; P2–P5 at 10 % of the
            // diagonal from the corners, P1 at the centre.
            let side = 0.20;
            let centre = |arm: Arm| Vector3::new(0.55, mirror(0.30, arm), 0.45);
            let poses = Arm::BOTH.map(|arm| {
                let c = centre(arm);
                let h = side / 2.0;
                let corners = [
                    Vector3::new(-h, -h, -h),
                    Vector3::new(-h, h, -h),
                    Vector3::new(h, h, h),
                    Vector3::new(h, -h, h),
                ];
                let mut p = [c; 5];
                for (k, corner) in corners.iter().enumerate() {
                    p[k + 1] = c + corner * 0.8; // 10 % of the diagonal from the corner
                }
                p
            });
            let mut goals = Vec::new();
            let mut measurements = Vec::new();
            for _ in 0..cycles {
                for pose in 0..5 {
                    let pair = Arm::BOTH.map(|arm| Goal {
                        position: poses[arm.index()][pose],
                        pitch: 0.0,
                    });
                    // Each pose twice in a row: the zero-length segment between is a dwell.
                    goals.push(pair);
                    goals.push(pair);
                    measurements.push((goals.len() - 2, pose));
                }
            }
            // Back to P1 at the end, to rest.
            let last = goals[0];
            goals.push(last);
            let plan = plan_from(robot, &goals, [0.0; 2], "repeatability")?;
            Ok(Task {
                plan,
                iso: Some(IsoLayout {
                    poses,
                    measurements,
                }),
            })
        }
    }
}

/// A joint-space path from a JSON file: `{"via": [[8 angles], …]}` with optional
/// `"segment_times"`, `"transition_times"` and `"payload"`; missing times get the safe timing.
pub fn from_json(robot: &Robot, text: &str) -> anyhow::Result<Task> {
    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct PathFile {
        via: Vec<JointVec>,
        segment_times: Option<Vec<f64>>,
        transition_times: Option<Vec<f64>>,
        #[serde(default)]
        payload: [f64; 2],
    }
    let file: PathFile = serde_json::from_str(text).context("parsing the path file")?;
    let (safe_tau, safe_t) = safe_timing(robot, &file.via);
    let plan = Plan {
        schema: crate::SCHEMA_VERSION,
        run_id: 0,
        segment_times: file.segment_times.unwrap_or(safe_tau),
        transition_times: file.transition_times.unwrap_or(safe_t),
        via: file.via,
        payload: file.payload,
        tcp_path: None,
        label: "json-path".into(),
    };
    crate::Message::validate(&plan).map_err(anyhow::Error::msg)?;
    plan.check_limits(robot).map_err(anyhow::Error::msg)?;
    Ok(Task { plan, iso: None })
}

/// ISO 9283 pose accuracy and repeatability of one pose of one arm.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PoseReport {
    /// Arm.
    pub arm: Arm,
    /// Pose 1–5.
    pub pose: usize,
    /// Attempts measured.
    pub attempts: usize,
    /// Pose accuracy AP_p = |barycentre − commanded|, m.
    pub accuracy: f64,
    /// Pose repeatability RP_l = l̄ + 3·S_l, m.
    pub repeatability: f64,
}

/// The ISO 9283 report of a repeatability run: the TCP (by forward kinematics of the
/// measured joint angles at the end of each dwell) against the commanded poses.
pub fn iso9283_report(
    robot: &Robot,
    layout: &IsoLayout,
    record: &RunRecord,
) -> anyhow::Result<Vec<PoseReport>> {
    let mut reports = Vec::new();
    for arm in Arm::BOTH {
        let chain = robot.arm(arm);
        for pose in 0..5 {
            let attempts: Vec<Vector3<f64>> = layout
                .measurements
                .iter()
                .filter(|(_, p)| *p == pose)
                .map(|(segment, _)| {
                    let q = record
                        .segments
                        .get(*segment)
                        .and_then(|s| s.cruise_end_q)
                        .with_context(|| format!("no measurement for dwell segment {segment}"))?;
                    Ok(chain.pose(&arm_q(&q, arm)).tcp.translation)
                })
                .collect::<anyhow::Result<_>>()?;
            let n = attempts.len();
            ensure!(n >= 2, "pose {} has {n} attempts", pose + 1);
            let bary = attempts.iter().sum::<Vector3<f64>>() / n as f64;
            let l: Vec<f64> = attempts.iter().map(|x| (x - bary).norm()).collect();
            let mean = l.iter().sum::<f64>() / n as f64;
            let s = (l.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
            reports.push(PoseReport {
                arm,
                pose: pose + 1,
                attempts: n,
                accuracy: (bary - layout.poses[arm.index()][pose]).norm(),
                repeatability: mean + 3.0 * s,
            });
        }
    }
    Ok(reports)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Message;

    #[test]
    fn inverse_kinematics_round_trips_through_forward_kinematics() {
        let robot = Robot::reference();
        for arm in Arm::BOTH {
            let chain = robot.arm(arm);
            for (x, y, z, pitch) in [
                (0.6, 0.3, 0.5, 0.0),
                (0.5, 0.1, 0.2, 1.2),
                (0.3, 0.6, 0.8, -0.4),
            ] {
                let goal = Goal {
                    position: Vector3::new(x, mirror(y, arm), z),
                    pitch,
                };
                let q = inverse_kinematics(&robot, arm, &goal).unwrap();
                let pose = chain.pose(&q);
                assert!(
                    (pose.tcp.translation - goal.position).norm() < 1e-9,
                    "{arm:?} {q:?}"
                );
                // Tool x axis pitched down by `pitch`.
                let tool_x = pose.tcp.rotation.column(0);
                assert!((tool_x.z + pitch.sin()).abs() < 1e-9);
            }
            let far = Goal {
                position: Vector3::new(2.0, 0.0, 0.5),
                pitch: 0.0,
            };
            assert!(
                inverse_kinematics(&robot, arm, &far)
                    .unwrap_err()
                    .to_string()
                    .contains("reach")
            );
        }
    }

    #[test]
    fn tasks_give_valid_safe_plans() {
        let robot = Robot::reference();
        for kind in [
            TaskKind::BShape,
            TaskKind::PegInHole,
            TaskKind::Repeatability,
        ] {
            let task = build(&robot, kind, 3).unwrap();
            let plan = &task.plan;
            plan.validate().unwrap();
            plan.check_limits(&robot).unwrap();
            let speed = robot.velocity_limits();
            for i in 1..plan.via.len() {
                let dq = plan.displacement(i);
                for j in 0..JOINTS {
                    assert!(
                        dq[j].abs() / plan.segment_times[i - 1] <= SAFE_SPEED * speed[j] + 1e-12
                    );
                }
            }
        }
        let iso = build(&robot, TaskKind::Repeatability, 3).unwrap();
        assert_eq!(iso.iso.unwrap().measurements.len(), 15);
    }

    #[test]
    fn json_paths_are_checked() {
        let robot = Robot::reference();
        let ok = r#"{"via": [[0,0,0,0,0,0,0,0],[0.2,0.1,0.3,0,0,0,0,0]]}"#;
        let task = from_json(&robot, ok).unwrap();
        assert_eq!(task.plan.segment_times.len(), 1);
        assert!(from_json(&robot, r#"{"via": [[0,0,0,0,0,0,0,0]]}"#).is_err());
        assert!(from_json(&robot, r#"{"via": [[0,0,0,0,0,0,0,0],[9,0,0,0,0,0,0,0]]}"#).is_err());
    }
}

//! Tasks: analytic inverse kinematics of each arm, task builders that turn Cartesian goals
//! into joint via points with a safe slow timing, and the ISO 9283 pose report.
//!
//! Shared by the launcher (`octotwin run`) and the optimiser, which start from the safe plan.

use anyhow::{Context, bail, ensure};
use nalgebra::Vector3;
use serde::Deserialize;

use crate::Message;
use crate::cartesian::Floors;
use crate::kinematics::arm_q;
use crate::msg::{Constraint, Plan, RunRecord, TcpPoint};
use crate::robot::{ARM_JOINTS, Arm, ArmChain, JOINTS, JointVec, Robot};
use crate::tuning::{MARGIN, MIN_TRANSITION};

/// Fraction of S_limit the safe timing cruises at.
pub const SAFE_SPEED: f64 = 0.3;
/// Safe timing: reaching full cruise speed takes at least this long, s (bounds q̈ per joint
/// to (3/4)·S_limit·SAFE_SPEED/SAFE_BLEND without knowing the dynamics).
pub const SAFE_BLEND: f64 = 0.4;
/// Rest at each pose of the ISO 9283 test, s.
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

/// Largest distance of the TCP from a commanded straight stroke that joint-space
/// interpolation between two consecutive inverse-kinematics points may add, m.
pub const STROKE_SAG: f64 = 1e-4;
/// Most pieces one stroke is split into.
const MAX_PIECES: usize = 512;

/// One point of a Cartesian task: where both TCPs go (in a straight line from the previous
/// point), and what the task demands there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Waypoint {
    /// Goals of the left and right arm.
    pub goals: [Goal; 2],
    /// Stop exactly here and rest this long, s (`None`: pass through in motion).
    pub stop: Option<f64>,
    /// TCP speed limit on the stroke that ends here, m/s.
    pub max_tcp_speed: Option<f64>,
    /// Reach this point by a straight Cartesian stroke (densified), or by one joint-space
    /// segment (point to point, for pose tests).
    pub straight: bool,
}

impl Waypoint {
    /// A point reached by a straight stroke, passed in motion.
    pub fn line(goals: [Goal; 2]) -> Waypoint {
        Waypoint {
            goals,
            stop: None,
            max_tcp_speed: None,
            straight: true,
        }
    }

    /// The same point with an exact stop and a rest of `dwell` s.
    pub fn stop(self, dwell: f64) -> Waypoint {
        Waypoint {
            stop: Some(dwell),
            ..self
        }
    }

    /// The same point, reached at most at `speed` m/s.
    pub fn slow(self, speed: f64) -> Waypoint {
        Waypoint {
            max_tcp_speed: Some(speed),
            ..self
        }
    }

    /// The same point reached by one joint-space segment.
    pub fn point_to_point(self) -> Waypoint {
        Waypoint {
            straight: false,
            ..self
        }
    }
}

/// Joint angles of both arms for a pair of goals.
fn solve_pair(robot: &Robot, pair: &[Goal; 2]) -> anyhow::Result<JointVec> {
    let mut q = [0.0; JOINTS];
    for arm in Arm::BOTH {
        let qa = inverse_kinematics(robot, arm, &pair[arm.index()])?;
        q[arm.offset()..arm.offset() + ARM_JOINTS].copy_from_slice(&qa);
    }
    Ok(q)
}

fn interpolate(a: &[Goal; 2], b: &[Goal; 2], s: f64) -> [Goal; 2] {
    std::array::from_fn(|k| Goal {
        position: a[k].position.lerp(&b[k].position, s),
        pitch: a[k].pitch + s * (b[k].pitch - a[k].pitch),
    })
}

/// Largest distance from the stroke a→b of the TCPs along the joint line q0 → q1.
fn sag(robot: &Robot, a: &[Goal; 2], b: &[Goal; 2], q0: &JointVec, q1: &JointVec) -> f64 {
    let mut worst: f64 = 0.0;
    for s in [0.25, 0.5, 0.75] {
        let q: JointVec = std::array::from_fn(|j| q0[j] + s * (q1[j] - q0[j]));
        for arm in Arm::BOTH {
            let p = robot.arm(arm).pose(&arm_q(&q, arm)).tcp.translation;
            let (pa, pb) = (a[arm.index()].position, b[arm.index()].position);
            worst = worst.max(crate::cartesian::point_segment_distance(&p, &pa, &pb));
        }
    }
    worst
}

/// The joint via points of the straight stroke a → b (a excluded, b included): the fewest
/// equal pieces whose joint-space interpolation stays within [`STROKE_SAG`] of the stroke.
fn stroke(robot: &Robot, a: &[Goal; 2], b: &[Goal; 2]) -> anyhow::Result<Vec<JointVec>> {
    let q_a = solve_pair(robot, a)?;
    for pieces in 1..=MAX_PIECES {
        let mut prev = q_a;
        let mut points = Vec::with_capacity(pieces);
        let mut fits = true;
        for k in 1..=pieces {
            let q = solve_pair(robot, &interpolate(a, b, k as f64 / pieces as f64))?;
            if sag(robot, a, b, &prev, &q) > STROKE_SAG {
                fits = false;
                break;
            }
            points.push(q);
            prev = q;
        }
        if fits {
            return Ok(points);
        }
    }
    bail!("a stroke needs more than {MAX_PIECES} pieces to stay within {STROKE_SAG} m")
}

/// Via points, TCP points and constraints of a Cartesian task through `points` (the first
/// is the start).
fn cartesian_path(
    robot: &Robot,
    points: &[Waypoint],
) -> anyhow::Result<(Vec<JointVec>, Vec<TcpPoint>, Vec<Constraint>)> {
    let first = points.first().context("a task needs a start point")?;
    let tcp_of = |pair: &[Goal; 2]| pair.map(|g| [g.position.x, g.position.y, g.position.z]);
    let mut via = vec![solve_pair(robot, &first.goals).context("point 0")?];
    let mut tcp = vec![tcp_of(&first.goals)];
    let mut constraints = Vec::new();
    for (i, w) in points.windows(2).enumerate() {
        let (from, to) = (&w[0].goals, &w[1]);
        let pieces = if to.straight {
            stroke(robot, from, &to.goals)
        } else {
            solve_pair(robot, &to.goals).map(|q| vec![q])
        }
        .with_context(|| format!("point {}", i + 1))?;
        let count = pieces.len();
        if count > 1 {
            let first = via.len();
            let last = first + count - 1;
            constraints.push(Constraint::SameSpeed { first, last });
        }
        for (k, q) in pieces.into_iter().enumerate() {
            via.push(q);
            let s = (k + 1) as f64 / count as f64;
            tcp.push(tcp_of(&interpolate(from, &to.goals, s)));
            if let Some(speed) = to.max_tcp_speed {
                let segment = via.len() - 1;
                constraints.push(Constraint::MaxTcpSpeed { segment, speed });
            }
        }
        if let Some(dwell) = to.stop {
            via.push(via[via.len() - 1]);
            tcp.push(tcp_of(&to.goals));
            let segment = via.len() - 1;
            constraints.push(Constraint::Stop { segment, dwell });
        }
    }
    Ok((via, tcp, constraints))
}

/// Safe acceleration of each joint: the one that reaches [`SAFE_SPEED`]·S_limit in a
/// transition of full width [`SAFE_BLEND`] (peak (3/4)·Δv/T, T = SAFE_BLEND/2).
fn safe_acceleration(robot: &Robot) -> JointVec {
    robot
        .velocity_limits()
        .map(|s| 0.75 * SAFE_SPEED * s / (SAFE_BLEND / 2.0))
}

/// Transition half-widths for segment times `tau`: the shortest that keep every joint's
/// peak acceleration (3/4)·|Δv|/T at its safe value, at least [`MIN_TRANSITION`].
fn safe_transitions(robot: &Robot, via: &[JointVec], tau: &[f64]) -> Vec<f64> {
    let accel = safe_acceleration(robot);
    let n = tau.len();
    let v = |i: usize| -> JointVec {
        if i == 0 || i > n || tau[i - 1] <= 0.0 {
            return [0.0; JOINTS];
        }
        std::array::from_fn(|j| (via[i][j] - via[i - 1][j]) / tau[i - 1])
    };
    (0..=n)
        .map(|i| {
            let (a, b) = (v(i), v(i + 1));
            (0..JOINTS)
                .map(|j| 0.75 * (b[j] - a[j]).abs() / accel[j])
                .fold(MIN_TRANSITION, f64::max)
        })
        .collect()
}

/// A safe slow timing for a path, from the velocity limits alone: cruise at
/// [`SAFE_SPEED`]·S_limit, accelerate at most as fast as reaching that speed from rest in
/// [`SAFE_BLEND`] s, keep `floors` (the task constraints); consistent (τ_i ≥ T_{i−1} + T_i)
/// by construction. The transitions depend on the segment velocities and the segment times
/// on the transitions, so both are iterated to a fixed point with the segment times only
/// growing. Returns (τ_1..τ_n, T_0..T_n).
pub fn safe_timing(robot: &Robot, via: &[JointVec], floors: &Floors) -> (Vec<f64>, Vec<f64>) {
    let speed = robot.velocity_limits();
    let n = via.len().saturating_sub(1);
    let travel: Vec<f64> = (1..=n)
        .map(|i| {
            (0..JOINTS)
                .map(|j| (via[i][j] - via[i - 1][j]).abs() / (SAFE_SPEED * speed[j]))
                .fold(floors.time[i - 1], f64::max)
        })
        .collect();
    let mut tau = floors.same_speed(travel);
    let mut transitions = safe_transitions(robot, via, &tau);
    for _ in 0..100 {
        let next = floors.same_speed(
            (1..=n)
                .map(|i| tau[i - 1].max(floors.segment(i, &transitions)))
                .collect(),
        );
        let settled = next == tau;
        tau = next;
        transitions = safe_transitions(robot, via, &tau);
        if settled {
            break;
        }
    }
    // The last transitions came from the last segment times: make the pair consistent.
    let tau = (1..=n)
        .map(|i| tau[i - 1].max(floors.segment(i, &transitions)))
        .collect();
    (floors.same_speed(tau), transitions)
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
    /// Periodic multi-joint Fourier motion for dynamic identification (see `excitation`).
    Excitation,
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
    /// For each dwell segment (index into the record's segments): which pose (0..5) it
    /// measures.
    pub measurements: Vec<(usize, usize)>,
}

fn mirror(y_left: f64, arm: Arm) -> f64 {
    match arm {
        Arm::Left => y_left,
        Arm::Right => -y_left,
    }
}

/// The safe plan of a Cartesian task through `points`.
fn plan_from(
    robot: &Robot,
    points: &[Waypoint],
    payload: [f64; 2],
    label: &str,
) -> anyhow::Result<Plan> {
    let (via, tcp, constraints) = cartesian_path(robot, points)?;
    let n = via.len() - 1;
    let mut plan = Plan {
        schema: Plan::VERSION,
        run_id: 0,
        via,
        segment_times: vec![1.0; n],
        transition_times: vec![0.1; n + 1],
        payload,
        tcp_path: Some(tcp),
        constraints,
        timing: None,
        label: label.into(),
    };
    let floors = Floors::of(robot, &plan, MARGIN);
    (plan.segment_times, plan.transition_times) = safe_timing(robot, &plan.via, &floors);
    Ok(plan)
}

/// Both arms at mirrored points: the left arm's (x, y, z), the right arm's (x, −y, z).
fn mirrored(x: f64, y: f64, z: f64, pitch: f64) -> [Goal; 2] {
    Arm::BOTH.map(|arm| Goal {
        position: Vector3::new(x, mirror(y, arm), z),
        pitch,
    })
}

/// Letter B, 0.30 m tall, 0.15 m wide, in the vertical plane x = 0.60 m; the stroke at the
/// arm's base y, the bowls outwards (mirrored between the arms). Straight strokes, an exact
/// stop at every corner.
fn b_shape(robot: &Robot) -> anyhow::Result<Plan> {
    let (h, w, x, y, z0) = (0.30, 0.15, 0.60, 0.30, 0.35);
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
    let last = outline.len() - 1;
    let points: Vec<Waypoint> = outline
        .iter()
        .enumerate()
        .map(|(k, &(dy, dz))| {
            let point = Waypoint::line(mirrored(x, y + dy, z0 + dz, 0.0));
            if k == 0 || k == last {
                point
            } else {
                point.stop(0.0)
            }
        })
        .collect();
    plan_from(robot, &points, [0.0; 2], "b-shape")
}

/// Depth of the peg-in-hole task's hole bottom (TCP height), m.
pub const PEG_BOTTOM: f64 = 0.22;
/// Height of the hole's mouth (where the insertion starts), m.
pub const PEG_MOUTH: f64 = 0.30;
/// TCP speed limit inside the hole (insertion and extraction), m/s.
pub const PEG_SPEED: f64 = 0.06;
/// Rest at the bottom of the hole, s.
pub const PEG_DWELL: f64 = 0.3;
/// Rest above the hole's mouth before the insertion, s: the arms arrive from a fast descent,
/// and the joint controllers' tracking lag must die out (about six time constants of their
/// 5 Hz poles) before the peg enters at its slow speed. Without it the optimised descent ran
/// the peg into the hole at up to 0.084 m/s.
pub const PEG_SETTLE: f64 = 0.2;

/// Above the hole at (0.55, ±0.35), tool pointing down, a 0.5 kg peg in each hand:
/// approach, stop above the mouth and settle [`PEG_SETTLE`] s, insert at most at
/// [`PEG_SPEED`], rest [`PEG_DWELL`] s at the bottom, extract as slowly, retract.
fn peg_in_hole(robot: &Robot) -> anyhow::Result<Plan> {
    let (x, y, top, down) = (0.55, 0.35, 0.45, std::f64::consts::FRAC_PI_2);
    let at = |dx: f64, z: f64| Waypoint::line(mirrored(x + dx, y, z, down));
    let points = [
        at(-0.15, top),
        at(0.0, top).stop(0.0),
        at(0.0, PEG_MOUTH).stop(PEG_SETTLE),
        at(0.0, PEG_BOTTOM).slow(PEG_SPEED).stop(PEG_DWELL),
        at(0.0, PEG_MOUTH).slow(PEG_SPEED).stop(0.0),
        at(0.0, top),
    ];
    plan_from(robot, &points, [0.5, 0.5], "peg-in-hole")
}

/// The ISO 9283 pose test: a test cube of side 0.20 m centred at (0.55, ±0.30, 0.45); its
/// diagonal plane through the edges {x min, z min} and {x max, z max}; P1 at the centre,
/// P2–P5 at 10 % of the diagonal from the corners. Each cycle visits P1, P5, P4, P3, P2
/// (the standard's order) point to point and rests [`DWELL`] s at each; the first cycle
/// approaches P1 from a start pose outside the cube, so every attempt is approached.
fn repeatability(robot: &Robot, cycles: usize) -> anyhow::Result<Task> {
    ensure!(cycles >= 2, "ISO 9283 needs at least 2 cycles");
    let side = 0.20;
    let h = side / 2.0;
    let poses = Arm::BOTH.map(|arm| {
        let c = Vector3::new(0.55, mirror(0.30, arm), 0.45);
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
    let pose = |k: usize| {
        Waypoint::line(Arm::BOTH.map(|arm| Goal {
            position: poses[arm.index()][k],
            pitch: 0.0,
        }))
        .point_to_point()
    };
    let start = Waypoint::line(mirrored(0.40, 0.30, 0.60, 0.0)).point_to_point();
    let mut points = vec![start];
    let mut order = Vec::new();
    for _ in 0..cycles {
        for k in ISO_CYCLE {
            points.push(pose(k).stop(DWELL));
            order.push(k);
        }
    }
    points.push(start);
    let plan = plan_from(robot, &points, [0.0; 2], "repeatability")?;
    // The dwell segments in path order are the attempts, in the order visited.
    let stops = (1..plan.via.len()).filter(|&i| plan.is_stop(i));
    let measurements = stops.zip(order).map(|(i, k)| (i - 1, k)).collect();
    Ok(Task {
        plan,
        iso: Some(IsoLayout {
            poses,
            measurements,
        }),
    })
}

/// The pose order of one ISO 9283 cycle (0-based: P1, P5, P4, P3, P2).
pub const ISO_CYCLE: [usize; 5] = [0, 4, 3, 2, 1];

/// Builds a task. `cycles` applies to the repeatability task (ISO 9283: 30).
pub fn build(robot: &Robot, kind: TaskKind, cycles: usize) -> anyhow::Result<Task> {
    match kind {
        TaskKind::BShape => Ok(Task {
            plan: b_shape(robot)?,
            iso: None,
        }),
        TaskKind::PegInHole => Ok(Task {
            plan: peg_in_hole(robot)?,
            iso: None,
        }),
        TaskKind::Repeatability => repeatability(robot, cycles),
        TaskKind::Excitation => crate::excitation::task(robot),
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
        #[serde(default)]
        constraints: Vec<Constraint>,
    }
    let file: PathFile = serde_json::from_str(text).context("parsing the path file")?;
    let n = file.via.len().saturating_sub(1);
    let mut plan = Plan {
        schema: Plan::VERSION,
        run_id: 0,
        segment_times: vec![1.0; n],
        transition_times: vec![0.1; n + 1],
        via: file.via,
        payload: file.payload,
        tcp_path: None,
        constraints: file.constraints,
        timing: None,
        label: "json-path".into(),
    };
    // Constraints must name existing segments before their floors can be computed.
    let indices_ok = plan
        .constraints
        .iter()
        .all(|c| (1..=n).contains(&c.segment()) && (c.segment()..=n).contains(&c.last_segment()));
    ensure!(
        n >= 1 && indices_ok,
        "a path needs 2 via points and constraints on its segments"
    );
    let (safe_tau, safe_t) = safe_timing(robot, &plan.via, &Floors::of(robot, &plan, MARGIN));
    plan.segment_times = file.segment_times.unwrap_or(safe_tau);
    plan.transition_times = file.transition_times.unwrap_or(safe_t);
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
    fn the_iso_cycle_visits_p1_p5_p4_p3_p2_and_approaches_p1_from_outside() {
        let robot = Robot::reference();
        let task = build(&robot, TaskKind::Repeatability, 3).unwrap();
        let (plan, layout) = (&task.plan, task.iso.as_ref().unwrap());
        let order: Vec<usize> = layout.measurements.iter().map(|m| m.1).collect();
        assert_eq!(order, [0, 4, 3, 2, 1].repeat(3));
        for &(segment, pose) in &layout.measurements {
            // The measured segment is a stop at the pose, entered by a move.
            let i = segment + 1;
            assert!(plan.is_stop(i) && !plan.is_stop(i - 1));
            for arm in Arm::BOTH {
                let tcp = robot
                    .arm(arm)
                    .pose(&arm_q(&plan.via[i], arm))
                    .tcp
                    .translation;
                assert!((tcp - layout.poses[arm.index()][pose]).norm() < 1e-9);
            }
        }
        // The path starts away from P1, so the first attempt at P1 is approached too.
        let first = layout.measurements[0].0 + 1;
        assert_ne!(plan.via[0], plan.via[first]);
    }

    #[test]
    fn iso9283_characteristics_match_a_hand_computation() {
        let robot = Robot::reference();
        let task = build(&robot, TaskKind::Repeatability, 3).unwrap();
        let layout = task.iso.unwrap();
        // Every pose of both arms attempted three times, off along x by +1, −1 and +3 mm:
        // barycentre +1 mm → AP_p = 1 mm; distances to it 0, 2, 2 mm → l̄ = 4/3 mm,
        // S_l = √((16/9 + 4/9 + 4/9)/2) = √(4/3) mm, RP_l = l̄ + 3·S_l.
        let offsets = [1e-3, -1e-3, 3e-3];
        let mut segments = vec![
            crate::msg::SegmentStats {
                peak_velocity: [0.0; JOINTS],
                cruise_current: None,
                cruise_end_q: None,
                peak_tcp_speed: [0.0; 2],
            };
            task.plan.segment_times.len()
        ];
        let mut seen = [0usize; 5];
        for &(segment, pose) in &layout.measurements {
            let dx = offsets[seen[pose]];
            seen[pose] += 1;
            let goals = Arm::BOTH.map(|arm| Goal {
                position: layout.poses[arm.index()][pose] + Vector3::new(dx, 0.0, 0.0),
                pitch: 0.0,
            });
            segments[segment].cruise_end_q = Some(solve_pair(&robot, &goals).unwrap());
        }
        let zeros = [0.0; JOINTS];
        let record: RunRecord = serde_json::from_value(serde_json::json!({
            "schema": <crate::msg::RunRecord as crate::Message>::VERSION, "run_id": 1, "label": "iso", "outcome": "completed",
            "trip": null, "reason": null, "planned_p_tot": 1.0, "achieved_p_tot": 1.0,
            "segment_times": [], "transition_times": [], "transitions": [],
            "segments": segments, "max_error": zeros, "rms_error": zeros,
            "final_error": zeros, "tcp_path_error": null, "worst_current_ratio": 0.0,
            "worst_velocity_ratio": 0.0, "steps": 1, "samples_file": null
        }))
        .unwrap();
        let reports = iso9283_report(&robot, &layout, &record).unwrap();
        assert_eq!(reports.len(), 10);
        let mean = 4.0 / 3.0 * 1e-3;
        let rp = mean + 3.0 * (4.0f64 / 3.0).sqrt() * 1e-3;
        for r in &reports {
            assert_eq!(r.attempts, 3);
            assert!((r.accuracy - 1e-3).abs() < 1e-9, "{r:?}");
            assert!((r.repeatability - rp).abs() < 1e-9, "{r:?}");
        }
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

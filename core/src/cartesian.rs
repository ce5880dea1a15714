//! The Cartesian side of a plan: the strokes and corners of its commanded TCP path, and the
//! segment-time floors its task constraints impose.
//!
//! A plan's joint segments are straight lines in joint space; forward kinematics bends them
//! in Cartesian space. Cartesian tasks therefore densify each straight stroke with
//! inverse-kinematics points (see [`crate::tasks`]) so that the TCP stays on the stroke, and
//! stop exactly at sharp corners (a repeated via point: the quartic transitions into and
//! out of a zero-length segment move along the incoming and outgoing lines only, so the TCP
//! reaches the corner). [`Outline`] recovers that structure from the commanded TCP points,
//! so the controller can report the accuracy per stroke and per corner.

use nalgebra::Vector3;

use crate::kinematics::arm_q;
use crate::msg::{Constraint, Plan, TcpPoint};
use crate::robot::{Arm, JOINTS, JointVec, Robot};
use crate::tuning::TCP_SPEED_MARGIN;

/// Consecutive stroke pieces whose directions differ by less than this are one stroke, rad.
const STRAIGHT: f64 = 1e-6;

/// Points per segment at which the TCP speed of a straight joint line is evaluated.
const SPEED_SAMPLES: usize = 16;

/// One straight stroke of the commanded path: via points `from..=to` lie on one line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stroke {
    /// First via point.
    pub from: usize,
    /// Last via point.
    pub to: usize,
}

/// A corner of the commanded path: where two strokes meet, or where the path stops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Corner {
    /// The via point (the first of a stop's repeated ones).
    pub via: usize,
    /// The transitions `first..=last` around the corner (one for a corner passed in motion,
    /// two or more for a stop).
    pub transitions: (usize, usize),
    /// Whether the arms come to rest there (a zero-length segment).
    pub stop: bool,
}

/// The strokes and corners of a plan's commanded TCP path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Outline {
    /// Strokes in path order.
    pub strokes: Vec<Stroke>,
    /// Corners in path order (the path's two ends are not corners).
    pub corners: Vec<Corner>,
}

/// Unit direction of each arm's TCP from `a` to `b`; `None` for an arm that does not move.
fn directions(a: &TcpPoint, b: &TcpPoint) -> [Option<Vector3<f64>>; 2] {
    std::array::from_fn(|k| {
        let d = Vector3::from(b[k]) - Vector3::from(a[k]);
        let n = d.norm();
        (n > 1e-12).then(|| d / n)
    })
}

/// Whether two pieces continue in the same direction for both arms.
fn straight_on(prev: &[Option<Vector3<f64>>; 2], next: &[Option<Vector3<f64>>; 2]) -> bool {
    prev.iter().zip(next).all(|pair| match pair {
        (Some(a), Some(b)) => a.dot(b).clamp(-1.0, 1.0).acos() < STRAIGHT,
        _ => true,
    })
}

impl Outline {
    /// The outline of `plan`'s commanded TCP path; `None` without one.
    pub fn of(plan: &Plan) -> Option<Outline> {
        let path = plan.tcp_path.as_ref()?;
        let n = plan.segment_times.len();
        let mut out = Outline {
            strokes: Vec::new(),
            corners: Vec::new(),
        };
        let mut start = 0;
        let mut heading: Option<[Option<Vector3<f64>>; 2]> = None;
        for i in 1..=n {
            if plan.is_stop(i) {
                out.close_stroke(start, i - 1);
                out.add_corner(i - 1, (i - 1, i), true, n);
                (start, heading) = (i, None);
                continue;
            }
            let dir = directions(&path[i - 1], &path[i]);
            if heading.is_some_and(|h| !straight_on(&h, &dir)) {
                out.close_stroke(start, i - 1);
                out.add_corner(i - 1, (i - 1, i - 1), false, n);
                start = i - 1;
            }
            heading = Some(dir);
        }
        out.close_stroke(start, n);
        Some(out)
    }

    fn close_stroke(&mut self, from: usize, to: usize) {
        if to > from {
            self.strokes.push(Stroke { from, to });
        }
    }

    /// Adds a corner, merging consecutive stops at one point; none at the path's ends.
    fn add_corner(&mut self, via: usize, transitions: (usize, usize), stop: bool, n: usize) {
        if let Some(last) = self.corners.last_mut()
            && stop
            && last.stop
            && last.transitions.1 == transitions.0
        {
            last.transitions.1 = transitions.1;
            return;
        }
        if via > 0 && transitions.1 < n {
            self.corners.push(Corner {
                via,
                transitions,
                stop,
            });
        }
    }
}

/// Shortest time of segment `segment` (1-based) at which neither TCP exceeds `speed` at the
/// segment's constant velocity: max over the straight joint line q(σ) = P_{i−1} + σ·δq of
/// |J_v(q(σ))·δq| / speed (TCP velocity = J_v·q̇ with q̇ = δq/τ), evaluated at
/// [`SPEED_SAMPLES`] + 1 points. 0 for a stop.
pub fn tcp_speed_floor(robot: &Robot, plan: &Plan, segment: usize, speed: f64) -> f64 {
    let (a, dq) = (plan.via[segment - 1], plan.displacement(segment));
    let mut worst: f64 = 0.0;
    for k in 0..=SPEED_SAMPLES {
        let sigma = k as f64 / SPEED_SAMPLES as f64;
        let q: [f64; JOINTS] = std::array::from_fn(|j| a[j] + sigma * dq[j]);
        worst = worst.max(tcp_speed(robot, &q, &dq));
    }
    worst / speed
}

/// The faster of the two TCP speeds |J_v(q)·q̇| at joint position `q` and velocity `qd`, m/s.
pub fn tcp_speed(robot: &Robot, q: &JointVec, qd: &JointVec) -> f64 {
    Arm::BOTH
        .iter()
        .map(|&arm| {
            let chain = robot.arm(arm);
            let jac = chain.jacobian(&chain.pose(&arm_q(q, arm)));
            let rate = nalgebra::Vector4::from(arm_q(qd, arm));
            (jac.fixed_rows::<3>(0) * rate).norm()
        })
        .fold(0.0, f64::max)
}

/// Lower bounds the task constraints put on each segment. TCP speed limits are planned at
/// (1 − max(margin, [`TCP_SPEED_MARGIN`])) of their value: see there why the margin of the
/// current and velocity limits is not enough.
#[derive(Clone, Debug, PartialEq)]
pub struct Floors {
    /// Shortest τ_i per segment, s.
    pub time: Vec<f64>,
    /// Shortest constant-velocity time τ_i − T_{i−1} − T_i per segment, s.
    pub cruise: Vec<f64>,
    /// Strokes `first..=last` whose pieces share one segment time.
    pub strokes: Vec<(usize, usize)>,
}

impl Floors {
    /// The floors of `plan`'s constraints.
    pub fn of(robot: &Robot, plan: &Plan, margin: f64) -> Floors {
        let n = plan.segment_times.len();
        let mut floors = Floors::none(n);
        for c in &plan.constraints {
            let i = c.segment() - 1;
            match c {
                Constraint::MinTime { seconds, .. } => {
                    floors.time[i] = floors.time[i].max(*seconds)
                }
                Constraint::MaxTcpSpeed { segment, speed } => {
                    let keep = 1.0 - margin.max(TCP_SPEED_MARGIN);
                    let t = tcp_speed_floor(robot, plan, *segment, speed * keep);
                    floors.time[i] = floors.time[i].max(t);
                }
                Constraint::Stop { dwell, .. } => floors.cruise[i] = floors.cruise[i].max(*dwell),
                Constraint::SameSpeed { first, last } => floors.strokes.push((*first, *last)),
            }
        }
        floors
    }

    /// Floors of a plan without constraints (every bound 0).
    pub fn none(segments: usize) -> Floors {
        Floors {
            time: vec![0.0; segments],
            cruise: vec![0.0; segments],
            strokes: Vec::new(),
        }
    }

    /// `times` with the pieces of every stroke raised to the stroke's longest time.
    pub fn same_speed(&self, mut times: Vec<f64>) -> Vec<f64> {
        for &(first, last) in &self.strokes {
            let longest = times[first - 1..last]
                .iter()
                .fold(0.0, |a: f64, t| a.max(*t));
            times[first - 1..last].fill(longest);
        }
        times
    }

    /// The shortest τ_i of segment i (1-based) for transitions `transitions`.
    pub fn segment(&self, i: usize, transitions: &[f64]) -> f64 {
        self.time[i - 1].max(transitions[i - 1] + transitions[i] + self.cruise[i - 1])
    }
}

/// Distance from `p` to the line segment a–b.
pub fn point_segment_distance(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let s = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * s)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::{self, TaskKind};

    fn plan_through(points: &[[f64; 3]], stops: &[usize]) -> Plan {
        let mut plan = tasks::build(&Robot::reference(), TaskKind::BShape, 1)
            .expect("b-shape")
            .plan;
        let mut via = Vec::new();
        let mut tcp = Vec::new();
        for (k, p) in points.iter().enumerate() {
            let q = [k as f64 * 0.01; JOINTS];
            via.push(q);
            tcp.push([*p, *p]);
            if stops.contains(&k) {
                via.push(q);
                tcp.push([*p, *p]);
            }
        }
        let n = via.len() - 1;
        plan.via = via;
        plan.tcp_path = Some(tcp);
        plan.segment_times = vec![1.0; n];
        plan.transition_times = vec![0.1; n + 1];
        plan.constraints.clear();
        plan
    }

    #[test]
    fn outline_finds_strokes_corners_and_stops() {
        // An L: three collinear points up, a stop at the corner, two points right, then a
        // turn in motion.
        let pts = [
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.1],
            [0.0, 0.0, 0.2],
            [0.0, 0.1, 0.2],
            [0.0, 0.2, 0.2],
            [0.0, 0.2, 0.1],
        ];
        let plan = plan_through(&pts, &[2]);
        // Via indices: 0 1 2 2' 3 4 5 (the stop repeats point 2 as via 3).
        let outline = Outline::of(&plan).expect("a tcp path");
        assert_eq!(
            outline.strokes,
            vec![
                Stroke { from: 0, to: 2 },
                Stroke { from: 3, to: 5 },
                Stroke { from: 5, to: 6 }
            ]
        );
        assert_eq!(
            outline.corners,
            vec![
                Corner {
                    via: 2,
                    transitions: (2, 3),
                    stop: true
                },
                Corner {
                    via: 5,
                    transitions: (5, 5),
                    stop: false
                }
            ]
        );
    }

    #[test]
    fn tcp_speed_floor_is_the_jacobian_speed_over_the_limit() {
        let robot = Robot::reference();
        let mut plan = plan_through(&[[0.0; 3], [0.0, 0.0, 0.1]], &[]);
        // Only the left elbow moves by 0.1 rad.
        plan.via[0] = [0.0, 0.3, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0];
        plan.via[1] = [0.0, 0.3, 0.7, 0.0, 0.0, 0.0, 0.0, 0.0];
        // TCP speed of a pitch joint = rate × distance from its axis to the TCP (in the
        // arm's vertical plane), largest along the line.
        let chain = robot.arm(Arm::Left);
        let lever = |q3: f64| {
            let pose = chain.pose(&[0.0, 0.3, q3, 0.0]);
            let d = pose.tcp.translation - pose.joints[2].translation;
            d.x.hypot(d.z)
        };
        let expected = (0..=SPEED_SAMPLES)
            .map(|k| lever(0.6 + 0.1 * k as f64 / SPEED_SAMPLES as f64) * 0.1)
            .fold(0.0, f64::max)
            / 0.05;
        let floor = tcp_speed_floor(&robot, &plan, 1, 0.05);
        assert!((floor - expected).abs() < 1e-12, "{floor} vs {expected}");
    }
}

//! Excitation trajectories for dynamic identification: a finite Fourier series per joint,
//! periodic, starting and ending at rest, within every limit, chosen among seeded
//! candidates for the best-conditioned base regressor, and handed to the controller as an
//! ordinary plan of closely spaced via points.
//!
//! Joint j follows q_j(t) = q_j0 + Σ_l [a_jl/(lω)·sin(lωt) − b_jl/(lω)·cos(lωt)]
//! (base frequency ω, harmonics l = 1..L), so q̇_j = Σ_l a_jl·cos(lωt) + b_jl·sin(lωt).
//! Σ_l a_jl = 0 and Σ_l l·b_jl = 0 make q̇ and q̈ vanish at t = 0 and, by periodicity, at
//! the end of every period: the run starts and ends at rest.
//!
//! The controller executes straight joint-space segments with quartic blends, so the series
//! is sampled every `via_step` seconds and every via point gets the widest blend the plan
//! allows (T = via_step/2): the executed path is C² and stays within a fraction of a
//! milliradian of the series; its acceleration ripples at 1/via_step around the series'.

use anyhow::{Context, ensure};
use nalgebra::{DMatrix, Vector3};

use crate::kinematics::arm_q;
use crate::regressor::{ARM_PARAMS, BaseStructure, arm_regressor, standard_parameters};
use crate::robot::{ARM_JOINTS, Arm, JOINTS, JointVec, Robot};
use crate::tasks::Task;

/// Options of the excitation design.
#[derive(Clone, Debug, PartialEq)]
pub struct ExcitationOptions {
    /// Period of the series, s.
    pub period: f64,
    /// Periods per run.
    pub periods: usize,
    /// Harmonics per joint.
    pub harmonics: usize,
    /// Via-point spacing of the plan, s.
    pub via_step: f64,
    /// Candidates tried (seeded).
    pub candidates: usize,
    /// Seed of the candidates.
    pub seed: u64,
    /// Largest speed as a fraction of S_limit.
    pub speed_fraction: f64,
    /// Largest current of the nominal model as a fraction of D_limit.
    pub current_fraction: f64,
    /// Distance kept from the position limits, rad.
    pub position_margin: f64,
}

impl Default for ExcitationOptions {
    fn default() -> Self {
        ExcitationOptions {
            period: 5.0,
            periods: 2,
            harmonics: 5,
            via_step: 0.02,
            candidates: 24,
            seed: 1,
            speed_fraction: 0.6,
            current_fraction: 0.75,
            position_margin: 0.2,
        }
    }
}

/// The designed series and its figures.
#[derive(Clone, Debug, PartialEq)]
pub struct Excitation {
    /// Centre q0 per joint, rad.
    pub centre: JointVec,
    /// Coefficients (a_jl, b_jl) per joint and harmonic, rad/s.
    pub coefficients: Vec<[(f64, f64); JOINTS]>,
    /// Base frequency ω, rad/s.
    pub omega: f64,
    /// Condition number of the column-normalised base regressor of each arm over one period.
    pub condition: [f64; 2],
    /// Largest |q̇|/S_limit, |i|/D_limit (nominal model) over the series.
    pub speed_ratio: f64,
    /// See `speed_ratio`.
    pub current_ratio: f64,
}

/// Centre pose of the left arm (the right arm mirrors its waist): in front of the arm,
/// elbow folded, well away from the other arm and the floor. The folded elbow keeps the
/// shoulder's gravity load low: on a plant heavier than described (0.4 kg unknown at the
/// TCP, link masses ±10 %) the measured peak current stays at 0.87–0.93 of its limit,
/// where an earlier design with the elbow at 1.2 rad reached 0.97–1.03.
const CENTRE_LEFT: [f64; ARM_JOINTS] = [0.35, -0.3, 2.0, 0.3];
/// Position amplitude per joint of an arm, rad.
const AMPLITUDE: [f64; ARM_JOINTS] = [0.6, 0.45, 0.6, 1.0];
/// Closest approach between the two arms' links, m.
const ARM_CLEARANCE: f64 = 0.2;
/// Lowest height of any joint or TCP, m.
const FLOOR: f64 = 0.1;

impl Excitation {
    /// Desired (q, q̇, q̈) at time `t`.
    pub fn sample(&self, t: f64) -> (JointVec, JointVec, JointVec) {
        let (mut q, mut qd, mut qdd) = (self.centre, [0.0; JOINTS], [0.0; JOINTS]);
        for (l, c) in self.coefficients.iter().enumerate() {
            let w = self.omega * (l + 1) as f64;
            let (s, co) = (w * t).sin_cos();
            for j in 0..JOINTS {
                let (a, b) = c[j];
                q[j] += a / w * s - b / w * co;
                qd[j] += a * co + b * s;
                qdd[j] += -a * w * s + b * w * co;
            }
        }
        (q, qd, qdd)
    }
}

/// The excitation task with default options.
pub fn task(robot: &Robot) -> anyhow::Result<Task> {
    let (task, _) = build(robot, &ExcitationOptions::default())?;
    Ok(task)
}

/// Designs the excitation and turns it into a plan.
pub fn build(robot: &Robot, opts: &ExcitationOptions) -> anyhow::Result<(Task, Excitation)> {
    ensure!(
        opts.period > 0.0 && opts.periods >= 1 && opts.harmonics >= 2 && opts.candidates >= 1,
        "excitation needs a positive period, ≥ 1 period, ≥ 2 harmonics and ≥ 1 candidate"
    );
    ensure!(
        opts.via_step > 0.0 && opts.via_step <= opts.period / 20.0,
        "the via step must be positive and at most a twentieth of the period"
    );
    let bases = Arm::BOTH.map(|arm| BaseStructure::of(robot.arm(arm), 60));
    let mut rng = crate::regressor::Draws::new(opts.seed);
    let mut best: Option<Excitation> = None;
    for _ in 0..opts.candidates {
        let Some(candidate) = candidate(robot, opts, &bases, &mut rng) else {
            continue;
        };
        if best.as_ref().is_none_or(|b| worst(&candidate) < worst(b)) {
            best = Some(candidate);
        }
    }
    let best = best.context("no excitation candidate stays within the limits")?;
    let plan = to_plan(robot, opts, &best)?;
    Ok((plan, best))
}

fn worst(e: &Excitation) -> f64 {
    e.condition[0].max(e.condition[1])
}

/// One seeded candidate scaled into the limits, or `None` if it cannot be.
fn candidate(
    robot: &Robot,
    opts: &ExcitationOptions,
    bases: &[BaseStructure; 2],
    rng: &mut crate::regressor::Draws,
) -> Option<Excitation> {
    let omega = std::f64::consts::TAU / opts.period;
    let lh = opts.harmonics;
    // Left arm coefficients; the right arm mirrors the waist.
    let mut left = vec![[(0.0, 0.0); ARM_JOINTS]; lh];
    for k in 0..ARM_JOINTS {
        let mut a: Vec<f64> = (0..lh).map(|_| rng.uniform()).collect();
        let mut b: Vec<f64> = (0..lh).map(|_| rng.uniform()).collect();
        let mean = a.iter().sum::<f64>() / lh as f64;
        a.iter_mut().for_each(|x| *x -= mean);
        let lb: f64 = b.iter().enumerate().map(|(l, x)| (l + 1) as f64 * x).sum();
        let l2: f64 = (1..=lh).map(|l| (l * l) as f64).sum();
        b.iter_mut()
            .enumerate()
            .for_each(|(l, x)| *x -= lb * (l + 1) as f64 / l2);
        // Scale to the joint's position amplitude: |Δq| ≤ Σ (|a| + |b|)/(lω).
        let reach: f64 = (0..lh)
            .map(|l| (a[l].abs() + b[l].abs()) / (omega * (l + 1) as f64))
            .sum();
        let s = AMPLITUDE[k] / reach.max(1e-9);
        for l in 0..lh {
            left[l][k] = (a[l] * s, b[l] * s);
        }
    }
    let mirror = |k: usize| if k == 0 { -1.0 } else { 1.0 };
    let mut e = Excitation {
        centre: std::array::from_fn(|j| {
            let k = j % ARM_JOINTS;
            CENTRE_LEFT[k] * if j < ARM_JOINTS { 1.0 } else { mirror(k) }
        }),
        coefficients: left
            .iter()
            .map(|c| {
                std::array::from_fn(|j| {
                    let k = j % ARM_JOINTS;
                    let (a, b) = c[k];
                    let m = if j < ARM_JOINTS { 1.0 } else { mirror(k) };
                    (a * m, b * m)
                })
            })
            .collect(),
        omega,
        condition: [f64::INFINITY; 2],
        speed_ratio: 0.0,
        current_ratio: 0.0,
    };
    // Shrink until every limit holds (currents are not linear in the amplitude).
    for _ in 0..30 {
        let (speed, current, feasible) = check(robot, opts, &e);
        let scale = (opts.speed_fraction / speed)
            .min(opts.current_fraction / current)
            .min(1.0);
        if feasible && scale >= 1.0 {
            e.speed_ratio = speed;
            e.current_ratio = current;
            e.condition = std::array::from_fn(|a| condition(robot, Arm::BOTH[a], &bases[a], &e));
            return Some(e);
        }
        let scale = if feasible { scale * 0.99 } else { 0.85 };
        for c in e.coefficients.iter_mut() {
            for x in c.iter_mut() {
                *x = (x.0 * scale, x.1 * scale);
            }
        }
    }
    None
}

/// (max speed ratio, max nominal current ratio, positions/clearance/floor all fine) over a
/// period.
fn check(robot: &Robot, opts: &ExcitationOptions, e: &Excitation) -> (f64, f64, bool) {
    let (mut speed, mut current, mut ok) = (0.0f64, 0.0f64, true);
    let theta = Arm::BOTH.map(|arm| standard_parameters(robot, arm, 0.0));
    let n = (opts.period / 0.01).ceil() as usize;
    for s in 0..=n {
        let (q, qd, qdd) = e.sample(s as f64 * opts.period / n as f64);
        for j in 0..JOINTS {
            let lim = &robot.limits[j];
            ok &= q[j] >= lim.lower + opts.position_margin
                && q[j] <= lim.upper - opts.position_margin;
            speed = speed.max(qd[j].abs() / lim.velocity);
        }
        for arm in Arm::BOTH {
            let part = |v: &JointVec| arm_q(v, arm);
            // The blends' acceleration peaks at 1.5× the series'.
            let ripple = part(&qdd).map(|a| 1.5 * a);
            let y = arm_regressor(robot.arm(arm), &part(&q), &part(&qd), &ripple);
            for k in 0..ARM_JOINTS {
                let d = &robot.drives[arm.offset() + k];
                let tau: f64 = y[k]
                    .iter()
                    .zip(&theta[arm.index()])
                    .map(|(a, b)| a * b)
                    .sum();
                current = current.max(tau.abs() / d.torque_per_amp() / d.current_limit);
            }
        }
        ok &= clear(robot, &q);
    }
    (speed, current, ok)
}

/// The arms keep their distance from each other and from the floor at `q`.
fn clear(robot: &Robot, q: &JointVec) -> bool {
    let points = Arm::BOTH.map(|arm| {
        let chain = robot.arm(arm);
        let pose = chain.pose(&crate::kinematics::arm_q(q, arm));
        let mut corners: Vec<Vector3<f64>> = pose.joints.iter().map(|f| f.translation).collect();
        corners.push(pose.tcp.translation);
        // Five points along each link from joint 2 on.
        let mut pts = Vec::new();
        for w in corners[1..].windows(2) {
            for i in 0..=4 {
                pts.push(w[0] + (w[1] - w[0]) * (f64::from(i) / 4.0));
            }
        }
        pts
    });
    let floor = points.iter().flatten().all(|p| p.z >= FLOOR);
    let apart = points[0]
        .iter()
        .all(|a| points[1].iter().all(|b| (a - b).norm() >= ARM_CLEARANCE));
    floor && apart
}

/// Condition number of the column-normalised base regressor of `arm` over one period.
pub fn condition(robot: &Robot, arm: Arm, base: &BaseStructure, e: &Excitation) -> f64 {
    let n = 200;
    let period = std::f64::consts::TAU / e.omega;
    let mut w = DMatrix::zeros(n * ARM_JOINTS, base.rank());
    for s in 0..n {
        let (q, qd, qdd) = e.sample(period * s as f64 / n as f64);
        let part = |v: &JointVec| arm_q(v, arm);
        let y = arm_regressor(robot.arm(arm), &part(&q), &part(&qd), &part(&qdd));
        for k in 0..ARM_JOINTS {
            for (c, &col) in base.independent.iter().enumerate() {
                w[(s * ARM_JOINTS + k, c)] = y[k][col];
            }
        }
    }
    normalised_condition(w)
}

/// Condition number of `w` with unit-norm columns (∞ for a zero column).
pub fn normalised_condition(mut w: DMatrix<f64>) -> f64 {
    for mut c in w.column_iter_mut() {
        let n = c.norm();
        if n == 0.0 {
            return f64::INFINITY;
        }
        c /= n;
    }
    let s = w.singular_values();
    let (max, min) = (s.max(), s.min());
    if min > 0.0 { max / min } else { f64::INFINITY }
}

/// The plan: via points every `via_step` over all periods, each with the widest blend.
fn to_plan(robot: &Robot, opts: &ExcitationOptions, e: &Excitation) -> anyhow::Result<Task> {
    let total = opts.period * opts.periods as f64;
    let n = (total / opts.via_step).round() as usize;
    let step = total / n as f64;
    let via: Vec<JointVec> = (0..=n).map(|i| e.sample(i as f64 * step).0).collect();
    let text = serde_json::json!({
        "via": via,
        "segment_times": vec![step; n],
        "transition_times": vec![step / 2.0; n + 1],
    })
    .to_string();
    let mut task = crate::tasks::from_json(robot, &text).context("excitation plan")?;
    task.plan.label = "excitation".into();
    debug_assert_eq!(ARM_PARAMS, 52);
    Ok(task)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Message;

    #[test]
    fn excitation_is_periodic_at_rest_and_well_conditioned() {
        let robot = Robot::reference();
        let (task, e) = build(&robot, &ExcitationOptions::default()).unwrap();
        task.plan.validate().unwrap();
        task.plan.check_limits(&robot).unwrap();
        let (q0, qd0, qdd0) = e.sample(0.0);
        let (q1, qd1, _) = e.sample(5.0);
        for j in 0..JOINTS {
            assert!(qd0[j].abs() < 1e-12 && qdd0[j].abs() < 1e-12);
            assert!((q0[j] - q1[j]).abs() < 1e-9 && qd1[j].abs() < 1e-9);
        }
        assert!(e.speed_ratio <= 0.6 + 1e-9 && e.current_ratio <= 0.75 + 1e-9);
        eprintln!(
            "condition {:?}, speed {:.3}, current {:.3}",
            e.condition, e.speed_ratio, e.current_ratio
        );
        assert!(e.condition.iter().all(|c| *c < 1e3), "{:?}", e.condition);
        assert!(
            (task.plan.p_tot() - 10.02).abs() < 1e-9,
            "{}",
            task.plan.p_tot()
        );
    }
}

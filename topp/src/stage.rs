//! Per-grid-point dynamics coefficients and the linear constraint rows built from them.

use octotwin_core::Robot;
use octotwin_core::dynamics::RobotModel;
use octotwin_core::robot::{ARM_JOINTS, Arm, JOINTS, JointVec};

use crate::Limits;
use crate::path::Path;

/// One one-sided constraint row α·u + β·x ≤ γ in (u, x) = (s̈, ṡ²).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Row {
    pub alpha: f64,
    pub beta: f64,
    pub gamma: f64,
}

/// At most four rows per joint: current upper/lower, voltage upper/lower.
pub(crate) const ROWS_PER_STAGE: usize = 4 * JOINTS;

/// The path's dynamics at one grid point: ID = a·u + b·x + c (joint torques).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Stage {
    a: JointVec,
    b: JointVec,
    c: JointVec,
    dq: JointVec,
    /// Coulomb torque assumed on the upper / lower side of each joint's rows.
    coulomb_hi: JointVec,
    coulomb_lo: JointVec,
    /// Velocity-limit bound x̂ = min_j ((1 − m)·S_j / |q′_j|)² (0 at a stop).
    pub x_max: f64,
}

/// Per-joint drive constants used by the rows.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Drives {
    torque_per_amp: JointVec,
    resistance: JointVec,
    back_emf: JointVec,
    viscous: JointVec,
    current: JointVec,
    voltage: f64,
    voltage_on: bool,
}

impl Drives {
    /// Drive constants of `robot` with limits scaled by (1 − m).
    pub fn new(robot: &Robot, limits: &Limits) -> Drives {
        let d = &robot.drives;
        Drives {
            torque_per_amp: std::array::from_fn(|j| d[j].torque_per_amp()),
            resistance: std::array::from_fn(|j| d[j].resistance),
            back_emf: std::array::from_fn(|j| d[j].kb * d[j].gear),
            viscous: std::array::from_fn(|j| d[j].viscous),
            current: std::array::from_fn(|j| {
                limits.scale() * limits.current_scale[j] * d[j].current_limit
            }),
            voltage: limits.scale() * robot.electronics.bus_voltage,
            voltage_on: limits.voltage,
        }
    }
}

/// Coefficients a, b, c of every grid point: c = ID(q,0,0) (gravity), a = ID(q,0,q′) without
/// gravity (= M·q′), b = ID(q,q′,q″) without gravity (= M·q″ + C(q,q′)·q′).
pub(crate) fn stages(
    robot: &Robot,
    model: &RobotModel,
    payload: [f64; 2],
    path: &Path,
    limits: &Limits,
) -> Vec<Stage> {
    let mut stages = joint_stages(robot, model, payload, path, limits);
    smooth_velocity_bound(&mut stages, limits.velocity_window);
    stages
}

/// Replaces each moving stage's velocity bound by the lowest one within `window` grid points
/// on either side (stops excluded, they keep x = 0). A bound that dips for a few points (a
/// short transition of the path) then holds the profile on a plateau instead of a dive and
/// a climb at full current a few milliseconds apart, which no drive follows without
/// overshooting its current.
fn smooth_velocity_bound(stages: &mut [Stage], window: usize) {
    if window == 0 {
        return;
    }
    let raw: Vec<f64> = stages.iter().map(|s| s.x_max).collect();
    for (i, stage) in stages.iter_mut().enumerate() {
        if raw[i] == 0.0 {
            continue;
        }
        let (lo, hi) = (i.saturating_sub(window), (i + window).min(raw.len() - 1));
        stage.x_max = raw[lo..=hi]
            .iter()
            .filter(|x| **x > 0.0)
            .fold(f64::INFINITY, |m, x| m.min(*x));
    }
}

fn joint_stages(
    robot: &Robot,
    model: &RobotModel,
    payload: [f64; 2],
    path: &Path,
    limits: &Limits,
) -> Vec<Stage> {
    let speed = robot.velocity_limits().map(|v| limits.scale() * v);
    (0..path.len())
        .map(|i| {
            let (q, dq, ddq) = (path.q(i), path.dq(i), path.ddq(i));
            let (mut a, mut b, mut c) = ([0.0; JOINTS], [0.0; JOINTS], [0.0; JOINTS]);
            for arm in Arm::BOTH {
                let o = arm.offset();
                let part =
                    |v: &JointVec| -> [f64; ARM_JOINTS] { std::array::from_fn(|k| v[o + k]) };
                let m = &model.arms[arm.index()];
                let frames = m.frames(&part(q), payload[arm.index()]);
                let zero = [0.0; ARM_JOINTS];
                c[o..o + ARM_JOINTS].copy_from_slice(&m.rnea(&frames, &zero, &zero, 1.0));
                a[o..o + ARM_JOINTS].copy_from_slice(&m.rnea(&frames, &zero, &part(dq), 0.0));
                b[o..o + ARM_JOINTS].copy_from_slice(&m.rnea(&frames, &part(dq), &part(ddq), 0.0));
            }
            let (coulomb_hi, coulomb_lo) = coulomb(robot, path, i);
            let x_max = if path.is_stop(i) {
                0.0
            } else {
                (0..JOINTS)
                    .filter(|&j| dq[j] != 0.0)
                    .map(|j| (speed[j] / dq[j].abs()).powi(2))
                    .fold(path.x_cap(i), f64::min)
            };
            Stage {
                a,
                b,
                c,
                dq: *dq,
                coulomb_hi,
                coulomb_lo,
                x_max,
            }
        })
        .collect()
}

/// Coulomb torque Fc·sign(q′_j) for the upper and the lower side of the rows at grid point
/// `i`: where q′_j does not keep one strict sign over points i−1..i+1 the worse sign is taken
/// for each side (+Fc upper, −Fc lower). So it is at the ends and at stops, where the profile
/// rests (q̇ = 0) and the friction may take any value in [−Fc, Fc].
fn coulomb(robot: &Robot, path: &Path, i: usize) -> (JointVec, JointVec) {
    let rest = i == 0 || i + 1 == path.len() || path.is_stop(i);
    let near = i.saturating_sub(1)..=(i + 1).min(path.len() - 1);
    let mut hi = [0.0; JOINTS];
    let mut lo = [0.0; JOINTS];
    for j in 0..JOINTS {
        let fc = robot.drives[j].coulomb;
        let signs = near.clone().map(|k| path.dq(k)[j]);
        let (pos, neg) = signs.fold((true, true), |(p, n), v| (p && v > 0.0, n && v < 0.0));
        (hi[j], lo[j]) = match (pos && !rest, neg && !rest) {
            (true, _) => (fc, fc),
            (_, true) => (-fc, -fc),
            _ => (fc, -fc),
        };
    }
    (hi, lo)
}

/// A linear bound w ≈ slope·x + offset on √x, valid over the stage's x range.
#[derive(Clone, Copy)]
struct Affine {
    slope: f64,
    offset: f64,
}

/// Tangent at x̄ > 0: √x ≤ (x + x̄)/(2√x̄) for every x ≥ 0 (√ is concave).
fn tangent(x_bar: f64) -> Affine {
    let r = x_bar.sqrt();
    Affine {
        slope: 0.5 / r,
        offset: 0.5 * r,
    }
}

/// Secant through (0, 0) and (x̂, √x̂): √x ≥ x/√x̂ on [0, x̂].
fn secant(x_max: f64) -> Affine {
    Affine {
        slope: if x_max > 0.0 && x_max.is_finite() {
            1.0 / x_max.sqrt()
        } else {
            0.0
        },
        offset: 0.0,
    }
}

impl Stage {
    /// The rows of this stage, linearised at `x_bar` (> 0), appended to `out`:
    /// |i_j| ≤ I_j and, when on, |v_j| ≤ V with
    /// i_j = (a_j u + b_j x + c_j + Fc_j σ_j + Fv_j q′_j √x)/(N Kt)_j and
    /// v_j = R_j i_j + Kb_j N_j q′_j √x. Each √x is replaced by the bound that makes the row
    /// stricter: the tangent where the term pushes towards the limit, the secant otherwise.
    pub fn rows(&self, d: &Drives, x_bar: f64, out: &mut Vec<Row>) {
        let (up, down) = (tangent(x_bar.max(1e-300)), secant(self.x_max));
        for j in 0..JOINTS {
            let k = 1.0 / d.torque_per_amp[j];
            // Current per unit of (u, x, 1) and the √x coefficient κ.
            let (ia, ib) = (self.a[j] * k, self.b[j] * k);
            let (ic_hi, ic_lo) = (
                (self.c[j] + self.coulomb_hi[j]) * k,
                (self.c[j] + self.coulomb_lo[j]) * k,
            );
            let kappa = d.viscous[j] * self.dq[j] * k;
            push_pair(
                out,
                (ia, ib),
                (ic_hi, ic_lo),
                kappa,
                d.current[j],
                (up, down),
            );
            if d.voltage_on {
                let r = d.resistance[j];
                let kappa_v = r * kappa + d.back_emf[j] * self.dq[j];
                let consts = (r * ic_hi, r * ic_lo);
                push_pair(
                    out,
                    (r * ia, r * ib),
                    consts,
                    kappa_v,
                    d.voltage,
                    (up, down),
                );
            }
        }
    }
}

/// Rows for −limit ≤ A·u + B·x + C + κ√x ≤ limit, with C = c_hi on the upper and c_lo on
/// the lower side and √x bounded by `over` (≥ √x) or `under` (≤ √x) as each side needs.
fn push_pair(
    out: &mut Vec<Row>,
    (ca, cb): (f64, f64),
    (c_hi, c_lo): (f64, f64),
    kappa: f64,
    limit: f64,
    (over, under): (Affine, Affine),
) {
    // Upper side: κ√x ≤ κ·over if κ > 0, ≤ κ·under if κ < 0.
    let w = if kappa > 0.0 { over } else { under };
    out.push(Row {
        alpha: ca,
        beta: cb + kappa * w.slope,
        gamma: limit - c_hi - kappa * w.offset,
    });
    // Lower side, as −(…) ≤ limit: κ√x ≥ κ·under if κ > 0, ≥ κ·over if κ < 0.
    let w = if kappa > 0.0 { under } else { over };
    out.push(Row {
        alpha: -ca,
        beta: -(cb + kappa * w.slope),
        gamma: limit + c_lo + kappa * w.offset,
    });
}

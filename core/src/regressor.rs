//! The rigid-body dynamics of one arm written linear in its parameters, τ = Y(q, q̇, q̈)·θ,
//! for identification and for excitation design.
//!
//! Standard parameters of one arm, [`ARM_PARAMS`] = 52, in this order:
//! - per link k = 1..4 (ten each, in the frame of joint k): the inertia tensor about the
//!   joint origin XX, XY, XZ, YY, YZ, ZZ (tensor entries), the first moments MX, MY, MZ
//!   (mass × centre of mass) and the mass M; a point-mass payload at the TCP is part of
//!   link 4;
//! - per joint: the reflected rotor inertia Ia = N²·Jm (acts on q̈_k only), viscous
//!   friction Fv (on q̇_k) and Coulomb friction Fc (on sign q̇_k).
//!
//! Newton–Euler in world coordinates with gravity as a base acceleration: joint origin
//! accelerations a_k, angular velocities ω_k and accelerations ω̇_k as in the twin's RNEA;
//! link k's force and moment about its joint origin are, with h = R·(MX, MY, MZ) and
//! I = R·I_o·Rᵀ,
//!   f = M·a_k + ω̇_k × h + ω_k × (ω_k × h),  n = I·ω̇_k + ω_k × (I·ω_k) + h × a_k,
//! both linear in the parameters; τ_i = z_i · Σ_{k ≥ i} (n_k + (p_k − p_i) × f_k).
//!
//! Not all 52 parameters act independently on the torques: [`BaseStructure`] finds the
//! identifiable (base) combinations numerically by pivoted Gram–Schmidt (a QR) of a
//! regressor from random states.

use nalgebra::{DMatrix, Matrix3, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardUniform};

use crate::robot::{ARM_JOINTS, Arm, ArmChain, Robot};
use crate::statics::GRAVITY;

/// Inertial parameters per link.
pub const LINK_PARAMS: usize = 10;
/// Standard parameters of one arm: 4 × 10 inertial + 4 rotor inertias + 4 viscous + 4
/// Coulomb.
pub const ARM_PARAMS: usize = ARM_JOINTS * LINK_PARAMS + 3 * ARM_JOINTS;
/// Column of joint k's rotor inertia.
pub const fn rotor_col(k: usize) -> usize {
    ARM_JOINTS * LINK_PARAMS + k
}
/// Column of joint k's viscous friction.
pub const fn viscous_col(k: usize) -> usize {
    ARM_JOINTS * LINK_PARAMS + ARM_JOINTS + k
}
/// Column of joint k's Coulomb friction.
pub const fn coulomb_col(k: usize) -> usize {
    ARM_JOINTS * LINK_PARAMS + 2 * ARM_JOINTS + k
}

const LINK_NAMES: [&str; LINK_PARAMS] = ["XX", "XY", "XZ", "YY", "YZ", "ZZ", "MX", "MY", "MZ", "M"];

/// Name of standard parameter `i` of an arm, e.g. `MX4`, `Ia2`, `Fc1`.
pub fn param_name(i: usize) -> String {
    let links = ARM_JOINTS * LINK_PARAMS;
    if i < links {
        format!("{}{}", LINK_NAMES[i % LINK_PARAMS], i / LINK_PARAMS + 1)
    } else {
        let k = (i - links) % ARM_JOINTS + 1;
        let kind = ["Ia", "Fv", "Fc"][((i - links) / ARM_JOINTS).min(2)];
        format!("{kind}{k}")
    }
}

/// One row block of the regressor: 4 torques × 52 parameters, row-major.
pub type ArmRegressor = [[f64; ARM_PARAMS]; ARM_JOINTS];

/// The regressor of one arm at (q, q̇, q̈): τ = Y·θ.
pub fn arm_regressor(
    chain: &ArmChain,
    q: &[f64; ARM_JOINTS],
    qd: &[f64; ARM_JOINTS],
    qdd: &[f64; ARM_JOINTS],
) -> ArmRegressor {
    let pose = chain.pose(q);
    let p = |k: usize| pose.joints[k].translation;
    let z: [Vector3<f64>; ARM_JOINTS] = std::array::from_fn(|k| pose.axis(chain, k));
    let (mut w, mut wd) = (Vector3::zeros(), Vector3::zeros());
    let mut a = Vector3::new(0.0, 0.0, GRAVITY);
    let mut prev = p(0);
    let mut y = [[0.0; ARM_PARAMS]; ARM_JOINTS];
    for k in 0..ARM_JOINTS {
        let d = p(k) - prev;
        a += wd.cross(&d) + w.cross(&w.cross(&d));
        wd += z[k] * qdd[k] + w.cross(&(z[k] * qd[k]));
        w += z[k] * qd[k];
        prev = p(k);
        let r = pose.joints[k].rotation;
        let mut put = |col: usize, f: Vector3<f64>, n: Vector3<f64>| {
            for i in 0..=k {
                y[i][col] = z[i].dot(&(n + (p(k) - p(i)).cross(&f)));
            }
        };
        let base = k * LINK_PARAMS;
        let unit = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
        for (c, (i, j)) in unit.into_iter().enumerate() {
            let mut e = Matrix3::zeros();
            e[(i, j)] = 1.0;
            e[(j, i)] = 1.0;
            let inertia = r * e * r.transpose();
            put(
                base + c,
                Vector3::zeros(),
                inertia * wd + w.cross(&(inertia * w)),
            );
        }
        for l in 0..3 {
            let h = r.column(l).into_owned();
            put(
                base + 6 + l,
                wd.cross(&h) + w.cross(&w.cross(&h)),
                h.cross(&a),
            );
        }
        put(base + 9, a, Vector3::zeros());
        y[k][rotor_col(k)] = qdd[k];
        y[k][viscous_col(k)] = qd[k];
        y[k][coulomb_col(k)] = sign(qd[k]);
    }
    y
}

/// sign(v) with sign(0) = 0.
pub fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The standard parameters of `arm` of `robot` with a point mass `payload` (kg) at the TCP.
pub fn standard_parameters(robot: &Robot, arm: Arm, payload: f64) -> [f64; ARM_PARAMS] {
    let chain = robot.arm(arm);
    let mut theta = [0.0; ARM_PARAMS];
    for (k, link) in chain.links.iter().enumerate() {
        let mut body = link_parameters(link.mass, &link.com, &link.inertia);
        if k == ARM_JOINTS - 1 && payload != 0.0 {
            let point = link_parameters(payload, &chain.tcp.translation, &Matrix3::zeros());
            for (b, p) in body.iter_mut().zip(point) {
                *b += p;
            }
        }
        theta[k * LINK_PARAMS..(k + 1) * LINK_PARAMS].copy_from_slice(&body);
    }
    for k in 0..ARM_JOINTS {
        let d = &robot.drives[arm.offset() + k];
        theta[rotor_col(k)] = d.reflected_inertia();
        theta[viscous_col(k)] = d.viscous;
        theta[coulomb_col(k)] = d.coulomb;
    }
    theta
}

/// [XX XY XZ YY YZ ZZ MX MY MZ M] of a body of `mass` with centre of mass `com` and inertia
/// `inertia` about it (parallel-axis theorem to the frame origin).
pub fn link_parameters(mass: f64, com: &Vector3<f64>, inertia: &Matrix3<f64>) -> [f64; 10] {
    let io = inertia + (Matrix3::identity() * com.norm_squared() - com * com.transpose()) * mass;
    let h = com * mass;
    [
        io[(0, 0)],
        io[(0, 1)],
        io[(0, 2)],
        io[(1, 1)],
        io[(1, 2)],
        io[(2, 2)],
        h.x,
        h.y,
        h.z,
        mass,
    ]
}

/// Writes standard parameters back into `arm` of `robot`: mass, centre of mass = first
/// moment / mass, inertia about the centre of mass, rotor inertia (through the gear ratio),
/// friction. Fails on a non-positive mass (a non-physical parameter set).
pub fn apply_parameters(
    robot: &mut Robot,
    arm: Arm,
    theta: &[f64; ARM_PARAMS],
) -> anyhow::Result<()> {
    for k in 0..ARM_JOINTS {
        let t = &theta[k * LINK_PARAMS..(k + 1) * LINK_PARAMS];
        let mass = t[9];
        anyhow::ensure!(
            mass.is_finite() && mass > 0.0,
            "link {} of the {} arm gets the non-physical mass {mass} kg",
            k + 1,
            arm.name()
        );
        let com = Vector3::new(t[6], t[7], t[8]) / mass;
        let io = Matrix3::new(t[0], t[1], t[2], t[1], t[3], t[4], t[2], t[4], t[5]);
        let link = &mut robot.arms[arm.index()].links[k];
        link.mass = mass;
        link.com = com;
        link.inertia =
            io - (Matrix3::identity() * com.norm_squared() - com * com.transpose()) * mass;
    }
    for k in 0..ARM_JOINTS {
        let d = &mut robot.drives[arm.offset() + k];
        let (ia, fv, fc) = (
            theta[rotor_col(k)],
            theta[viscous_col(k)],
            theta[coulomb_col(k)],
        );
        anyhow::ensure!(
            ia > 0.0 && fv >= 0.0 && fc >= 0.0,
            "joint {} of the {} arm gets a non-physical rotor inertia or friction \
             (Ia {ia}, Fv {fv}, Fc {fc})",
            k + 1,
            arm.name()
        );
        d.rotor_inertia = ia / (d.gear * d.gear);
        d.viscous = fv;
        d.coulomb = fc;
    }
    Ok(())
}

/// Seeded uniform draws in [−1, 1) for sample states and excitation candidates (ChaCha8:
/// the same seed, the same sequence, on every platform).
#[derive(Clone, Debug)]
pub struct Draws(ChaCha8Rng);

impl Draws {
    /// A stream from `seed`.
    pub fn new(seed: u64) -> Draws {
        Draws(ChaCha8Rng::seed_from_u64(seed))
    }

    /// Uniform in [−1, 1).
    pub fn uniform(&mut self) -> f64 {
        2.0 * Distribution::<f64>::sample(&StandardUniform, &mut self.0) - 1.0
    }
}

/// Which standard parameters of an arm are identifiable and how the others regroup into
/// them: β = θ[independent] + K·θ[dependent] (columns with no effect at all are dependent
/// with a zero row in K).
#[derive(Clone, Debug, PartialEq)]
pub struct BaseStructure {
    /// Columns of the base parameters, in pivot order.
    pub independent: Vec<usize>,
    /// The other columns.
    pub dependent: Vec<usize>,
    /// b × (52 − b): W_dependent = W_independent · K.
    pub regroup: DMatrix<f64>,
}

impl BaseStructure {
    /// The base structure of `chain` from the regressor at `samples` pseudo-random states
    /// (a fixed sequence: the same chain gives the same structure).
    pub fn of(chain: &ArmChain, samples: usize) -> BaseStructure {
        let mut rng = Draws::new(0);
        let mut next = move || rng.uniform();
        let mut w = DMatrix::zeros(samples * ARM_JOINTS, ARM_PARAMS);
        for s in 0..samples {
            let q = std::array::from_fn(|_| 3.0 * next());
            let qd = std::array::from_fn(|_| 2.0 * next());
            let qdd = std::array::from_fn(|_| 5.0 * next());
            let y = arm_regressor(chain, &q, &qd, &qdd);
            for (i, row) in y.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    w[(s * ARM_JOINTS + i, c)] = *v;
                }
            }
        }
        BaseStructure::from_regressor(&w)
    }

    /// The base structure of a regressor matrix (rows: samples, columns: the 52 standard
    /// parameters): pivoted Gram–Schmidt on unit-norm columns, rank by Gautier's tolerance.
    pub fn from_regressor(w: &DMatrix<f64>) -> BaseStructure {
        let cols = w.ncols();
        let norms: Vec<f64> = (0..cols).map(|c| w.column(c).norm()).collect();
        let largest = norms
            .iter()
            .copied()
            .fold(0.0, f64::max)
            .max(f64::MIN_POSITIVE);
        // Unit columns (zero columns stay zero and are never chosen).
        let mut v = w.clone();
        for (c, n) in norms.iter().enumerate() {
            let scale = if *n > 1e-12 * largest { 1.0 / n } else { 0.0 };
            v.column_mut(c).scale_mut(scale);
        }
        let tol = w.nrows() as f64 * f64::EPSILON * 1e3;
        let mut independent = Vec::new();
        let mut remaining: Vec<usize> = (0..cols).collect();
        loop {
            let best = remaining
                .iter()
                .enumerate()
                .map(|(i, &c)| (i, c, v.column(c).norm()))
                .max_by(|a, b| a.2.total_cmp(&b.2));
            let Some((i, c, norm)) = best else { break };
            if norm <= tol.max(1e-8) {
                break;
            }
            remaining.remove(i);
            independent.push(c);
            let q = v.column(c) / norm;
            for &o in &remaining {
                let proj = q.dot(&v.column(o));
                let mut col = v.column_mut(o);
                col.axpy(-proj, &q, 1.0);
            }
        }
        remaining.sort_unstable();
        let w1 = w.select_columns(&independent);
        let w2 = w.select_columns(&remaining);
        // K = W1⁺·W2 (W1 has full column rank).
        let regroup = w1
            .clone()
            .svd(true, true)
            .solve(&w2, 1e-12)
            .unwrap_or_else(|_| DMatrix::zeros(independent.len(), remaining.len()));
        BaseStructure {
            independent,
            dependent: remaining,
            regroup,
        }
    }

    /// Number of base parameters.
    pub fn rank(&self) -> usize {
        self.independent.len()
    }

    /// β = θ_independent + K·θ_dependent.
    pub fn base_of(&self, theta: &[f64]) -> Vec<f64> {
        (0..self.rank())
            .map(|i| {
                theta[self.independent[i]]
                    + self
                        .dependent
                        .iter()
                        .enumerate()
                        .map(|(j, &c)| self.regroup[(i, j)] * theta[c])
                        .sum::<f64>()
            })
            .collect()
    }

    /// Standard parameters whose base parameters are `beta`: the dependent ones keep their
    /// values in `prior`, only the independent ones move, θ_ind = β − K·θ_dep.
    pub fn standard_from_base(&self, beta: &[f64], prior: &[f64]) -> Vec<f64> {
        let mut theta = prior.to_vec();
        let regrouped = self.base_of(prior);
        for (i, &c) in self.independent.iter().enumerate() {
            theta[c] = prior[c] + beta[i] - regrouped[i];
        }
        theta
    }

    /// The standard parameters that enter base parameter `i`, as (column, coefficient):
    /// its own column (coefficient 1) first, then those regrouped into it (a coefficient
    /// within 10⁻⁹ of zero is the regrouping's rounding, not a term).
    pub fn terms(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let regrouped = self
            .dependent
            .iter()
            .enumerate()
            .map(move |(j, &c)| (c, self.regroup[(i, j)]))
            .filter(|(_, k)| k.abs() > 1e-9);
        std::iter::once((self.independent[i], 1.0)).chain(regrouped)
    }

    /// A readable form of base parameter `i`, e.g. `MX3 + 0.36·M4`.
    pub fn describe(&self, i: usize) -> String {
        let mut s = param_name(self.independent[i]);
        for (c, k) in self.terms(i).skip(1) {
            let sign = if k < 0.0 { '−' } else { '+' };
            s.push_str(&format!(" {sign} {:.4}·{}", k.abs(), param_name(c)));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regressor_gravity_matches_the_static_formula() {
        let robot = Robot::reference();
        for arm in Arm::BOTH {
            let chain = robot.arm(arm);
            let theta = standard_parameters(&robot, arm, 0.7);
            let q = [0.4, -0.3, 0.9, -0.5];
            let y = arm_regressor(chain, &q, &[0.0; 4], &[0.0; 4]);
            let want = chain.gravity_torques(&chain.pose(&q), 0.7);
            for k in 0..ARM_JOINTS {
                let got: f64 = y[k].iter().zip(&theta).map(|(a, b)| a * b).sum();
                assert!(
                    (got - want[k]).abs() < 1e-9,
                    "joint {k}: {got} vs {}",
                    want[k]
                );
            }
        }
    }

    #[test]
    fn parameters_round_trip_through_the_robot() {
        let robot = Robot::reference();
        let theta = standard_parameters(&robot, Arm::Right, 0.0);
        let mut copy = robot.clone();
        apply_parameters(&mut copy, Arm::Right, &theta).unwrap();
        let back = standard_parameters(&copy, Arm::Right, 0.0);
        for (a, b) in theta.iter().zip(back) {
            assert!((a - b).abs() < 1e-12);
        }
        let mut bad = theta;
        bad[9] = -1.0;
        assert!(apply_parameters(&mut copy, Arm::Right, &bad).is_err());
    }

    #[test]
    fn base_structure_of_the_reference_arm() {
        let robot = Robot::reference();
        let base = BaseStructure::of(robot.arm(Arm::Left), 60);
        // A z-y-y-y arm: 24 inertial + rotor base parameters, plus 8 friction ones.
        assert_eq!(base.rank(), 32, "{:?}", base.independent);
        for k in 0..ARM_JOINTS {
            assert!(base.independent.contains(&viscous_col(k)));
            assert!(base.independent.contains(&coulomb_col(k)));
        }
        // Link 1's mass and first moments have no effect.
        for c in [6, 7, 8, 9] {
            assert!(base.dependent.contains(&c));
        }
        // The regrouping reproduces the dependent columns: W·θ = W1·β for any θ.
        let theta = standard_parameters(&robot, Arm::Left, 0.3);
        let beta = base.base_of(&theta);
        let (q, qd, qdd) = (
            [0.2, 0.5, -0.7, 1.1],
            [0.3, -0.8, 0.4, 1.0],
            [2.0, -1.0, 0.5, 3.0],
        );
        let y = arm_regressor(robot.arm(Arm::Left), &q, &qd, &qdd);
        for row in &y {
            let full: f64 = row.iter().zip(&theta).map(|(a, b)| a * b).sum();
            let reduced: f64 = base
                .independent
                .iter()
                .zip(&beta)
                .map(|(&c, b)| row[c] * b)
                .sum();
            assert!(
                (full - reduced).abs() < 1e-8 * full.abs().max(1.0),
                "{full} vs {reduced}"
            );
        }
        // And back: a standard vector with those base parameters.
        let prior = standard_parameters(&robot, Arm::Left, 0.0);
        let fitted = base.standard_from_base(&beta, &prior);
        let again = base.base_of(&fitted);
        for (a, b) in beta.iter().zip(again) {
            assert!((a - b).abs() < 1e-9);
        }
    }

    #[test]
    fn names_cover_every_column() {
        assert_eq!(param_name(0), "XX1");
        assert_eq!(param_name(39), "M4");
        assert_eq!(param_name(rotor_col(1)), "Ia2");
        assert_eq!(param_name(viscous_col(3)), "Fv4");
        assert_eq!(param_name(coulomb_col(0)), "Fc1");
    }
}

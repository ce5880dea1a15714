//! The dynamics against the reference: the per-body Newton–Euler and composite-rigid-body
//! sums in 3-D vectors the twin used before its spatial-vector algorithms (kept here as they
//! were), over random states and payloads. The two must agree to 1e-12 (N·m, kg·m², J).

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use octotwin_core::dynamics::{ArmModel, GRAVITY, RobotModel};
use octotwin_core::kinematics::arm_q;
use octotwin_core::{ARM_JOINTS, Arm, JointVec, Robot, statics};
use proptest::prelude::*;

/// The agreement asked of the new algorithms.
const TOL: f64 = 1e-12;

/// One rigid body in world coordinates, carried by joint `joint` (and all before it).
struct Body {
    joint: usize,
    mass: f64,
    com: Vector3<f64>,
    inertia: Matrix3<f64>,
}

/// The reference algorithms of one arm at one configuration.
struct Reference<'a> {
    model: &'a ArmModel,
    p: [Vector3<f64>; ARM_JOINTS],
    axes: [Vector3<f64>; ARM_JOINTS],
    bodies: Vec<Body>,
}

impl<'a> Reference<'a> {
    fn new(model: &'a ArmModel, q: &[f64; ARM_JOINTS], payload: f64) -> Self {
        let pose = model.chain.pose(q);
        let bodies = statics::bodies(&model.chain, &pose, payload)
            .map(|(joint, mass, com, inertia)| Body {
                joint,
                mass,
                com,
                inertia,
            })
            .collect();
        Reference {
            model,
            p: std::array::from_fn(|k| pose.joints[k].translation),
            axes: std::array::from_fn(|k| pose.axis(&model.chain, k)),
            bodies,
        }
    }

    /// Luh–Walker–Paul Newton–Euler in world vectors, moments about each joint origin.
    fn rnea(&self, qd: &[f64; 4], qdd: &[f64; 4], gravity_scale: f64) -> [f64; ARM_JOINTS] {
        let p = |k: usize| self.p[k];
        let mut omega = Vector3::zeros();
        let mut omega_dot = Vector3::zeros();
        let mut accel = Vector3::new(0.0, 0.0, GRAVITY * gravity_scale);
        let mut prev = p(0);
        let mut w = [Vector3::zeros(); ARM_JOINTS];
        let mut wd = [Vector3::zeros(); ARM_JOINTS];
        let mut a = [Vector3::zeros(); ARM_JOINTS];
        for k in 0..ARM_JOINTS {
            let d = p(k) - prev;
            accel += omega_dot.cross(&d) + omega.cross(&omega.cross(&d));
            let z = self.axes[k];
            omega_dot += z * qdd[k] + omega.cross(&(z * qd[k]));
            omega += z * qd[k];
            (w[k], wd[k], a[k]) = (omega, omega_dot, accel);
            prev = p(k);
        }
        let mut force = [Vector3::zeros(); ARM_JOINTS];
        let mut moment = [Vector3::zeros(); ARM_JOINTS];
        for b in &self.bodies {
            let k = b.joint;
            let r = b.com - p(k);
            let acc = a[k] + wd[k].cross(&r) + w[k].cross(&w[k].cross(&r));
            let f = acc * b.mass;
            force[k] += f;
            moment[k] += b.inertia * wd[k] + w[k].cross(&(b.inertia * w[k])) + r.cross(&f);
        }
        let mut tau = [0.0; ARM_JOINTS];
        for k in (0..ARM_JOINTS).rev() {
            if k + 1 < ARM_JOINTS {
                let d = p(k + 1) - p(k);
                let (f_next, n_next) = (force[k + 1], moment[k + 1]);
                force[k] += f_next;
                moment[k] += n_next + d.cross(&f_next);
            }
            tau[k] = self.axes[k].dot(&moment[k]) + self.model.rotor[k] * qdd[k];
        }
        tau
    }

    /// CRBA by sums over the bodies beyond each joint, moments about its origin.
    fn mass_matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::zeros();
        for j in 0..ARM_JOINTS {
            let (pj, z) = (self.p[j], self.axes[j]);
            let mut f = Vector3::zeros();
            let mut n = Vector3::zeros();
            for b in self.bodies.iter().filter(|b| b.joint >= j) {
                let r = b.com - pj;
                let fb = z.cross(&r) * b.mass;
                f += fb;
                n += b.inertia * z + r.cross(&fb);
            }
            for i in 0..=j {
                let d = pj - self.p[i];
                let mij = self.axes[i].dot(&(n + d.cross(&f)));
                m[(i, j)] = mij;
                m[(j, i)] = mij;
            }
            m[(j, j)] += self.model.rotor[j];
        }
        m
    }

    fn potential_energy(&self) -> f64 {
        self.bodies.iter().map(|b| b.mass * GRAVITY * b.com.z).sum()
    }
}

fn joint_vec(max: f64) -> impl Strategy<Value = JointVec> {
    prop::array::uniform8(-max..max)
}

fn close(got: &[f64], want: &[f64], what: &str) -> Result<(), TestCaseError> {
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        prop_assert!((g - w).abs() <= TOL, "{}[{}]: {} vs {}", what, k, g, w);
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    #[test]
    fn spatial_algorithms_equal_the_reference(
        q in joint_vec(3.2), qd in joint_vec(3.0), qdd in joint_vec(20.0),
        payload in prop::array::uniform2(0.0..10.0f64), scale in 0.0..1.0f64,
    ) {
        let robot = Robot::reference();
        let model = RobotModel::new(&robot);
        let terms = model.terms(&q, &qd, &qdd, payload);
        for arm in Arm::BOTH {
            let (o, m) = (arm.offset(), &model.arms[arm.index()]);
            let (qa, va, aa) = (arm_q(&q, arm), arm_q(&qd, arm), arm_q(&qdd, arm));
            let reference = Reference::new(m, &qa, payload[arm.index()]);
            let frames = m.frames(&qa, payload[arm.index()]);
            let mass = m.mass_matrix(&frames);
            let want = reference.mass_matrix();
            close(mass.as_slice(), want.as_slice(), "M")?;
            let block = terms.mass_matrix.fixed_view::<ARM_JOINTS, ARM_JOINTS>(o, o);
            close(block.clone_owned().as_slice(), want.as_slice(), "terms M")?;
            close(&m.rnea(&frames, &va, &aa, scale), &reference.rnea(&va, &aa, scale), "RNEA")?;
            let zero = [0.0; ARM_JOINTS];
            close(&terms.gravity[o..o + 4], &reference.rnea(&zero, &zero, 1.0), "G")?;
            close(&terms.inverse_dynamics[o..o + 4], &reference.rnea(&va, &aa, 1.0), "ID")?;
            close(&[m.potential_energy(&frames)], &[reference.potential_energy()], "V")?;
        }
    }

    #[test]
    fn forward_dynamics_equals_the_reference(
        q in joint_vec(3.2), qd in joint_vec(3.0), tau in joint_vec(100.0),
        payload in prop::array::uniform2(0.0..10.0f64),
    ) {
        let model = RobotModel::new(&Robot::reference());
        let got = model.forward_dynamics(&q, &qd, &tau, payload).unwrap();
        for arm in Arm::BOTH {
            let (o, m) = (arm.offset(), &model.arms[arm.index()]);
            let reference = Reference::new(m, &arm_q(&q, arm), payload[arm.index()]);
            let bias = reference.rnea(&arm_q(&qd, arm), &[0.0; ARM_JOINTS], 1.0);
            let rhs = Vector4::from_fn(|k, _| tau[o + k] - bias[k]);
            let want = reference.mass_matrix().cholesky().unwrap().solve(&rhs);
            // q̈ = M⁻¹·(τ − b): M's condition number (≤ 10³ here) scales the agreement.
            for k in 0..ARM_JOINTS {
                let tol = TOL * 1e3 * want[k].abs().max(1.0);
                prop_assert!((got[o + k] - want[k]).abs() <= tol, "q̈[{}]: {} vs {}", o + k, got[o + k], want[k]);
            }
        }
    }
}

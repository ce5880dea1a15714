//! Rigid-body dynamics of the two arms: recursive Newton–Euler (inverse dynamics, bias
//! forces) and the composite-rigid-body algorithm (mass matrix), both in world coordinates
//! on fixed-size types.
//!
//! Equation of motion per arm (the paper's 2.1 without its simplifications, plus 2.6):
//!   τ = M(q)·q̈ + C(q, q̇)·q̇ + G(q),
//! with M including the reflected rotor inertia N²·Jm on its diagonal (the rotor's gyroscopic
//! coupling is neglected, as usual for high gear ratios: Spong's simplified motor model) and
//! a point-mass payload at the TCP treated as one more body on link 4. That body reproduces
//! the paper's payload term Jᵀ·m·(J·q̈ + J̇·q̇ + g) of (2.6) exactly. The arms share no body,
//! so the 8×8 mass matrix is block-diagonal.

use crate::kinematics::ArmPose;
use crate::robot::{ARM_JOINTS, Arm, ArmChain, JOINTS, JointVec, Robot};
use crate::statics;
use nalgebra::{Matrix3, Matrix4, SMatrix, Vector3, Vector4};

pub use crate::statics::GRAVITY;

/// Maximum number of bodies on one arm: four links and the payload.
const BODIES: usize = ARM_JOINTS + 1;

/// One rigid body in world coordinates, carried by joint `joint` (and all before it).
#[derive(Clone, Copy, Debug)]
struct Body {
    joint: usize,
    mass: f64,
    com: Vector3<f64>,
    inertia: Matrix3<f64>,
}

/// The inertial model of one arm, ready for the recursive algorithms.
#[derive(Clone, Debug)]
pub struct ArmModel {
    /// Kinematic chain and link inertias.
    pub chain: ArmChain,
    /// Reflected rotor inertia N²·Jm per joint, kg·m².
    pub rotor: [f64; ARM_JOINTS],
}

/// World-frame quantities of one arm at one configuration, shared by RNEA and CRBA.
#[derive(Clone, Copy, Debug)]
pub struct ArmFrames {
    /// Forward kinematics.
    pub pose: ArmPose,
    axes: [Vector3<f64>; ARM_JOINTS],
    bodies: [Body; BODIES],
}

impl ArmModel {
    /// The model of `arm` from a robot description.
    pub fn new(robot: &Robot, arm: Arm) -> ArmModel {
        ArmModel {
            chain: robot.arm(arm).clone(),
            rotor: std::array::from_fn(|k| robot.drives[arm.offset() + k].reflected_inertia()),
        }
    }

    /// Kinematics and body placement at `q` with a point mass `payload` (kg) at the TCP.
    pub fn frames(&self, q: &[f64; ARM_JOINTS], payload: f64) -> ArmFrames {
        let pose = self.chain.pose(q);
        let axes = std::array::from_fn(|k| pose.axis(&self.chain, k));
        let mut placed = statics::bodies(&self.chain, &pose, payload);
        let bodies = std::array::from_fn(|_| {
            // `statics::bodies` yields exactly the four links and the payload.
            let (joint, mass, com, inertia) = placed.next().unwrap_or_default();
            Body {
                joint,
                mass,
                com,
                inertia,
            }
        });
        ArmFrames { pose, axes, bodies }
    }

    /// Recursive Newton–Euler: the joint torques that produce `qdd` at velocity `qd` under
    /// gravity scaled by `gravity_scale` (1 for the real plant, 0 for pure inertial terms).
    ///
    /// Forward pass (world frame, Luh–Walker–Paul): ω_k = ω_{k−1} + z_k q̇_k,
    /// ω̇_k = ω̇_{k−1} + z_k q̈_k + ω_{k−1} × z_k q̇_k, joint origin acceleration
    /// a_k = a_{k−1} + ω̇_{k−1} × d + ω_{k−1} × (ω_{k−1} × d), with a_0 = −g (gravity as base
    /// acceleration). Backward pass: Newton and Euler equations of each body, summed about
    /// each joint origin; τ_k = z_k · n_k + N²Jm·q̈_k.
    pub fn rnea(
        &self,
        frames: &ArmFrames,
        qd: &[f64; ARM_JOINTS],
        qdd: &[f64; ARM_JOINTS],
        gravity_scale: f64,
    ) -> [f64; ARM_JOINTS] {
        let p = |k: usize| frames.pose.joints[k].translation;
        let mut omega = Vector3::zeros();
        let mut omega_dot = Vector3::zeros();
        let mut accel = Vector3::new(0.0, 0.0, GRAVITY * gravity_scale);
        let mut prev = p(0);
        // Angular velocity/acceleration and origin acceleration of each joint frame.
        let mut w = [Vector3::zeros(); ARM_JOINTS];
        let mut wd = [Vector3::zeros(); ARM_JOINTS];
        let mut a = [Vector3::zeros(); ARM_JOINTS];
        for k in 0..ARM_JOINTS {
            let d = p(k) - prev;
            accel += omega_dot.cross(&d) + omega.cross(&omega.cross(&d));
            let z = frames.axes[k];
            omega_dot += z * qdd[k] + omega.cross(&(z * qd[k]));
            omega += z * qd[k];
            (w[k], wd[k], a[k]) = (omega, omega_dot, accel);
            prev = p(k);
        }
        // Force and moment (about each joint's origin) of the bodies beyond each joint.
        let mut force = [Vector3::zeros(); ARM_JOINTS];
        let mut moment = [Vector3::zeros(); ARM_JOINTS];
        for b in &frames.bodies {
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
            tau[k] = frames.axes[k].dot(&moment[k]) + self.rotor[k] * qdd[k];
        }
        tau
    }

    /// Composite-rigid-body algorithm: M_ij (i ≤ j) = z_i · (n_j + (p_j − p_i) × f_j), where
    /// f_j, n_j are the force and the moment about p_j of the bodies beyond joint j under a
    /// unit acceleration of joint j alone: f_j = Σ m·(z_j × r), n_j = Σ (I·z_j + r × m(z_j × r)),
    /// r = c − p_j. Plus N²·Jm on the diagonal.
    pub fn mass_matrix(&self, frames: &ArmFrames) -> Matrix4<f64> {
        let mut m = Matrix4::zeros();
        for j in 0..ARM_JOINTS {
            let pj = frames.pose.joints[j].translation;
            let z = frames.axes[j];
            let mut f = Vector3::zeros();
            let mut n = Vector3::zeros();
            for b in frames.bodies.iter().filter(|b| b.joint >= j) {
                let r = b.com - pj;
                let fb = z.cross(&r) * b.mass;
                f += fb;
                n += b.inertia * z + r.cross(&fb);
            }
            for i in 0..=j {
                let d = pj - frames.pose.joints[i].translation;
                let mij = frames.axes[i].dot(&(n + d.cross(&f)));
                m[(i, j)] = mij;
                m[(j, i)] = mij;
            }
            m[(j, j)] += self.rotor[j];
        }
        m
    }

    /// Gravity torques G(q): the torques that hold the arm still.
    pub fn gravity(&self, frames: &ArmFrames) -> [f64; ARM_JOINTS] {
        let zero = [0.0; ARM_JOINTS];
        self.rnea(frames, &zero, &zero, 1.0)
    }

    /// Potential energy of the arm's bodies relative to z = 0, J.
    pub fn potential_energy(&self, frames: &ArmFrames) -> f64 {
        frames
            .bodies
            .iter()
            .map(|b| b.mass * GRAVITY * b.com.z)
            .sum()
    }
}

/// Both arms' models, with 8-vector helpers for the whole robot.
#[derive(Clone, Debug)]
pub struct RobotModel {
    /// Left and right arm.
    pub arms: [ArmModel; 2],
}

/// The terms of the equation of motion of the whole robot at one state.
#[derive(Clone, Debug, PartialEq)]
pub struct Terms {
    /// Block-diagonal 8×8 mass matrix including N²·Jm.
    pub mass_matrix: SMatrix<f64, JOINTS, JOINTS>,
    /// Gravity torques G(q).
    pub gravity: JointVec,
    /// Inverse dynamics M·q̈ + C·q̇ + G for the given q̈.
    pub inverse_dynamics: JointVec,
}

impl RobotModel {
    /// The model of both arms of `robot`.
    pub fn new(robot: &Robot) -> RobotModel {
        RobotModel {
            arms: Arm::BOTH.map(|arm| ArmModel::new(robot, arm)),
        }
    }

    /// Mass matrix, gravity and inverse dynamics at (q, q̇, q̈) with TCP payloads in kg.
    pub fn terms(&self, q: &JointVec, qd: &JointVec, qdd: &JointVec, payload: [f64; 2]) -> Terms {
        let mut out = Terms {
            mass_matrix: SMatrix::zeros(),
            gravity: [0.0; JOINTS],
            inverse_dynamics: [0.0; JOINTS],
        };
        for arm in Arm::BOTH {
            let o = arm.offset();
            let model = &self.arms[arm.index()];
            let part = |v: &JointVec| -> [f64; ARM_JOINTS] { std::array::from_fn(|k| v[o + k]) };
            let frames = model.frames(&part(q), payload[arm.index()]);
            out.mass_matrix
                .fixed_view_mut::<ARM_JOINTS, ARM_JOINTS>(o, o)
                .copy_from(&model.mass_matrix(&frames));
            out.gravity[o..o + ARM_JOINTS].copy_from_slice(&model.gravity(&frames));
            out.inverse_dynamics[o..o + ARM_JOINTS].copy_from_slice(&model.rnea(
                &frames,
                &part(qd),
                &part(qdd),
                1.0,
            ));
        }
        out
    }

    /// Forward dynamics q̈ = M⁻¹·(τ − C·q̇ − G), per arm by Cholesky (no friction, no
    /// drives). `None` if a mass matrix is not positive-definite (an invalid description).
    pub fn forward_dynamics(
        &self,
        q: &JointVec,
        qd: &JointVec,
        tau: &JointVec,
        payload: [f64; 2],
    ) -> Option<JointVec> {
        let mut qdd = [0.0; JOINTS];
        for arm in Arm::BOTH {
            let o = arm.offset();
            let model = &self.arms[arm.index()];
            let qa: [f64; ARM_JOINTS] = std::array::from_fn(|k| q[o + k]);
            let va: [f64; ARM_JOINTS] = std::array::from_fn(|k| qd[o + k]);
            let frames = model.frames(&qa, payload[arm.index()]);
            let bias = model.rnea(&frames, &va, &[0.0; ARM_JOINTS], 1.0);
            let rhs = Vector4::from_fn(|k, _| tau[o + k] - bias[k]);
            let acc = model.mass_matrix(&frames).cholesky()?.solve(&rhs);
            qdd[o..o + ARM_JOINTS].copy_from_slice(acc.as_slice());
        }
        Some(qdd)
    }

    /// Total mechanical energy (kinetic ½q̇ᵀMq̇ incl. rotors, plus potential), J.
    pub fn energy(&self, q: &JointVec, qd: &JointVec, payload: [f64; 2]) -> f64 {
        Arm::BOTH
            .iter()
            .map(|&arm| {
                let o = arm.offset();
                let model = &self.arms[arm.index()];
                let qa: [f64; ARM_JOINTS] = std::array::from_fn(|k| q[o + k]);
                let v = Vector4::from_fn(|k, _| qd[o + k]);
                let frames = model.frames(&qa, payload[arm.index()]);
                0.5 * v.dot(&(model.mass_matrix(&frames) * v)) + model.potential_energy(&frames)
            })
            .sum()
    }
}

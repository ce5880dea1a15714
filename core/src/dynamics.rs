//! Rigid-body dynamics of the two arms in spatial (6-D) vectors: recursive Newton–Euler
//! (inverse dynamics, bias forces) and the composite-rigid-body algorithm (mass matrix), both
//! in world coordinates about the world origin on fixed-size types, with no allocation.
//!
//! Equation of motion per arm (the paper's 2.1 without its simplifications, plus 2.6):
//!   τ = M(q)·q̈ + C(q, q̇)·q̇ + G(q),
//! with M including the reflected rotor inertia N²·Jm on its diagonal (the rotor's gyroscopic
//! coupling is neglected, as usual for high gear ratios: Spong's simplified motor model) and
//! a point-mass payload at the TCP added to the inertia of link 4. That mass reproduces the
//! paper's payload term Jᵀ·m·(J·q̈ + J̇·q̇ + g) of (2.6) exactly. The arms share no body,
//! so the 8×8 mass matrix is block-diagonal.
//!
//! Every quantity is expressed in the world frame at its origin (Featherstone, *Rigid Body
//! Dynamics Algorithms*, 2008, ch. 2, Plücker coordinates, angular part first), so a chain
//! needs no coordinate transforms between its links: joint k's motion axis is the twist
//! s_k = (z_k, p_k × z_k), a link's spatial inertia is (m, h = m·c, I_O) with I_O its
//! rotational inertia about the origin, and the bodies beyond a joint add up by plain sums.

use crate::kinematics::ArmPose;
use crate::robot::{ARM_JOINTS, Arm, ArmChain, JOINTS, JointVec, Robot};
use nalgebra::{Matrix3, Matrix4, SMatrix, Vector3, Vector4};

pub use crate::statics::GRAVITY;

/// A spatial motion vector (twist) at the world origin: angular velocity ω and the velocity
/// v of the body point at the origin.
#[derive(Clone, Copy, Debug, Default)]
struct Motion {
    w: Vector3<f64>,
    v: Vector3<f64>,
}

/// A spatial force vector (wrench) at the world origin: moment n about the origin, force f.
#[derive(Clone, Copy, Debug, Default)]
struct Force {
    n: Vector3<f64>,
    f: Vector3<f64>,
}

impl Motion {
    #[inline]
    fn scaled(&self, s: f64) -> Motion {
        Motion {
            w: self.w * s,
            v: self.v * s,
        }
    }

    #[inline]
    fn plus(&self, o: &Motion) -> Motion {
        Motion {
            w: self.w + o.w,
            v: self.v + o.v,
        }
    }

    /// Motion cross product (Featherstone 2.31): (ω × ω₂, ω × v₂ + v × ω₂).
    #[inline]
    fn cross(&self, o: &Motion) -> Motion {
        Motion {
            w: self.w.cross(&o.w),
            v: self.w.cross(&o.v) + self.v.cross(&o.w),
        }
    }

    /// Force cross product (Featherstone 2.32): (ω × n + v × f, ω × f).
    #[inline]
    fn cross_force(&self, f: &Force) -> Force {
        Force {
            n: self.w.cross(&f.n) + self.v.cross(&f.f),
            f: self.w.cross(&f.f),
        }
    }

    /// Power of `f` on this motion: ω·n + v·f.
    #[inline]
    fn dot(&self, f: &Force) -> f64 {
        self.w.dot(&f.n) + self.v.dot(&f.f)
    }
}

impl Force {
    #[inline]
    fn plus(&self, o: &Force) -> Force {
        Force {
            n: self.n + o.n,
            f: self.f + o.f,
        }
    }
}

/// Spatial inertia at the world origin: mass m, first moment h = m·c and rotational inertia
/// about the origin I_O = I_c + m·(|c|²·E − c·cᵀ) (Featherstone 2.63).
#[derive(Clone, Copy, Debug, Default)]
struct Inertia {
    mass: f64,
    moment: Vector3<f64>,
    rotational: Matrix3<f64>,
}

impl Inertia {
    /// A body of mass `mass` at `com` with inertia `about_com` about its centre of mass.
    #[inline]
    fn body(mass: f64, com: &Vector3<f64>, about_com: &Matrix3<f64>) -> Inertia {
        let offset = Matrix3::from_diagonal_element(com.norm_squared()) - com * com.transpose();
        Inertia {
            mass,
            moment: com * mass,
            rotational: about_com + offset * mass,
        }
    }

    #[inline]
    fn plus(&self, o: &Inertia) -> Inertia {
        Inertia {
            mass: self.mass + o.mass,
            moment: self.moment + o.moment,
            rotational: self.rotational + o.rotational,
        }
    }

    /// Momentum of the body moving with `m`: (I_O·ω + h × v, m·v − h × ω).
    #[inline]
    fn apply(&self, m: &Motion) -> Force {
        Force {
            n: self.rotational * m.w + self.moment.cross(&m.v),
            f: m.v * self.mass - self.moment.cross(&m.w),
        }
    }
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
    /// Motion axis s_k = (z_k, p_k × z_k) of each joint.
    axes: [Motion; ARM_JOINTS],
    /// Spatial inertia of each link (the payload's point mass included in link 4's).
    bodies: [Inertia; ARM_JOINTS],
}

impl ArmModel {
    /// The model of `arm` from a robot description.
    pub fn new(robot: &Robot, arm: Arm) -> ArmModel {
        ArmModel {
            chain: robot.arm(arm).clone(),
            rotor: std::array::from_fn(|k| robot.drives[arm.offset() + k].reflected_inertia()),
        }
    }

    /// Kinematics and spatial inertias at `q` with a point mass `payload` (kg) at the TCP.
    pub fn frames(&self, q: &[f64; ARM_JOINTS], payload: f64) -> ArmFrames {
        let pose = self.chain.pose(q);
        let mut axes = [Motion::default(); ARM_JOINTS];
        let mut bodies = [Inertia::default(); ARM_JOINTS];
        for (k, link) in self.chain.links.iter().enumerate() {
            let joint = &pose.joints[k];
            let z = joint.rotation * link.axis;
            axes[k] = Motion {
                w: z,
                v: joint.translation.cross(&z),
            };
            let r = joint.rotation;
            let about_com = r * link.inertia * r.transpose();
            bodies[k] = Inertia::body(link.mass, &joint.apply(&link.com), &about_com);
        }
        let tcp = Inertia::body(payload, &pose.tcp.translation, &Matrix3::zeros());
        bodies[ARM_JOINTS - 1] = bodies[ARM_JOINTS - 1].plus(&tcp);
        ArmFrames { pose, axes, bodies }
    }

    /// Recursive Newton–Euler: the joint torques that produce `qdd` at velocity `qd` under
    /// gravity scaled by `gravity_scale` (1 for the real plant, 0 for pure inertial terms).
    ///
    /// Forward pass (Featherstone 5.7–5.9): v_k = v_{k−1} + s_k·q̇_k,
    /// a_k = a_{k−1} + s_k·q̈_k + v_k × s_k·q̇_k with a_0 = (0, −g) (gravity as base
    /// acceleration), body force f_k = I_k·a_k + v_k ×* I_k·v_k. Backward pass: each joint
    /// carries the forces of the bodies beyond it, τ_k = s_kᵀ·Σ_{i≥k} f_i + N²Jm·q̈_k.
    pub fn rnea(
        &self,
        frames: &ArmFrames,
        qd: &[f64; ARM_JOINTS],
        qdd: &[f64; ARM_JOINTS],
        gravity_scale: f64,
    ) -> [f64; ARM_JOINTS] {
        let mut v = Motion::default();
        let mut a = Motion {
            w: Vector3::zeros(),
            v: Vector3::new(0.0, 0.0, GRAVITY * gravity_scale),
        };
        let mut f = [Force::default(); ARM_JOINTS];
        for k in 0..ARM_JOINTS {
            let s = &frames.axes[k];
            let joint = s.scaled(qd[k]);
            v = v.plus(&joint);
            a = a.plus(&s.scaled(qdd[k])).plus(&v.cross(&joint));
            let body = &frames.bodies[k];
            f[k] = body.apply(&a).plus(&v.cross_force(&body.apply(&v)));
        }
        let mut tau = [0.0; ARM_JOINTS];
        let mut beyond = Force::default();
        for k in (0..ARM_JOINTS).rev() {
            beyond = beyond.plus(&f[k]);
            tau[k] = frames.axes[k].dot(&beyond) + self.rotor[k] * qdd[k];
        }
        tau
    }

    /// Composite-rigid-body algorithm (Featherstone 6.2): with I^c_j the summed spatial
    /// inertia of the bodies beyond joint j, M_ij = s_iᵀ·I^c_j·s_j for i ≤ j (one frame, so
    /// no transforms). Plus N²·Jm on the diagonal.
    pub fn mass_matrix(&self, frames: &ArmFrames) -> Matrix4<f64> {
        let mut m = Matrix4::zeros();
        let mut composite = Inertia::default();
        for j in (0..ARM_JOINTS).rev() {
            composite = composite.plus(&frames.bodies[j]);
            let f = composite.apply(&frames.axes[j]);
            for i in 0..j {
                let mij = frames.axes[i].dot(&f);
                m[(i, j)] = mij;
                m[(j, i)] = mij;
            }
            m[(j, j)] = frames.axes[j].dot(&f) + self.rotor[j];
        }
        m
    }

    /// Gravity torques G(q): the torques that hold the arm still.
    pub fn gravity(&self, frames: &ArmFrames) -> [f64; ARM_JOINTS] {
        let zero = [0.0; ARM_JOINTS];
        self.rnea(frames, &zero, &zero, 1.0)
    }

    /// Potential energy of the arm's bodies relative to z = 0, J: g·Σ m·c_z.
    pub fn potential_energy(&self, frames: &ArmFrames) -> f64 {
        frames.bodies.iter().map(|b| GRAVITY * b.moment.z).sum()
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

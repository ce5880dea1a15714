//! The plant: both arms' rigid-body dynamics driven by eight DC motors behind current-mode
//! drives, with friction, holding brakes and sensors, stepped in fixed substeps.
//!
//! Per substep h (0.1 ms default), in this order:
//! 1. **Drive and armature** (per joint): a PI current loop sets the armature voltage
//!    V = Kp·e + x (Kp = L·ω_c, Ki = R·ω_c: the PI zero cancels the armature pole), saturated
//!    at ±V_bus with conditional integration as anti-windup. The armature circuit
//!    L·di/dt = V − R·i − Kb·N·q̇ is linear with V and q̇ held over the substep, so it is
//!    integrated exactly: i(h) = i∞ + (i₀ − i∞)·e^{−hR/L}, i∞ = (V − Kb·N·q̇)/R. This is
//!    stable for any L/R (down to 0.04 ms here). The mechanics see the mean current over
//!    the substep.
//! 2. **Mechanics**: semi-implicit Euler with the viscous friction taken implicitly,
//!    (M + h·B)·q̇⁺ = M·q̇ + h·(N·Kt·ī − C·q̇ − G) − h·f, q⁺ = q + h·q̇⁺.
//!    The Coulomb friction (and the brake torque when the brakes are engaged) f is the
//!    solution of a box-constrained complementarity problem, |f_j| ≤ F_j and f opposes q̇⁺,
//!    solved by projected Gauss–Seidel; a joint whose friction is not saturated sticks
//!    exactly (q̇⁺ = 0). So friction never chatters at zero velocity and engaged brakes hold
//!    the arm against gravity.
//!
//! Sensors are sampled once per control period (see [`Sensors`]).

use nalgebra::{Matrix4, Vector4};
use octotwin_core::robot::{ARM_JOINTS, Arm, JOINTS, JointDrive, JointVec, Robot};

use octotwin_core::dynamics::RobotModel;

/// Projected Gauss–Seidel sweeps for the friction problem (4 unknowns per arm).
const FRICTION_SWEEPS: usize = 12;

/// Options of the plant model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantConfig {
    /// Integration substep, s.
    pub substep: f64,
    /// Coulomb and viscous joint friction on (off only for physics checks).
    pub friction: bool,
    /// Holding brakes fitted (off only for physics checks: a drive-less free swing).
    pub brakes: bool,
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            substep: 1e-4,
            friction: true,
            brakes: true,
        }
    }
}

/// Constant per-joint data derived from the drive table.
#[derive(Clone, Copy, Debug)]
struct JointParams {
    torque_per_amp: f64,
    back_emf: f64,
    resistance: f64,
    current_limit: f64,
    kp: f64,
    ki: f64,
    /// e^{−h·R/L}: armature current decay over one substep.
    decay: f64,
    /// (L/(R·h))·(1 − decay): weight of the initial offset in the substep's mean current.
    mean_weight: f64,
    coulomb: f64,
    viscous: f64,
    brake: f64,
}

/// The full physical state of the plant.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantState {
    /// Joint positions, rad.
    pub q: JointVec,
    /// Joint velocities, rad/s.
    pub qd: JointVec,
    /// Armature currents, A.
    pub current: JointVec,
    /// Integrator states of the current loops, V.
    pub loop_integral: JointVec,
}

impl PlantState {
    /// At rest at `q`, no current.
    pub fn at_rest(q: JointVec) -> Self {
        PlantState {
            q,
            qd: [0.0; JOINTS],
            current: [0.0; JOINTS],
            loop_integral: [0.0; JOINTS],
        }
    }
}

/// What the drives are told for one control period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveInput {
    /// Current setpoints, A (clipped to the current limit).
    pub current: JointVec,
    /// Drives on (brakes released) or off (brakes engaged).
    pub enabled: bool,
}

impl DriveInput {
    /// Drives off, brakes engaged.
    pub const OFF: DriveInput = DriveInput {
        current: [0.0; JOINTS],
        enabled: false,
    };
}

/// The plant: model, parameters and state.
#[derive(Clone, Debug)]
pub struct Plant {
    model: RobotModel,
    joints: [JointParams; JOINTS],
    bus_voltage: f64,
    config: PlantConfig,
    /// Point-mass payload at the left and right TCP, kg.
    pub payload: [f64; 2],
    /// Current physical state.
    pub state: PlantState,
    /// Whether a drive hit the bus voltage since this flag was last cleared.
    pub voltage_saturated: bool,
    /// Torque from outside (a contact) at each joint, N·m; zero unless a fault is injected.
    pub external_torque: JointVec,
    /// Factor on each joint's Coulomb and viscous friction; one unless a fault is injected.
    pub friction_scale: JointVec,
    /// Factor on each joint's torque constant (a weakened motor); one unless a fault is
    /// injected.
    pub kt_scale: JointVec,
}

impl Plant {
    /// A plant of `robot` at rest at q = 0.
    pub fn new(robot: &Robot, config: PlantConfig) -> Plant {
        let wc = std::f64::consts::TAU * robot.electronics.current_loop_bandwidth_hz;
        let h = config.substep;
        let joints = std::array::from_fn(|j| {
            let d: &JointDrive = &robot.drives[j];
            let tau_e = d.inductance / d.resistance;
            let decay = (-h / tau_e).exp();
            JointParams {
                decay,
                mean_weight: tau_e / h * (1.0 - decay),
                torque_per_amp: d.torque_per_amp(),
                back_emf: d.kb * d.gear,
                resistance: d.resistance,
                current_limit: d.current_limit,
                kp: d.inductance * wc,
                ki: d.resistance * wc,
                coulomb: if config.friction { d.coulomb } else { 0.0 },
                viscous: if config.friction { d.viscous } else { 0.0 },
                brake: if config.brakes {
                    robot.electronics.brake_torque_factor * d.peak_torque()
                } else {
                    0.0
                },
            }
        });
        Plant {
            model: RobotModel::new(robot),
            joints,
            bus_voltage: robot.electronics.bus_voltage,
            config,
            payload: [0.0; 2],
            state: PlantState::at_rest([0.0; JOINTS]),
            voltage_saturated: false,
            external_torque: [0.0; JOINTS],
            friction_scale: [1.0; JOINTS],
            kt_scale: [1.0; JOINTS],
        }
    }

    /// The rigid-body model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The plant options.
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// Motor torque at each joint, N·Kt·i, N·m.
    pub fn joint_torque(&self) -> JointVec {
        std::array::from_fn(|j| self.joints[j].torque_per_amp * self.state.current[j])
    }

    /// Total mechanical energy of the current state, J.
    pub fn energy(&self) -> f64 {
        self.model
            .energy(&self.state.q, &self.state.qd, self.payload)
    }

    /// Advances the plant by `n` substeps with the drive input held.
    pub fn advance(&mut self, input: &DriveInput, n: usize) {
        for _ in 0..n {
            self.substep(input);
        }
    }

    /// One substep (see the module docs for the scheme).
    pub fn substep(&mut self, input: &DriveInput) {
        let h = self.config.substep;
        let mut torque = [0.0; JOINTS];
        for (j, t) in torque.iter_mut().enumerate() {
            let per_amp = self.joints[j].torque_per_amp * self.kt_scale[j];
            *t = per_amp * self.drive(j, input, h) + self.external_torque[j];
        }
        let brakes = !input.enabled;
        for arm in Arm::BOTH {
            self.mechanics(arm, &torque, brakes, h);
        }
    }

    /// Current loop and exact armature update of joint `j`; returns the mean current.
    fn drive(&mut self, j: usize, input: &DriveInput, h: f64) -> f64 {
        let p = self.joints[j];
        let s = &mut self.state;
        if !input.enabled {
            // Safe torque off: bridge open, the armature current decays through the
            // free-wheel diodes within microseconds; the loop integrator is cleared.
            s.current[j] = 0.0;
            s.loop_integral[j] = 0.0;
            return 0.0;
        }
        let setpoint = input.current[j].clamp(-p.current_limit, p.current_limit);
        let error = setpoint - s.current[j];
        let unclamped = p.kp * error + s.loop_integral[j];
        let voltage = unclamped.clamp(-self.bus_voltage, self.bus_voltage);
        if voltage == unclamped || (unclamped > 0.0) != (error > 0.0) {
            // Conditional integration: integrate unless saturated and pushing further.
            s.loop_integral[j] += p.ki * error * h;
        } else {
            self.voltage_saturated = true;
        }
        let i_inf = (voltage - p.back_emf * s.qd[j]) / p.resistance;
        let i0 = s.current[j];
        s.current[j] = i_inf + (i0 - i_inf) * p.decay;
        // Mean of the exponential over the substep.
        i_inf + (i0 - i_inf) * p.mean_weight
    }

    /// Semi-implicit Euler step of one arm with implicit viscous and complementarity
    /// Coulomb/brake friction.
    fn mechanics(&mut self, arm: Arm, torque: &JointVec, brakes: bool, h: f64) {
        let o = arm.offset();
        let model = &self.model.arms[arm.index()];
        let (mut q, mut qd) = ([0.0; ARM_JOINTS], [0.0; ARM_JOINTS]);
        q.copy_from_slice(&self.state.q[o..o + ARM_JOINTS]);
        qd.copy_from_slice(&self.state.qd[o..o + ARM_JOINTS]);
        let frames = model.frames(&q, self.payload[arm.index()]);
        let m = model.mass_matrix(&frames);
        let bias = model.rnea(&frames, &qd, &[0.0; ARM_JOINTS], 1.0);
        let p = |k: usize| &self.joints[o + k];
        let scale = |k: usize| self.friction_scale[o + k];
        let v = Vector4::from(qd);
        let rhs = m * v + Vector4::from_fn(|k, _| h * (torque[o + k] - bias[k]));
        let a = m + Matrix4::from_diagonal(&Vector4::from_fn(|k, _| h * p(k).viscous * scale(k)));
        // M + h·B is symmetric positive-definite: Cholesky always succeeds for a valid model.
        let Some(chol) = a.cholesky() else {
            tracing::error!("mass matrix not positive-definite at q = {q:?}; step skipped");
            return;
        };
        let v_free = chol.solve(&rhs);
        let limit = Vector4::from_fn(|k, _| {
            p(k).coulomb * scale(k) + if brakes { p(k).brake } else { 0.0 }
        });
        // Friction impulse f·h: q̇⁺ = v_free − W·f with W = h·(M + hB)⁻¹. First guess: every
        // joint slides (f at its bound against v_free). If the resulting velocities keep their
        // signs, that guess satisfies the complementarity conditions and, W being positive-
        // definite, is the unique solution; otherwise solve the box problem.
        let sliding = Vector4::from_fn(|k, _| limit[k] * v_free[k].signum());
        let mut v_new = chol.solve(&(rhs - sliding * h));
        let consistent = (0..ARM_JOINTS)
            .all(|k| limit[k] == 0.0 || (v_free[k] != 0.0 && v_new[k] * v_free[k] > 0.0));
        if !consistent {
            let w = chol.inverse() * h;
            let mut f = Vector4::zeros();
            for _ in 0..FRICTION_SWEEPS {
                for k in 0..ARM_JOINTS {
                    let vk = v_free[k] - w.row(k).dot(&f.transpose());
                    f[k] = (f[k] + vk / w[(k, k)]).clamp(-limit[k], limit[k]);
                }
            }
            v_new = v_free - w * f;
            for k in 0..ARM_JOINTS {
                if f[k].abs() < limit[k] {
                    v_new[k] = 0.0; // sticking
                }
            }
        }
        for k in 0..ARM_JOINTS {
            self.state.qd[o + k] = v_new[k];
            self.state.q[o + k] += h * v_new[k];
        }
    }
}

//! Eight independent joint controllers: PID with velocity and acceleration feed-forward,
//! gravity and friction feed-forward from the robot description, anti-windup, output a
//! current setpoint clipped to the drive's range.
//!
//! Gains come from each joint's nominal inertia J (its locked-joint inertia in the
//! stretched pose plus N²·Jm) and one bandwidth ω: a triple closed-loop pole at −ω gives
//! Kp = 3Jω², Ki = Jω³, Kd = 3Jω (a triple pole at ω).
//!
//! The feed-forward is chosen per plan ([`FeedForward::for_plan`]): RCCL plans, which the
//! optimiser tunes without a model, get the per-joint one (J·q̈, no coupled dynamics); a plan
//! with its own timing was planned on the description's rigid-body model (time-optimal
//! timings use the current limit all along the path), so it gets that model's inverse
//! dynamics: without it the coupling the per-joint term leaves out is made up by the PID
//! from tracking error, and the current overshoots the planned one.

use octotwin::kinematics::arm_q;
use octotwin::msg::Plan;
use octotwin::{ARM_JOINTS, Arm, JOINTS, JointVec, Robot};
use octotwin_twin::dynamics::RobotModel;

/// What the controllers feed forward besides friction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FeedForward {
    /// Per joint: nominal inertia J·q̈ plus the description's gravity torque.
    Joint,
    /// Rigid-body inverse dynamics of the description, M(q)·q̈ + C(q, q̇)·q̇ + G(q), rotor
    /// inertia and payload included, at the desired motion half a control period ahead: the
    /// current set now acts over the coming period, and a timed plan's acceleration may
    /// step (a time-optimal profile is bang-bang), so the motion at the period's middle is
    /// the unbiased target; at the present instant the drive would lag a whole period and
    /// the PID would make up the difference with current above the plan.
    RigidBody,
}

impl FeedForward {
    /// Rigid-body for a plan with its own timing, per joint for an RCCL plan.
    pub fn for_plan(plan: &Plan) -> FeedForward {
        if plan.timing.is_some() {
            FeedForward::RigidBody
        } else {
            FeedForward::Joint
        }
    }
}

/// Velocity scale of the smoothed sign in the Coulomb feed-forward, rad/s.
const COULOMB_SMOOTHING: f64 = 0.02;

/// Per-joint gains and feed-forward constants.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct JointGains {
    /// Nominal inertia J, kg·m².
    pub inertia: f64,
    /// Proportional gain, N·m/rad.
    pub kp: f64,
    /// Integral gain, N·m/(rad·s).
    pub ki: f64,
    /// Derivative gain, N·m·s/rad.
    pub kd: f64,
    /// N·Kt, N·m/A.
    pub torque_per_amp: f64,
    /// Current limit, A.
    pub current_limit: f64,
    /// Coulomb friction, N·m.
    pub coulomb: f64,
    /// Viscous friction, N·m·s/rad.
    pub viscous: f64,
}

/// The eight controllers and their integrator states.
#[derive(Clone, Debug)]
pub struct JointControllers {
    robot: Robot,
    model: RobotModel,
    gains: [JointGains; JOINTS],
    integral: JointVec,
    period: f64,
    gravity_ff: bool,
}

/// One control period's output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Output {
    /// Current setpoints after clipping, A.
    pub current: JointVec,
    /// Demanded currents before clipping, A.
    pub demand: JointVec,
}

impl JointControllers {
    /// Controllers for `robot` at bandwidth `bandwidth_hz`, run every `period` seconds.
    pub fn new(robot: &Robot, bandwidth_hz: f64, period: f64, gravity_ff: bool) -> Self {
        let w = std::f64::consts::TAU * bandwidth_hz;
        let mut gains = [None; JOINTS];
        for arm in Arm::BOTH {
            let chain = robot.arm(arm);
            let locked = chain.locked_joint_inertia(&chain.pose(&[0.0; ARM_JOINTS]), 0.0);
            for (k, inertia) in locked.iter().enumerate() {
                let j = arm.offset() + k;
                let d = &robot.drives[j];
                let inertia = inertia + d.reflected_inertia();
                gains[j] = Some(JointGains {
                    inertia,
                    kp: 3.0 * inertia * w * w,
                    ki: inertia * w * w * w,
                    kd: 3.0 * inertia * w,
                    torque_per_amp: d.torque_per_amp(),
                    current_limit: d.current_limit,
                    coulomb: d.coulomb,
                    viscous: d.viscous,
                });
            }
        }
        JointControllers {
            robot: robot.clone(),
            model: RobotModel::new(robot),
            gains: gains.map(|g| g.expect("every joint belongs to an arm")),
            integral: [0.0; JOINTS],
            period,
            gravity_ff,
        }
    }

    /// The gains in use.
    pub fn gains(&self) -> &[JointGains; JOINTS] {
        &self.gains
    }

    /// Clears the integrators (at the start of a run).
    pub fn reset(&mut self) {
        self.integral = [0.0; JOINTS];
    }

    /// Current setpoints for the desired (q, q̇, q̈) given the measured (q, q̇); the
    /// feed-forward torque is that of `feed` (the desired motion, or for the rigid-body
    /// feed-forward the motion half a period ahead: see [`FeedForward::RigidBody`]).
    pub fn update(
        &mut self,
        desired: (&JointVec, &JointVec, &JointVec),
        measured: (&JointVec, &JointVec),
        payload: [f64; 2],
        (kind, feed): (FeedForward, (&JointVec, &JointVec, &JointVec)),
    ) -> Output {
        let (qd_des, qdot_des, _) = desired;
        let (q, qdot) = measured;
        let model_torque = match kind {
            FeedForward::Joint => self.joint_torque(feed.0, feed.2, payload),
            FeedForward::RigidBody => self.rigid_body_torque(feed, payload),
        };
        let mut out = Output {
            current: [0.0; JOINTS],
            demand: [0.0; JOINTS],
        };
        for j in 0..JOINTS {
            let g = &self.gains[j];
            let e = qd_des[j] - q[j];
            let ed = qdot_des[j] - qdot[j];
            let feed_forward = model_torque[j]
                + g.viscous * feed.1[j]
                + g.coulomb * (feed.1[j] / COULOMB_SMOOTHING).tanh();
            let pd = g.kp * e + g.kd * ed;
            let candidate = self.integral[j] + g.ki * e * self.period;
            let demand = (feed_forward + pd + candidate) / g.torque_per_amp;
            let limit = g.current_limit;
            // Anti-windup: integrate only while the output is not saturated, or when the
            // error drives it back out of saturation.
            if demand.abs() <= limit || (demand > 0.0) != (e > 0.0) {
                self.integral[j] = candidate;
            }
            out.demand[j] = demand;
            out.current[j] = demand.clamp(-limit, limit);
        }
        out
    }

    /// J·q̈ per joint plus the gravity torque at the desired position (if enabled).
    fn joint_torque(&self, q: &JointVec, qdd: &JointVec, payload: [f64; 2]) -> JointVec {
        let mut torque: JointVec = std::array::from_fn(|j| self.gains[j].inertia * qdd[j]);
        if self.gravity_ff {
            for arm in Arm::BOTH {
                let chain = self.robot.arm(arm);
                let pose = chain.pose(&arm_q(q, arm));
                let g = chain.gravity_torques(&pose, payload[arm.index()]);
                for (k, gk) in g.iter().enumerate() {
                    torque[arm.offset() + k] += gk;
                }
            }
        }
        torque
    }

    /// Rigid-body inverse dynamics at the desired motion (gravity only if enabled).
    fn rigid_body_torque(
        &self,
        (q, qd, qdd): (&JointVec, &JointVec, &JointVec),
        payload: [f64; 2],
    ) -> JointVec {
        let gravity = if self.gravity_ff { 1.0 } else { 0.0 };
        let mut torque = [0.0; JOINTS];
        for arm in Arm::BOTH {
            let m = &self.model.arms[arm.index()];
            let frames = m.frames(&arm_q(q, arm), payload[arm.index()]);
            let t = m.rnea(&frames, &arm_q(qd, arm), &arm_q(qdd, arm), gravity);
            torque[arm.offset()..arm.offset() + ARM_JOINTS].copy_from_slice(&t);
        }
        torque
    }
}

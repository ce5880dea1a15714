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

use octotwin_core::dynamics::RobotModel;
use octotwin_core::kinematics::arm_q;
use octotwin_core::msg::Plan;
use octotwin_core::{ARM_JOINTS, Arm, JOINTS, JointVec, Robot};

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

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_core::CONTROL_PERIOD;
    use octotwin_core::Message;
    use octotwin_core::msg::PathTiming;

    const BANDWIDTH_HZ: f64 = 5.0;
    const ZERO: JointVec = [0.0; JOINTS];
    const NO_PAYLOAD: [f64; 2] = [0.0; 2];

    /// The reference robot's controllers at 5 Hz, run every millisecond.
    fn controllers(gravity_ff: bool) -> JointControllers {
        JointControllers::new(
            &Robot::reference(),
            BANDWIDTH_HZ,
            CONTROL_PERIOD,
            gravity_ff,
        )
    }

    /// One period with the robot at rest: desired position `q_des`, measured `q`, every
    /// velocity and acceleration zero, no payload, per-joint feed-forward.
    fn at_rest(c: &mut JointControllers, q_des: &JointVec, q: &JointVec) -> Output {
        c.update(
            (q_des, &ZERO, &ZERO),
            (q, &ZERO),
            NO_PAYLOAD,
            (FeedForward::Joint, (q_des, &ZERO, &ZERO)),
        )
    }

    /// |a − b| ≤ tol·max(|a|, |b|, floor).
    fn close(a: f64, b: f64, tol: f64, floor: f64) -> bool {
        (a - b).abs() <= tol * a.abs().max(b.abs()).max(floor)
    }

    #[test]
    fn gains_place_a_triple_pole_at_the_bandwidth_from_the_stretched_pose_inertia() {
        let robot = Robot::reference();
        let c = controllers(true);
        let w = std::f64::consts::TAU * BANDWIDTH_HZ; // 10π rad/s
        for arm in Arm::BOTH {
            let chain = robot.arm(arm);
            let locked = chain.locked_joint_inertia(&chain.pose(&[0.0; ARM_JOINTS]), 0.0);
            for k in 0..ARM_JOINTS {
                let j = arm.offset() + k;
                let (d, g) = (&robot.drives[j], c.gains()[j]);
                // J = locked-joint inertia in the stretched pose + N²·Jm.
                let inertia = locked[k] + d.gear * d.gear * d.rotor_inertia;
                assert_eq!(g.inertia, inertia, "joint {j}");
                assert!(g.inertia > 0.0);
                // (s + ω)³·J = J·s³ + 3Jω·s² + 3Jω²·s + Jω³.
                assert!(close(g.kd, 3.0 * inertia * w, 1e-12, 0.0), "joint {j}");
                assert!(close(g.kp, 3.0 * inertia * w * w, 1e-12, 0.0), "joint {j}");
                assert!(close(g.ki, inertia * w.powi(3), 1e-12, 0.0), "joint {j}");
                assert!(close(g.kp / g.kd, w, 1e-12, 0.0), "joint {j}");
                assert!(close(g.ki / g.kp, w / 3.0, 1e-12, 0.0), "joint {j}");
                assert_eq!(g.torque_per_amp, d.gear * d.kt);
                assert_eq!(
                    (g.current_limit, g.coulomb, g.viscous),
                    (d.current_limit, d.coulomb, d.viscous)
                );
            }
        }
        // By hand, from the drive table's wrist pitch row (N = 80, Jm = 1.37e-5 kg·m²,
        // Kt = 0.1984 N·m/A, 1.5 A): N²·Jm = 0.08768 kg·m², N·Kt = 15.872 N·m/A.
        let chain = robot.arm(Arm::Left);
        let wrist_link = chain.locked_joint_inertia(&chain.pose(&[0.0; ARM_JOINTS]), 0.0)[3];
        let wrist = c.gains()[3];
        assert!(close(wrist.inertia - wrist_link, 0.08768, 1e-12, 0.0));
        assert!(close(wrist.torque_per_amp, 15.872, 1e-12, 0.0));
        assert_eq!(wrist.current_limit, 1.5);
        // Twice the bandwidth: ω doubles exactly, so Kd ×2, Kp ×4, Ki ×8 bit for bit.
        let fast = JointControllers::new(&robot, 2.0 * BANDWIDTH_HZ, CONTROL_PERIOD, true);
        for (g, f) in c.gains().iter().zip(fast.gains()) {
            assert_eq!((f.kd, f.kp, f.ki), (2.0 * g.kd, 4.0 * g.kp, 8.0 * g.ki));
            assert_eq!(f.inertia, g.inertia);
        }
    }

    #[test]
    fn with_zero_error_the_output_is_exactly_the_feed_forward() {
        let robot = Robot::reference();
        let q = [0.0, 0.4, -0.7, 0.3, 0.1, -0.5, 0.9, -0.2];
        let payload = [0.5, 0.0];
        // At rest without gravity feed-forward: nothing to feed forward, nothing to correct.
        for kind in [FeedForward::Joint, FeedForward::RigidBody] {
            let mut c = controllers(false);
            let out = c.update(
                (&q, &ZERO, &ZERO),
                (&q, &ZERO),
                payload,
                (kind, (&q, &ZERO, &ZERO)),
            );
            assert_eq!((out.demand, out.current), (ZERO, ZERO), "{kind:?}");
        }
        // At rest with it: the description's static gravity torque over N·Kt, exactly, and
        // the rigid-body feed-forward (RNEA at rest) agrees to rounding.
        let mut c = controllers(true);
        let joint = c.update(
            (&q, &ZERO, &ZERO),
            (&q, &ZERO),
            payload,
            (FeedForward::Joint, (&q, &ZERO, &ZERO)),
        );
        let rigid = c.update(
            (&q, &ZERO, &ZERO),
            (&q, &ZERO),
            payload,
            (FeedForward::RigidBody, (&q, &ZERO, &ZERO)),
        );
        let mut largest: f64 = 0.0;
        for arm in Arm::BOTH {
            let chain = robot.arm(arm);
            let gravity = chain.gravity_torques(&chain.pose(&arm_q(&q, arm)), payload[arm.index()]);
            for k in 0..ARM_JOINTS {
                let j = arm.offset() + k;
                let d = &robot.drives[j];
                let hold = gravity[k] / (d.gear * d.kt);
                assert_eq!(joint.demand[j], hold, "joint {j}");
                assert_eq!(
                    joint.current[j],
                    hold.clamp(-d.current_limit, d.current_limit)
                );
                assert!(close(rigid.demand[j], hold, 1e-9, 1e-3), "joint {j}");
                largest = largest.max(hold.abs());
            }
        }
        assert!(largest > 0.1, "the pose must load some joint: {largest} A");

        // Moving, per joint: J·q̈ + B·q̇ + Fc·tanh(q̇/0.02) over N·Kt, exactly. At q̇ = 0.02
        // rad/s the smoothed sign is tanh 1 = 0.7615941559557649.
        let mut c = controllers(false);
        let (qd, qdd) = ([0.02; JOINTS], [2.0; JOINTS]);
        let out = c.update(
            (&q, &qd, &qdd),
            (&q, &qd),
            NO_PAYLOAD,
            (FeedForward::Joint, (&q, &qd, &qdd)),
        );
        for (j, g) in c.gains().iter().enumerate() {
            let torque = g.inertia * 2.0 + g.viscous * 0.02 + g.coulomb * 0.761_594_155_955_764_9;
            assert!(
                close(out.demand[j] * g.torque_per_amp, torque, 1e-12, 0.0),
                "joint {j}"
            );
        }
        // Friction is odd in q̇: the opposite velocity gives the opposite current, bit for bit.
        let neg = [-0.02; JOINTS];
        let friction = |c: &mut JointControllers, v: &JointVec| {
            c.update(
                (&q, v, &ZERO),
                (&q, v),
                NO_PAYLOAD,
                (FeedForward::Joint, (&q, v, &ZERO)),
            )
            .demand
        };
        let (up, down) = (friction(&mut c, &qd), friction(&mut c, &neg));
        assert_eq!(up, down.map(|x| -x));

        // Rigid body at rest in the stretched pose, one joint accelerated: M_kk·q̈_k is the
        // per-joint J·q̈_k (the locked-joint inertia is M's diagonal); the per-joint
        // feed-forward leaves the other joints' coupling torques M_jk·q̈_k out.
        let mut coupling: f64 = 0.0;
        for k in 0..JOINTS {
            let mut qdd = ZERO;
            qdd[k] = 3.0;
            let feed = |kind| (kind, (&ZERO, &ZERO, &qdd));
            let joint = c.update(
                (&ZERO, &ZERO, &qdd),
                (&ZERO, &ZERO),
                NO_PAYLOAD,
                feed(FeedForward::Joint),
            );
            let rigid = c.update(
                (&ZERO, &ZERO, &qdd),
                (&ZERO, &ZERO),
                NO_PAYLOAD,
                feed(FeedForward::RigidBody),
            );
            let g = c.gains()[k];
            assert_eq!(joint.demand[k], g.inertia * 3.0 / g.torque_per_amp);
            assert!(
                close(rigid.demand[k], joint.demand[k], 1e-9, 0.0),
                "joint {k}"
            );
            for j in (0..JOINTS).filter(|&j| j != k) {
                assert_eq!(joint.demand[j], 0.0);
                coupling = coupling.max(rigid.demand[j].abs());
            }
        }
        assert!(
            coupling > 1e-3,
            "the arms' joints are coupled: {coupling} A"
        );
    }

    #[test]
    fn a_timed_plan_gets_the_rigid_body_feed_forward_and_an_rccl_plan_the_per_joint_one() {
        let mut plan = Plan {
            schema: Plan::VERSION,
            run_id: 1,
            via: vec![ZERO, [0.1; JOINTS]],
            segment_times: vec![1.0],
            transition_times: vec![0.2, 0.2],
            payload: NO_PAYLOAD,
            tcp_path: None,
            constraints: Vec::new(),
            timing: None,
            label: String::new(),
        };
        assert_eq!(FeedForward::for_plan(&plan), FeedForward::Joint);
        plan.timing = Some(PathTiming {
            s: vec![0.0, 0.7, 1.4],
            sd: vec![0.0, 1.0, 0.0],
        });
        assert_eq!(FeedForward::for_plan(&plan), FeedForward::RigidBody);
    }

    #[test]
    fn a_constant_error_integrates_linearly_by_ki_e_dt_every_period() {
        let mut c = controllers(false);
        let gains = *c.gains();
        let e: JointVec = std::array::from_fn(|j| if j % 2 == 0 { 1e-3 } else { -1e-3 });
        for n in 1..=100 {
            let out = at_rest(&mut c, &e, &ZERO);
            for (j, g) in gains.iter().enumerate() {
                // The period's own increment is in its output already: n increments at n.
                let torque = g.kp * e[j] + f64::from(n) * g.ki * e[j] * CONTROL_PERIOD;
                let expected = torque / g.torque_per_amp;
                assert!(
                    close(out.demand[j], expected, 1e-12, 0.0),
                    "joint {j} period {n}: {} vs {expected}",
                    out.demand[j]
                );
                assert!(out.demand[j].abs() < g.current_limit, "joint {j} saturated");
                assert_eq!(out.current[j], out.demand[j]);
            }
        }
        // Zero error afterwards: P is gone, the integral of 100 periods stays.
        let out = at_rest(&mut c, &ZERO, &ZERO);
        for (j, g) in gains.iter().enumerate() {
            let expected = 100.0 * g.ki * e[j] * CONTROL_PERIOD / g.torque_per_amp;
            assert!(close(out.demand[j], expected, 1e-12, 0.0), "joint {j}");
        }
    }

    #[test]
    fn anti_windup_holds_the_integral_in_saturation_and_recovers_in_the_first_period() {
        let mut c = controllers(false);
        let gains = *c.gains();
        let small = [1e-3; JOINTS];
        for _ in 0..50 {
            at_rest(&mut c, &small, &ZERO);
        }
        let unsaturated = c.clone();
        let held = at_rest(&mut c.clone(), &ZERO, &ZERO).demand;

        // 1 rad of error saturates every joint: the output stays the same bit for bit, so
        // nothing is integrated (without anti-windup 200 periods would add 200·Ki·dt).
        let big = [1.0; JOINTS];
        let first = at_rest(&mut c, &big, &ZERO);
        for (j, g) in gains.iter().enumerate() {
            assert!(first.demand[j] > g.current_limit, "joint {j} not saturated");
            assert_eq!(first.current[j], g.current_limit);
        }
        for _ in 0..200 {
            assert_eq!(at_rest(&mut c, &big, &ZERO), first);
        }
        // Error gone: exactly the integral from before saturation.
        assert_eq!(at_rest(&mut c.clone(), &ZERO, &ZERO).demand, held);
        // Error reversed: from the first period on, the same output as a controller that
        // never saturated, inside the limits.
        let mut never = unsaturated;
        let reversed = [-1e-3; JOINTS];
        for _ in 0..10 {
            let out = at_rest(&mut c, &reversed, &ZERO);
            assert_eq!(out, at_rest(&mut never, &reversed, &ZERO));
            assert_eq!(out.current, out.demand);
        }

        // Saturated against the position error (here by a large velocity error of either
        // sign) the integral keeps moving: it drives the output back out of saturation.
        for sign in [1.0, -1.0] {
            let mut c = controllers(false);
            let (e, qd_des) = ([-sign * 1e-3; JOINTS], [sign * 10.0; JOINTS]);
            for _ in 0..20 {
                let out = c.update(
                    (&e, &qd_des, &ZERO),
                    (&ZERO, &ZERO),
                    NO_PAYLOAD,
                    (FeedForward::Joint, (&e, &ZERO, &ZERO)),
                );
                for (j, g) in gains.iter().enumerate() {
                    assert!(sign * out.demand[j] > g.current_limit, "joint {j}");
                    assert_eq!(out.current[j], sign * g.current_limit);
                }
            }
            let out = at_rest(&mut c, &ZERO, &ZERO);
            for (j, g) in gains.iter().enumerate() {
                let expected = 20.0 * g.ki * e[j] * CONTROL_PERIOD / g.torque_per_amp;
                assert!(close(out.demand[j], expected, 1e-12, 0.0), "joint {j}");
            }
        }
    }

    #[test]
    fn reset_makes_the_controllers_as_new() {
        // The controllers' only memory is the integrator (the D term acts on the measured
        // velocity error, so there is no derivative state to clear).
        let q = [0.0, 0.4, -0.7, 0.3, 0.1, -0.5, 0.9, -0.2];
        let mut used = controllers(true);
        for _ in 0..100 {
            at_rest(&mut used, &[0.01; JOINTS], &ZERO);
        }
        for _ in 0..10 {
            at_rest(&mut used, &[2.0; JOINTS], &ZERO);
        }
        let wound = at_rest(&mut used.clone(), &q, &q);
        used.reset();
        let mut fresh = controllers(true);
        let at_q = at_rest(&mut used.clone(), &q, &q);
        assert_ne!(
            wound, at_q,
            "the integral made a difference before the reset"
        );
        // Exactly the gravity hold at rest, then the same outputs as new controllers.
        assert_eq!(at_q, at_rest(&mut fresh.clone(), &q, &q));
        for n in 0..50 {
            let t = f64::from(n) * CONTROL_PERIOD;
            let q_des: JointVec = std::array::from_fn(|j| q[j] + 0.1 * (t * (j + 1) as f64).sin());
            let qd_des = [0.3 * t; JOINTS];
            let qdd_des = [0.3; JOINTS];
            let kind = if n % 2 == 0 {
                FeedForward::Joint
            } else {
                FeedForward::RigidBody
            };
            let step = |c: &mut JointControllers| {
                c.update(
                    (&q_des, &qd_des, &qdd_des),
                    (&q, &ZERO),
                    [0.5, 0.2],
                    (kind, (&q_des, &qd_des, &qdd_des)),
                )
            };
            assert_eq!(step(&mut used), step(&mut fresh), "period {n}");
        }
        // Reset again after moving: back to exactly the gravity hold.
        used.reset();
        assert_eq!(at_rest(&mut used, &q, &q), at_q);
    }

    #[test]
    fn the_output_is_clipped_to_the_current_limit_and_finite_for_extreme_inputs() {
        let values = [-1e6, -1.0, -1e-9, 0.0, 1e-9, 1.0, 1e6];
        let robot = Robot::reference();
        let mut c = controllers(true);
        let gains = *c.gains();
        let mut saturated = 0;
        for kind in [FeedForward::Joint, FeedForward::RigidBody] {
            for (a, &e) in values.iter().enumerate() {
                for (b, &ed) in values.iter().enumerate() {
                    for (k, &acc) in values.iter().enumerate() {
                        // Each joint gets its own mix of the three, the arms differ too.
                        let pick = |j: usize, i: usize| values[(i + j) % values.len()];
                        let q_des: JointVec = std::array::from_fn(|j| pick(j, a) + e);
                        let qd_des: JointVec = std::array::from_fn(|j| pick(j, b) - ed);
                        let qdd_des: JointVec = std::array::from_fn(|j| pick(j, k) * acc);
                        let q: JointVec = std::array::from_fn(|j| -pick(j, k));
                        let qd: JointVec = std::array::from_fn(|j| pick(j, a));
                        let out = c.update(
                            (&q_des, &qd_des, &qdd_des),
                            (&q, &qd),
                            [5.0, 0.0],
                            (kind, (&q_des, &qd_des, &qdd_des)),
                        );
                        for (j, g) in gains.iter().enumerate() {
                            let (i, d) = (out.current[j], out.demand[j]);
                            assert!(!d.is_nan(), "joint {j} demand NaN, {kind:?} {e} {ed} {acc}");
                            assert!(
                                i.is_finite() && i.abs() <= g.current_limit,
                                "joint {j}: {i}"
                            );
                            assert_eq!(i, d.clamp(-g.current_limit, g.current_limit));
                            assert_eq!(g.current_limit, robot.drives[j].current_limit);
                            if d.abs() > g.current_limit {
                                saturated += 1;
                            }
                        }
                    }
                }
            }
        }
        assert!(saturated > 0, "the extremes must saturate something");
    }
}

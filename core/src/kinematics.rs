//! Forward kinematics and the geometric Jacobian of each arm's tool centre point.

use nalgebra::{Matrix6x4, Rotation3, Unit, Vector3};

use crate::robot::{ARM_JOINTS, Arm, ArmChain, Frame, JointVec};

/// World frames of one arm at a configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmPose {
    /// Frame of each joint (after its rotation), in the world.
    pub joints: [Frame; ARM_JOINTS],
    /// Tool centre point frame, in the world.
    pub tcp: Frame,
}

impl ArmPose {
    /// World joint axis of joint `k` (unit vector).
    pub fn axis(&self, chain: &ArmChain, k: usize) -> Vector3<f64> {
        self.joints[k].rotation * chain.links[k].axis
    }

    /// World position of the centre of mass of link `k`.
    pub fn com(&self, chain: &ArmChain, k: usize) -> Vector3<f64> {
        self.joints[k].apply(&chain.links[k].com)
    }
}

/// The four joint angles of `arm` out of an 8-vector.
pub fn arm_q(q: &JointVec, arm: Arm) -> [f64; ARM_JOINTS] {
    std::array::from_fn(|k| q[arm.offset() + k])
}

impl ArmChain {
    /// Forward kinematics: T_k = T_{k−1} · origin_k · Rot(axis_k, q_k).
    pub fn pose(&self, q: &[f64; ARM_JOINTS]) -> ArmPose {
        let mut frame = Frame::identity();
        let mut joints = [frame; ARM_JOINTS];
        for (k, (link, joint)) in self.links.iter().zip(&mut joints).enumerate() {
            let rotation = Rotation3::from_axis_angle(&Unit::new_unchecked(link.axis), q[k]);
            // origin_k, then the joint's rotation about its own origin (no translation).
            let at_origin = frame.then(&link.origin);
            frame = Frame {
                rotation: at_origin.rotation * rotation.matrix(),
                translation: at_origin.translation,
            };
            *joint = frame;
        }
        ArmPose {
            joints,
            tcp: frame.then(&self.tcp),
        }
    }

    /// Geometric Jacobian of the TCP in world coordinates: rows 0–2 map q̇ to the TCP's linear
    /// velocity, rows 3–5 to its angular velocity. Column k = [z_k × (p_tcp − p_k); z_k].
    pub fn jacobian(&self, pose: &ArmPose) -> Matrix6x4<f64> {
        let mut jac = Matrix6x4::zeros();
        for k in 0..ARM_JOINTS {
            let z = pose.axis(self, k);
            let v = z.cross(&(pose.tcp.translation - pose.joints[k].translation));
            jac.fixed_view_mut::<3, 1>(0, k).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, k).copy_from(&z);
        }
        jac
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;

    #[test]
    fn stretched_arm_reaches_along_x() {
        let r = Robot::reference();
        let pose = r.arm(Arm::Left).pose(&[0.0; 4]);
        // Column 0.53 m, then 0.51 + 0.36 + 0.11 m along x.
        let tcp = pose.tcp.translation;
        assert!(
            (tcp - Vector3::new(0.98, 0.30, 0.53)).norm() < 1e-12,
            "{tcp}"
        );
        // Waist at +90°: the arm points along +y.
        let pose = r
            .arm(Arm::Right)
            .pose(&[std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0]);
        let tcp = pose.tcp.translation;
        assert!(
            (tcp - Vector3::new(0.0, -0.30 + 0.98, 0.53)).norm() < 1e-12,
            "{tcp}"
        );
        // Shoulder at +90° about y turns the arm from +x to −z.
        let pose = r
            .arm(Arm::Left)
            .pose(&[0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        let tcp = pose.tcp.translation;
        assert!(
            (tcp - Vector3::new(0.0, 0.30, 0.53 - 0.98)).norm() < 1e-12,
            "{tcp}"
        );
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let r = Robot::reference();
        let chain = r.arm(Arm::Right);
        let q = [0.3, -0.4, 0.7, -0.2];
        let jac = chain.jacobian(&chain.pose(&q));
        let h = 1e-6;
        for k in 0..4 {
            let (mut qp, mut qm) = (q, q);
            qp[k] += h;
            qm[k] -= h;
            let dp =
                (chain.pose(&qp).tcp.translation - chain.pose(&qm).tcp.translation) / (2.0 * h);
            let col = jac.fixed_view::<3, 1>(0, k);
            assert!((dp - col).norm() < 1e-8, "column {k}: {dp} vs {col}");
        }
    }
}

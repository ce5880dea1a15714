//! Static quantities of the robot description that a simple joint controller may use without
//! a model of the coupled dynamics: the gravity torques that hold a posture, and the
//! inertia each joint sees with the others locked (its nominal inertia for gain design).
//!
//! Both are closed formulas over the bodies beyond a joint; the twin's recursive algorithms
//! are tested against them.

use nalgebra::Vector3;

use crate::kinematics::ArmPose;
use crate::robot::{ARM_JOINTS, ArmChain};

/// Standard gravity, m/s², along −z.
pub const GRAVITY: f64 = 9.81;

/// Mass, world centre of mass and world inertia about it of each body of an arm (links 1–4,
/// then the TCP payload as a point mass on link 4), with the index of the joint carrying it.
pub fn bodies<'a>(
    chain: &'a ArmChain,
    pose: &'a ArmPose,
    payload: f64,
) -> impl Iterator<Item = (usize, f64, Vector3<f64>, nalgebra::Matrix3<f64>)> + 'a {
    let links = (0..ARM_JOINTS).map(move |k| {
        let r = pose.joints[k].rotation;
        let link = &chain.links[k];
        (
            k,
            link.mass,
            pose.com(chain, k),
            r * link.inertia * r.transpose(),
        )
    });
    let payload = std::iter::once((
        ARM_JOINTS - 1,
        payload,
        pose.tcp.translation,
        nalgebra::Matrix3::zeros(),
    ));
    links.chain(payload)
}

impl ArmChain {
    /// Joint torques that hold the arm still at `pose` with a point mass `payload` (kg) at
    /// the TCP: τ_k = −z_k · Σ_{bodies beyond k} (c − p_k) × m·g, g = (0, 0, −9.81).
    pub fn gravity_torques(&self, pose: &ArmPose, payload: f64) -> [f64; ARM_JOINTS] {
        let g = Vector3::new(0.0, 0.0, -GRAVITY);
        std::array::from_fn(|k| {
            let p = pose.joints[k].translation;
            let z = pose.axis(self, k);
            -bodies(self, pose, payload)
                .filter(|b| b.0 >= k)
                .map(|(_, m, c, _)| z.dot(&(c - p).cross(&(g * m))))
                .sum::<f64>()
        })
    }

    /// Inertia about joint k's axis of everything beyond it, other joints locked:
    /// J_k = Σ (z_kᵀ·I·z_k + m·|z_k × (c − p_k)|²), without the rotor (add N²·Jm).
    pub fn locked_joint_inertia(&self, pose: &ArmPose, payload: f64) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|k| {
            let p = pose.joints[k].translation;
            let z = pose.axis(self, k);
            bodies(self, pose, payload)
                .filter(|b| b.0 >= k)
                .map(|(_, m, c, i)| z.dot(&(i * z)) + m * z.cross(&(c - p)).norm_squared())
                .sum()
        })
    }
}

//! The robot description: geometry and inertias from a URDF, motors and drives from a TOML
//! drive table. This is the one place that knows the robot's numbers.
//!
//! The reference robot (the paper's Tables 1 and 2) is embedded in the binary
//! from `robot/octotwin.urdf` and `robot/drives.toml`; [`Robot::load`] reads a replacement
//! from a directory holding files of the same names.
//!
//! Joint order everywhere in octotwin: left arm joints 1–4, then right arm joints 1–4.

use std::path::Path;

use anyhow::{Context, bail, ensure};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// Number of joints of the robot (two arms of four).
pub const JOINTS: usize = 8;
/// Number of joints of one arm.
pub const ARM_JOINTS: usize = 4;
/// A value per joint, ordered left 1–4, right 1–4.
pub type JointVec = [f64; JOINTS];

/// File name of the URDF inside a robot directory.
pub const URDF_FILE: &str = "octotwin.urdf";
/// File name of the drive table inside a robot directory.
pub const DRIVES_FILE: &str = "drives.toml";

const REFERENCE_URDF: &str = include_str!("../../robot/octotwin.urdf");
const REFERENCE_DRIVES: &str = include_str!("../../robot/drives.toml");

/// One of the two arms.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arm {
    /// Joints 1–4, base at y = +0.30 m.
    Left,
    /// Joints 5–8, base at y = −0.30 m.
    Right,
}

impl Arm {
    /// Both arms in joint order.
    pub const BOTH: [Arm; 2] = [Arm::Left, Arm::Right];

    /// 0 for the left arm, 1 for the right arm.
    pub fn index(self) -> usize {
        match self {
            Arm::Left => 0,
            Arm::Right => 1,
        }
    }

    /// Name used in URDF frames and entity paths: `left` or `right`.
    pub fn name(self) -> &'static str {
        match self {
            Arm::Left => "left",
            Arm::Right => "right",
        }
    }

    /// Index of this arm's first joint in an 8-vector.
    pub fn offset(self) -> usize {
        self.index() * ARM_JOINTS
    }

    /// The arm that joint `j` (0..7) belongs to.
    pub fn of_joint(j: usize) -> Arm {
        if j < ARM_JOINTS {
            Arm::Left
        } else {
            Arm::Right
        }
    }
}

/// Name of joint `j` (0..7) in entity paths and reports: `left_1` … `right_4`.
pub fn joint_name(j: usize) -> String {
    let arm = if j < ARM_JOINTS { "left" } else { "right" };
    format!("{arm}_{}", j % ARM_JOINTS + 1)
}

/// A rigid transform as rotation + translation (parent ← child).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// Orientation of the child frame in the parent frame.
    pub rotation: Matrix3<f64>,
    /// Origin of the child frame in the parent frame, m.
    pub translation: Vector3<f64>,
}

impl Frame {
    /// The identity transform.
    pub fn identity() -> Self {
        Frame {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// This transform followed by `child` (`self ∘ child`).
    #[inline]
    pub fn then(&self, child: &Frame) -> Frame {
        Frame {
            rotation: self.rotation * child.rotation,
            translation: self.translation + self.rotation * child.translation,
        }
    }

    /// A point given in the child frame, expressed in the parent frame.
    #[inline]
    pub fn apply(&self, point: &Vector3<f64>) -> Vector3<f64> {
        self.translation + self.rotation * point
    }

    fn from_pose(pose: &urdf_rs::Pose) -> Frame {
        let [x, y, z] = pose.xyz.0;
        let [roll, pitch, yaw] = pose.rpy.0;
        // URDF rpy is R = Rz(yaw)·Ry(pitch)·Rx(roll), which is nalgebra's convention.
        Frame {
            rotation: *Rotation3::from_euler_angles(roll, pitch, yaw).matrix(),
            translation: Vector3::new(x, y, z),
        }
    }
}

/// One moving body of an arm: the revolute joint that carries it and its inertia.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Link {
    /// Joint frame at q = 0 relative to the previous joint's frame (or the world for joint 1).
    pub origin: Frame,
    /// Joint axis, unit vector in the joint frame.
    pub axis: Vector3<f64>,
    /// Link mass, kg.
    pub mass: f64,
    /// Centre of mass in the joint frame, m.
    pub com: Vector3<f64>,
    /// Inertia tensor about the centre of mass in the joint frame, kg·m².
    pub inertia: Matrix3<f64>,
}

/// The kinematic chain of one arm, from the world to its tool centre point.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmChain {
    /// Which arm.
    pub arm: Arm,
    /// Links 1–4.
    pub links: [Link; ARM_JOINTS],
    /// Tool centre point frame relative to the frame of joint 4.
    pub tcp: Frame,
}

/// Motor, gear and drive data of one joint (a row of the drive table).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointDrive {
    /// Joint name, e.g. `shoulder`.
    pub name: String,
    /// Gear ratio N (motor turns per joint turn).
    pub gear: f64,
    /// Rotor inertia Jm at the motor shaft, kg·m².
    pub rotor_inertia: f64,
    /// Torque constant Kt, N·m/A.
    pub kt: f64,
    /// Back-EMF constant Kb, V·s/rad.
    pub kb: f64,
    /// Armature resistance R, Ω.
    pub resistance: f64,
    /// Armature inductance L, H.
    pub inductance: f64,
    /// Current limit D_limit, A.
    pub current_limit: f64,
    /// Coulomb friction at the joint, N·m.
    pub coulomb: f64,
    /// Viscous friction at the joint, N·m·s/rad.
    pub viscous: f64,
}

impl JointDrive {
    /// Reflected rotor inertia N²·Jm at the joint, kg·m².
    pub fn reflected_inertia(&self) -> f64 {
        self.gear * self.gear * self.rotor_inertia
    }

    /// Joint torque per ampere of motor current, N·Kt, N·m/A.
    pub fn torque_per_amp(&self) -> f64 {
        self.gear * self.kt
    }

    /// Peak joint torque at the current limit, N·m.
    pub fn peak_torque(&self) -> f64 {
        self.torque_per_amp() * self.current_limit
    }

    /// Joint angle of one encoder count, rad.
    pub fn encoder_resolution(&self, counts_per_rev: u32) -> f64 {
        std::f64::consts::TAU / (f64::from(counts_per_rev) * self.gear)
    }
}

/// The drive electronics shared by all joints (`[electronics]` in the drive table).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Electronics {
    /// Bus voltage, V: the current loop's output saturates at ±bus_voltage.
    pub bus_voltage: f64,
    /// Bandwidth of the drives' PI current loop, Hz.
    pub current_loop_bandwidth_hz: f64,
    /// Encoder counts per motor revolution.
    pub encoder_counts_per_rev: u32,
    /// σ of the optional position measurement noise, encoder counts.
    pub noise_position_counts: f64,
    /// σ of the optional current measurement noise, A.
    pub noise_current: f64,
    /// Holding-brake torque as a multiple of the joint's peak motor torque.
    pub brake_torque_factor: f64,
}

/// The drive table file: electronics plus one `[[joint]]` row per joint of one arm (used for
/// both arms) or eight rows.
#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct DriveFile {
    electronics: Electronics,
    joint: Vec<JointDrive>,
}

/// Position and velocity limits of one joint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointLimit {
    /// Lower position limit, rad.
    pub lower: f64,
    /// Upper position limit, rad.
    pub upper: f64,
    /// Velocity limit S_limit, rad/s.
    pub velocity: f64,
}

/// The whole robot: both arm chains, per-joint drives and limits.
#[derive(Clone, Debug, PartialEq)]
pub struct Robot {
    /// URDF robot name.
    pub name: String,
    /// Left and right chains.
    pub arms: [ArmChain; 2],
    /// Drive rows expanded to the eight joints.
    pub drives: Vec<JointDrive>,
    /// Shared drive electronics.
    pub electronics: Electronics,
    /// Position and velocity limits per joint.
    pub limits: [JointLimit; JOINTS],
}

impl Robot {
    /// The reference robot, embedded at build time.
    pub fn reference() -> Robot {
        // The embedded files are tested; failing here is a build defect, not bad input.
        Robot::from_strs(REFERENCE_URDF, REFERENCE_DRIVES)
            .expect("embedded reference robot description is valid")
    }

    /// Loads `octotwin.urdf` and `drives.toml` from `dir`.
    pub fn load(dir: &Path) -> anyhow::Result<Robot> {
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))
        };
        Robot::from_strs(&read(URDF_FILE)?, &read(DRIVES_FILE)?)
            .with_context(|| format!("robot description in {}", dir.display()))
    }

    /// The reference robot, or the one in `dir` when given.
    pub fn load_or_reference(dir: Option<&Path>) -> anyhow::Result<Robot> {
        dir.map_or_else(|| Ok(Robot::reference()), Robot::load)
    }

    /// The URDF text of the robot in `dir` (the reference robot's without one), as
    /// [`Robot::load_or_reference`] reads it: what `robot_description` carries.
    pub fn urdf_or_reference(dir: Option<&Path>) -> anyhow::Result<String> {
        let Some(dir) = dir else {
            return Ok(REFERENCE_URDF.to_string());
        };
        let path = dir.join(URDF_FILE);
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))
    }

    /// Parses a URDF text and a drive-table text and checks them.
    pub fn from_strs(urdf: &str, drives: &str) -> anyhow::Result<Robot> {
        let model = urdf_rs::read_from_string(urdf).context("parsing URDF")?;
        let DriveFile {
            electronics,
            joint: rows,
        } = toml::from_str(drives).context("parsing drive table")?;
        let drives: Vec<JointDrive> = match rows.len() {
            ARM_JOINTS => rows.iter().chain(rows.iter()).cloned().collect(),
            JOINTS => rows,
            n => bail!("drive table has {n} joint rows, expected {ARM_JOINTS} or {JOINTS}"),
        };
        for d in &drives {
            check_drive(d).with_context(|| format!("drive row `{}`", d.name))?;
        }
        ensure!(
            electronics.bus_voltage > 0.0
                && electronics.current_loop_bandwidth_hz > 0.0
                && electronics.encoder_counts_per_rev > 0
                && electronics.noise_position_counts >= 0.0
                && electronics.noise_current >= 0.0
                && electronics.brake_torque_factor > 0.0,
            "drive electronics must be positive (noise may be zero)"
        );
        let mut limits = [JointLimit {
            lower: 0.0,
            upper: 0.0,
            velocity: 0.0,
        }; JOINTS];
        let left = arm_chain(&model, Arm::Left, &mut limits)?;
        let right = arm_chain(&model, Arm::Right, &mut limits)?;
        Ok(Robot {
            name: model.name,
            arms: [left, right],
            drives,
            electronics,
            limits,
        })
    }

    /// The embedded reference description: (URDF text, drive-table text).
    pub fn reference_texts() -> (&'static str, &'static str) {
        (REFERENCE_URDF, REFERENCE_DRIVES)
    }

    /// The drive table of this robot (eight rows) as TOML that [`Robot::from_strs`] reads.
    pub fn drives_toml(&self) -> anyhow::Result<String> {
        let file = DriveFile {
            electronics: self.electronics.clone(),
            joint: self.drives.clone(),
        };
        toml::to_string(&file).context("writing the drive table")
    }

    /// `urdf` (the description this robot was read from) with every arm link's mass, centre
    /// of mass and inertia replaced by this robot's; geometry and limits are kept.
    pub fn write_urdf(&self, urdf: &str) -> anyhow::Result<String> {
        let mut model = urdf_rs::read_from_string(urdf).context("parsing URDF")?;
        for arm in Arm::BOTH {
            let names: Vec<String> = joints_to_tcp(&model, arm)?
                .iter()
                .filter(|j| matches!(j.joint_type, urdf_rs::JointType::Revolute))
                .map(|j| j.child.link.clone())
                .collect();
            ensure!(
                names.len() == ARM_JOINTS,
                "arm `{}` has {} revolute joints",
                arm.name(),
                names.len()
            );
            for (k, name) in names.iter().enumerate() {
                let link = &self.arm(arm).links[k];
                let target = model
                    .links
                    .iter_mut()
                    .find(|l| &l.name == name)
                    .with_context(|| format!("URDF has no link `{name}`"))?;
                let i = &link.inertia;
                target.inertial.mass.value = link.mass;
                target.inertial.origin.xyz = urdf_rs::Vec3([link.com.x, link.com.y, link.com.z]);
                target.inertial.origin.rpy = urdf_rs::Vec3([0.0; 3]);
                target.inertial.inertia = urdf_rs::Inertia {
                    ixx: i[(0, 0)],
                    ixy: i[(0, 1)],
                    ixz: i[(0, 2)],
                    iyy: i[(1, 1)],
                    iyz: i[(1, 2)],
                    izz: i[(2, 2)],
                };
            }
        }
        urdf_rs::write_to_string(&model).context("writing URDF")
    }

    /// The chain of one arm.
    pub fn arm(&self, arm: Arm) -> &ArmChain {
        &self.arms[arm.index()]
    }

    /// Current limits D_limit per joint, A.
    pub fn current_limits(&self) -> JointVec {
        std::array::from_fn(|j| self.drives[j].current_limit)
    }

    /// Velocity limits S_limit per joint, rad/s.
    pub fn velocity_limits(&self) -> JointVec {
        std::array::from_fn(|j| self.limits[j].velocity)
    }

    /// Whether every joint of `q` lies within its position limits.
    pub fn within_position_limits(&self, q: &JointVec) -> bool {
        q.iter()
            .zip(&self.limits)
            .all(|(q, l)| (l.lower..=l.upper).contains(q))
    }
}

fn check_drive(d: &JointDrive) -> anyhow::Result<()> {
    let positive = [
        ("gear", d.gear),
        ("rotor_inertia", d.rotor_inertia),
        ("kt", d.kt),
        ("kb", d.kb),
        ("resistance", d.resistance),
        ("inductance", d.inductance),
        ("current_limit", d.current_limit),
    ];
    for (name, v) in positive {
        ensure!(v.is_finite() && v > 0.0, "{name} must be positive, got {v}");
    }
    for (name, v) in [("coulomb", d.coulomb), ("viscous", d.viscous)] {
        ensure!(v.is_finite() && v >= 0.0, "{name} must be ≥ 0, got {v}");
    }
    Ok(())
}

/// Walks the URDF from `{arm}_tcp` up to the root: exactly four revolute joints, fixed joints
/// folded into the next transform, links behind fixed joints massless.
fn arm_chain(
    model: &urdf_rs::Robot,
    arm: Arm,
    limits: &mut [JointLimit; JOINTS],
) -> anyhow::Result<ArmChain> {
    let path = joints_to_tcp(model, arm)?;
    let mut links = Vec::with_capacity(ARM_JOINTS);
    let mut pending = Frame::identity();
    for joint in path {
        let origin = pending.then(&Frame::from_pose(&joint.origin));
        let child = model
            .links
            .iter()
            .find(|l| l.name == joint.child.link)
            .with_context(|| format!("URDF joint `{}` names a missing child", joint.name))?;
        match joint.joint_type {
            urdf_rs::JointType::Revolute => {
                let k = links.len();
                ensure!(
                    k < ARM_JOINTS,
                    "arm `{}` has more than {ARM_JOINTS} revolute joints",
                    arm.name()
                );
                let axis = joint_axis(joint)?;
                limits[arm.offset() + k] = joint_limit(joint)?;
                links.push(revolute_link(origin, axis, child)?);
                pending = Frame::identity();
            }
            urdf_rs::JointType::Fixed => {
                ensure!(
                    child.inertial.mass.value == 0.0,
                    "link `{}` behind fixed joint `{}` must be massless",
                    child.name,
                    joint.name
                );
                pending = origin;
            }
            ref other => bail!("joint `{}` has unsupported type {other:?}", joint.name),
        }
    }
    let links: [Link; ARM_JOINTS] = links.try_into().map_err(|l: Vec<Link>| {
        anyhow::anyhow!(
            "arm `{}` has {} revolute joints, expected {ARM_JOINTS}",
            arm.name(),
            l.len()
        )
    })?;
    Ok(ArmChain {
        arm,
        links,
        tcp: pending,
    })
}

/// The joints from the root down to `{arm}_tcp`, found by walking up from the TCP link
/// through each link's parent joint; fails when the TCP link is missing or the chain is cyclic.
fn joints_to_tcp(model: &urdf_rs::Robot, arm: Arm) -> anyhow::Result<Vec<&urdf_rs::Joint>> {
    let tcp_name = format!("{}_tcp", arm.name());
    ensure!(
        model.links.iter().any(|l| l.name == tcp_name),
        "URDF has no link `{tcp_name}`"
    );
    let mut path = Vec::new();
    let mut link = tcp_name.as_str();
    while let Some(joint) = model.joints.iter().find(|j| j.child.link == link) {
        ensure!(path.len() < 64, "URDF chain to `{tcp_name}` is cyclic");
        path.push(joint);
        link = &joint.parent.link;
    }
    path.reverse();
    Ok(path)
}

/// The axis of a revolute joint as a unit vector in its joint frame; fails on a zero axis.
fn joint_axis(joint: &urdf_rs::Joint) -> anyhow::Result<Vector3<f64>> {
    let axis = Vector3::from(joint.axis.xyz.0);
    let axis = Unit::try_new(axis, 1e-9)
        .with_context(|| format!("joint `{}` has a zero axis", joint.name))?;
    Ok(axis.into_inner())
}

/// The position and velocity limits of a revolute joint; fails unless the position limits
/// are finite with lower < upper and the velocity limit is finite and positive.
fn joint_limit(joint: &urdf_rs::Joint) -> anyhow::Result<JointLimit> {
    let lim = &joint.limit;
    ensure!(
        lim.lower.is_finite() && lim.upper.is_finite() && lim.lower < lim.upper,
        "joint `{}` needs finite position limits lower < upper",
        joint.name
    );
    ensure!(
        lim.velocity.is_finite() && lim.velocity > 0.0,
        "joint `{}` needs a positive velocity limit",
        joint.name
    );
    Ok(JointLimit {
        lower: lim.lower,
        upper: lim.upper,
        velocity: lim.velocity,
    })
}

/// The link carried by a revolute joint at `origin` about `axis`: mass, centre of mass and
/// inertia of its child link, expressed in the joint frame; fails on an invalid mass.
fn revolute_link(origin: Frame, axis: Vector3<f64>, child: &urdf_rs::Link) -> anyhow::Result<Link> {
    let inertial = &child.inertial;
    let i = &inertial.inertia;
    let body = Frame::from_pose(&inertial.origin);
    let inertia_com = Matrix3::new(
        i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
    );
    ensure!(
        inertial.mass.value.is_finite() && inertial.mass.value >= 0.0,
        "link `{}` has an invalid mass",
        child.name
    );
    Ok(Link {
        origin,
        axis,
        mass: inertial.mass.value,
        com: body.translation,
        // Rotate the inertia from the inertial frame into the joint frame.
        inertia: body.rotation * inertia_com * body.rotation.transpose(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_robot_matches_design_tables() {
        let r = Robot::reference();
        let left = r.arm(Arm::Left);
        let right = r.arm(Arm::Right);
        assert_eq!(left.links[0].mass, 17.007);
        assert_eq!(right.links[0].mass, 17.07);
        assert_eq!(
            left.links[0].origin.translation,
            Vector3::new(0.0, 0.30, 0.0)
        );
        assert_eq!(
            right.links[0].origin.translation,
            Vector3::new(0.0, -0.30, 0.0)
        );
        assert_eq!(
            left.links[2].origin.translation,
            Vector3::new(0.51, 0.0, 0.0)
        );
        assert_eq!(left.tcp.translation, Vector3::new(0.11, 0.0, 0.0));
        assert_eq!(left.links[1].axis, Vector3::y());
        // Reflected rotor inertia N²·Jm (the reference values: 0.85 / 0.25 / 1.27 / 0.088).
        let reflected: Vec<f64> = r.drives[..4]
            .iter()
            .map(|d| d.reflected_inertia())
            .collect();
        for (got, want) in reflected.iter().zip([0.8506, 0.2514, 1.2745, 0.0877]) {
            assert!((got - want).abs() < 1e-3, "{got} vs {want}");
        }
        assert_eq!(r.current_limits(), [6.0, 6.0, 3.0, 1.5, 6.0, 6.0, 3.0, 1.5]);
        assert_eq!(
            r.velocity_limits(),
            [1.5, 2.0, 1.0, 2.5, 1.5, 2.0, 1.0, 2.5]
        );
        assert!((r.limits[1].upper - 100f64.to_radians()).abs() < 1e-6);
    }

    #[test]
    fn written_description_reads_back() {
        let mut r = Robot::reference();
        r.arms[1].links[3].mass = 2.3;
        r.arms[1].links[3].com.x = 0.04;
        r.drives[2].viscous = 0.61;
        let urdf = r.write_urdf(REFERENCE_URDF).unwrap();
        let back = Robot::from_strs(&urdf, &r.drives_toml().unwrap()).unwrap();
        assert_eq!(back.arms[1].links[3].mass, 2.3);
        assert!((back.arms[1].links[3].com.x - 0.04).abs() < 1e-12);
        assert_eq!(back.drives[2].viscous, 0.61);
        assert_eq!(back.limits, r.limits);
        assert_eq!(back.arms[0], r.arms[0]);
    }

    #[test]
    fn rejects_broken_descriptions() {
        let drives = REFERENCE_DRIVES;
        let no_tcp = REFERENCE_URDF.replace("right_tcp", "right_tool");
        assert!(Robot::from_strs(&no_tcp, drives).is_err());
        let bad_gear = drives.replace("gear = 85.0", "gear = -85.0");
        assert!(Robot::from_strs(REFERENCE_URDF, &bad_gear).is_err());
        assert!(Robot::from_strs("<robot", drives).is_err());
        assert!(Robot::from_strs(REFERENCE_URDF, "bus_voltage = 1").is_err());
    }
}

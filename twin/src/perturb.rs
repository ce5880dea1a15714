//! A plant that differs from its description: the "true" robot the twin simulates while the
//! controller keeps the nominal description.
//!
//! A perturbation file (TOML, `octotwin-twin --perturb FILE`) scales per-link inertial data
//! and per-joint drive data, adds an unknown point-mass payload at each TCP, sets the sensor
//! noise and delays the drives by whole control periods. Every key is optional; per-joint
//! arrays are ordered left 1–4, right 1–4 (joint j carries link j):
//!
//! ```toml
//! payload = [0.4, 0.0]          # kg at the left and right TCP, unknown to the controller
//! mass_scale = [1, 1, 1.1, 0.9, 1, 1, 1.1, 0.9]
//! com_scale = [1, 1, 1, 1, 1, 1, 1, 1]        # scales the centre-of-mass vector
//! inertia_scale = [1, 1, 1, 1, 1, 1, 1, 1]    # scales the inertia about the centre of mass
//! coulomb_scale = [1.5, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5]
//! viscous_scale = [0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7]
//! kt_scale = [1, 1, 1, 1, 1, 1, 1, 1]         # torque constant of the motor
//! rotor_inertia_scale = [1, 1, 1, 1, 1, 1, 1, 1]
//! resistance_scale = [1, 1, 1, 1, 1, 1, 1, 1]
//! drive_delay = 1               # control periods between a command and its effect
//! noise_seed = 7                # sensor noise on with this seed …
//! noise_current = 0.01          # … σ of the current sensor, A (default: drive table)
//! noise_position_counts = 1.0   # … σ of the encoders, counts (default: drive table)
//!
//! [random]                      # a seeded draw on top of the scales above
//! seed = 3
//! mass = 0.1                    # every link mass × U(1 − 0.1, 1 + 0.1)
//! com = 0.0                     # likewise for the other scales
//! inertia = 0.0
//! coulomb = 0.0
//! viscous = 0.0
//! kt = 0.0
//! rotor_inertia = 0.0
//! resistance = 0.0
//! payload = 0.0                 # each TCP payload + U(0, 0.0) kg
//! ```
//!
//! The reported current torque (`JointState::torque`) stays N·Kt·i with the *nominal* Kt:
//! that is what a drive that believes its data sheet reports.

use std::path::Path;

use anyhow::{Context, ensure};
use octotwin_core::robot::{ARM_JOINTS, Arm, JOINTS, JointVec, Robot};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, Uniform};
use serde::{Deserialize, Serialize};

/// Largest accepted drive delay, control periods.
pub const MAX_DRIVE_DELAY: u32 = 100;

const ONES: JointVec = [1.0; JOINTS];

fn ones() -> JointVec {
    ONES
}

/// Spreads of a seeded random draw (relative, uniform ±spread; payload in kg, uniform
/// [0, payload]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Spreads {
    /// Seed of the draw.
    pub seed: u64,
    /// Link masses.
    pub mass: f64,
    /// Centre-of-mass vectors.
    pub com: f64,
    /// Inertias about the centre of mass.
    pub inertia: f64,
    /// Coulomb friction.
    pub coulomb: f64,
    /// Viscous friction.
    pub viscous: f64,
    /// Motor torque constants.
    pub kt: f64,
    /// Rotor inertias.
    pub rotor_inertia: f64,
    /// Armature resistances.
    pub resistance: f64,
    /// Added payload at each TCP, kg.
    pub payload: f64,
}

impl Spreads {
    /// The tolerances of a robot as built against its data sheet, drawn with `seed`: link
    /// masses, inertias, rotor inertias and resistances ±10 %, centres of mass ±5 %, Coulomb
    /// and viscous friction ±30 % (friction varies most, with temperature and wear), torque
    /// constants ±5 % (a motor's data-sheet tolerance), and up to 0.2 kg unknown at each TCP
    /// (a gripper's cabling, a fixture). The robust optimiser's plants are such draws.
    pub fn as_built(seed: u64) -> Spreads {
        Spreads {
            seed,
            mass: 0.10,
            com: 0.05,
            inertia: 0.10,
            coulomb: 0.30,
            viscous: 0.30,
            kt: 0.05,
            rotor_inertia: 0.10,
            resistance: 0.10,
            payload: 0.2,
        }
    }

    /// What is left unknown of a robot whose model was identified from its track records
    /// to within the identification's goals, drawn with `seed`: inertial parameters, rotor
    /// inertias, resistances and torque constants ±2 %, Coulomb and viscous friction ±5 %,
    /// and up to 0.05 kg unknown at each TCP.
    pub fn identified(seed: u64) -> Spreads {
        Spreads {
            seed,
            mass: 0.02,
            com: 0.02,
            inertia: 0.02,
            coulomb: 0.05,
            viscous: 0.05,
            kt: 0.02,
            rotor_inertia: 0.02,
            resistance: 0.02,
            payload: 0.05,
        }
    }
}

/// How the plant differs from its description (see the module docs for the file format).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Perturbation {
    /// Point-mass payload at the left and right TCP added to whatever a reset asks for, kg.
    #[serde(default)]
    pub payload: [f64; 2],
    /// Link mass factors.
    #[serde(default = "ones")]
    pub mass_scale: JointVec,
    /// Centre-of-mass vector factors.
    #[serde(default = "ones")]
    pub com_scale: JointVec,
    /// Factors of the inertia about the centre of mass.
    #[serde(default = "ones")]
    pub inertia_scale: JointVec,
    /// Coulomb friction factors.
    #[serde(default = "ones")]
    pub coulomb_scale: JointVec,
    /// Viscous friction factors.
    #[serde(default = "ones")]
    pub viscous_scale: JointVec,
    /// Torque-constant factors.
    #[serde(default = "ones")]
    pub kt_scale: JointVec,
    /// Rotor-inertia factors.
    #[serde(default = "ones")]
    pub rotor_inertia_scale: JointVec,
    /// Armature-resistance factors.
    #[serde(default = "ones")]
    pub resistance_scale: JointVec,
    /// Control periods between a command's arrival and its effect on the drives.
    #[serde(default)]
    pub drive_delay: u32,
    /// Sensor noise on with this seed.
    #[serde(default)]
    pub noise_seed: Option<u64>,
    /// σ of the current sensor, A (default: the drive table's).
    #[serde(default)]
    pub noise_current: Option<f64>,
    /// σ of the encoders, counts (default: the drive table's).
    #[serde(default)]
    pub noise_position_counts: Option<f64>,
    /// A seeded random draw applied on top of the scales (the resolved perturbation has the
    /// drawn values in the scales and keeps this for the record).
    #[serde(default)]
    pub random: Option<Spreads>,
}

impl Default for Perturbation {
    fn default() -> Self {
        Perturbation {
            payload: [0.0; 2],
            mass_scale: ONES,
            com_scale: ONES,
            inertia_scale: ONES,
            coulomb_scale: ONES,
            viscous_scale: ONES,
            kt_scale: ONES,
            rotor_inertia_scale: ONES,
            resistance_scale: ONES,
            drive_delay: 0,
            noise_seed: None,
            noise_current: None,
            noise_position_counts: None,
            random: None,
        }
    }
}

impl Perturbation {
    /// Reads, checks and resolves (draws) a perturbation file.
    pub fn load(path: &Path) -> anyhow::Result<Perturbation> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading perturbation file {}", path.display()))?;
        Perturbation::from_toml(&text)
            .with_context(|| format!("perturbation file {}", path.display()))
    }

    /// Parses, checks and resolves a perturbation from TOML text.
    pub fn from_toml(text: &str) -> anyhow::Result<Perturbation> {
        let p: Perturbation = toml::from_str(text).context("parsing the perturbation")?;
        p.check()?;
        let p = p.resolved();
        p.check()?;
        Ok(p)
    }

    /// Reads and checks a resolved perturbation from the JSON of its fields (an evaluation
    /// request's plant): its scales are final, and a `random` draw in it is only the record
    /// of how they were drawn, not drawn again.
    pub fn from_json(value: serde_json::Value) -> anyhow::Result<Perturbation> {
        let p: Perturbation = serde_json::from_value(value).context("reading the plant")?;
        p.check()?;
        Ok(p)
    }

    /// A seeded draw with `spreads` around the description, and no other perturbation (no
    /// sensor noise, no drive delay).
    pub fn draw(spreads: Spreads) -> anyhow::Result<Perturbation> {
        let p = Perturbation {
            random: Some(spreads),
            ..Perturbation::default()
        };
        p.check()?;
        let p = p.resolved();
        p.check()?;
        Ok(p)
    }

    /// Whether this is no perturbation at all.
    pub fn is_identity(&self) -> bool {
        *self == Perturbation::default()
    }

    fn check(&self) -> anyhow::Result<()> {
        let scales = [
            ("mass_scale", &self.mass_scale),
            ("com_scale", &self.com_scale),
            ("inertia_scale", &self.inertia_scale),
            ("coulomb_scale", &self.coulomb_scale),
            ("viscous_scale", &self.viscous_scale),
            ("kt_scale", &self.kt_scale),
            ("rotor_inertia_scale", &self.rotor_inertia_scale),
            ("resistance_scale", &self.resistance_scale),
        ];
        for (name, v) in scales {
            ensure!(
                v.iter().all(|x| x.is_finite() && *x >= 0.0),
                "{name} must be finite and ≥ 0, got {v:?}"
            );
        }
        for (name, v) in [
            ("kt_scale", &self.kt_scale),
            ("rotor_inertia_scale", &self.rotor_inertia_scale),
            ("resistance_scale", &self.resistance_scale),
        ] {
            ensure!(v.iter().all(|x| *x > 0.0), "{name} must be > 0, got {v:?}");
        }
        octotwin_core::msg::check_payload(&self.payload).map_err(anyhow::Error::msg)?;
        ensure!(
            self.drive_delay <= MAX_DRIVE_DELAY,
            "drive_delay must be at most {MAX_DRIVE_DELAY} periods"
        );
        for (name, v) in [
            ("noise_current", self.noise_current),
            ("noise_position_counts", self.noise_position_counts),
        ] {
            ensure!(
                v.is_none_or(|x| x.is_finite() && x >= 0.0),
                "{name} must be finite and ≥ 0"
            );
        }
        if let Some(r) = &self.random {
            let spreads = [
                r.mass,
                r.com,
                r.inertia,
                r.coulomb,
                r.viscous,
                r.kt,
                r.rotor_inertia,
                r.resistance,
            ];
            ensure!(
                spreads
                    .iter()
                    .all(|s| s.is_finite() && (0.0..1.0).contains(s)),
                "random spreads must lie in [0, 1)"
            );
            ensure!(
                r.payload.is_finite() && r.payload >= 0.0,
                "random payload must be finite and ≥ 0 kg"
            );
        }
        Ok(())
    }

    /// The scales with the random draw multiplied in (the draw is kept for the record).
    fn resolved(mut self) -> Perturbation {
        let Some(r) = self.random.clone() else {
            return self;
        };
        let mut rng = ChaCha8Rng::seed_from_u64(r.seed);
        let mut draw = |v: &mut JointVec, spread: f64| {
            if spread > 0.0 {
                // The spread lies in (0, 1): the range is never empty.
                if let Ok(u) = Uniform::new_inclusive(1.0 - spread, 1.0 + spread) {
                    for x in v.iter_mut() {
                        *x *= u.sample(&mut rng);
                    }
                }
            }
        };
        draw(&mut self.mass_scale, r.mass);
        draw(&mut self.com_scale, r.com);
        draw(&mut self.inertia_scale, r.inertia);
        draw(&mut self.coulomb_scale, r.coulomb);
        draw(&mut self.viscous_scale, r.viscous);
        draw(&mut self.kt_scale, r.kt);
        draw(&mut self.rotor_inertia_scale, r.rotor_inertia);
        draw(&mut self.resistance_scale, r.resistance);
        if r.payload > 0.0
            && let Ok(u) = Uniform::new_inclusive(0.0, r.payload)
        {
            for m in self.payload.iter_mut() {
                *m += u.sample(&mut rng);
            }
        }
        self
    }

    /// The true robot: `nominal` with the scales applied (payload, delay and noise seed are
    /// applied by the simulation).
    pub fn apply(&self, nominal: &Robot) -> Robot {
        let mut robot = nominal.clone();
        for arm in Arm::BOTH {
            for k in 0..ARM_JOINTS {
                let j = arm.offset() + k;
                let link = &mut robot.arms[arm.index()].links[k];
                link.mass *= self.mass_scale[j];
                link.com *= self.com_scale[j];
                link.inertia *= self.inertia_scale[j];
            }
        }
        for (j, d) in robot.drives.iter_mut().enumerate() {
            d.coulomb *= self.coulomb_scale[j];
            d.viscous *= self.viscous_scale[j];
            d.kt *= self.kt_scale[j];
            d.rotor_inertia *= self.rotor_inertia_scale[j];
            d.resistance *= self.resistance_scale[j];
        }
        if let Some(sigma) = self.noise_current {
            robot.electronics.noise_current = sigma;
        }
        if let Some(sigma) = self.noise_position_counts {
            robot.electronics.noise_position_counts = sigma;
        }
        robot
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_no_perturbation() {
        let p = Perturbation::from_toml("").unwrap();
        assert!(p.is_identity());
        assert_eq!(p.apply(&Robot::reference()), Robot::reference());
    }

    #[test]
    fn scales_apply_to_the_right_joint() {
        let p = Perturbation::from_toml(
            "mass_scale = [1, 1, 1.1, 1, 1, 1, 1, 1]\ncoulomb_scale = [1,1,1,1,1,1,1,1.5]\n\
             kt_scale = [0.95,1,1,1,1,1,1,1]\npayload = [0.4, 0]\ndrive_delay = 1",
        )
        .unwrap();
        let nominal = Robot::reference();
        let r = p.apply(&nominal);
        assert!((r.arms[0].links[2].mass - 1.1 * nominal.arms[0].links[2].mass).abs() < 1e-12);
        assert_eq!(r.arms[1].links[2].mass, nominal.arms[1].links[2].mass);
        assert!((r.drives[7].coulomb - 1.5 * nominal.drives[7].coulomb).abs() < 1e-12);
        assert!((r.drives[0].kt - 0.95 * nominal.drives[0].kt).abs() < 1e-12);
        assert_eq!(p.payload, [0.4, 0.0]);
    }

    #[test]
    fn random_draws_are_seeded_and_bounded() {
        let text = "[random]\nseed = 5\nmass = 0.1\nviscous = 0.3\npayload = 0.5";
        let a = Perturbation::from_toml(text).unwrap();
        let b = Perturbation::from_toml(text).unwrap();
        assert_eq!(a, b);
        assert!(a.mass_scale.iter().all(|s| (0.9..=1.1).contains(s)));
        assert!(a.mass_scale.iter().any(|s| *s != 1.0));
        assert!(a.viscous_scale.iter().all(|s| (0.7..=1.3).contains(s)));
        assert_eq!(a.coulomb_scale, ONES);
        assert!(a.payload.iter().all(|m| (0.0..=0.5).contains(m)));
        let c = Perturbation::from_toml(&text.replace("seed = 5", "seed = 6")).unwrap();
        assert_ne!(a, c);
    }

    #[test]
    fn bad_files_are_refused() {
        for bad in [
            "mass_scale = [1, 1]",
            "kt_scale = [0, 1, 1, 1, 1, 1, 1, 1]",
            "payload = [-1, 0]",
            "drive_delay = 1000",
            "noise_current = -0.1",
            "unknown = 1",
            "[random]\nmass = 1.5",
            "mass_scale = \"big\"",
        ] {
            assert!(Perturbation::from_toml(bad).is_err(), "{bad}");
        }
    }
}

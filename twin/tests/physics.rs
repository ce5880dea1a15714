//! Invariants of the plant model: checks that would fail for a wrong model, each computed
//! independently of the formula under test (CRBA against RNEA, gravity against hand
//! arithmetic, payload against the Jacobian, energy against the integrator).

use nalgebra::{SMatrix, Vector3};
use octotwin_core::dynamics::{GRAVITY, RobotModel};
use octotwin_core::kinematics::arm_q;
use octotwin_core::{ARM_JOINTS, Arm, JOINTS, JointVec, Robot};
use octotwin_twin::plant::{DriveInput, Plant, PlantConfig, PlantState};
use proptest::prelude::*;

const PI_2: f64 = std::f64::consts::FRAC_PI_2;

fn joint_vec(max: f64) -> impl Strategy<Value = JointVec> {
    prop::array::uniform8(-max..max)
}

fn assert_close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    for (j, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= tol, "{what}[{j}]: {g} vs {w} (tol {tol})");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn mass_matrix_is_spd_and_block_diagonal(q in joint_vec(3.0), m in 0.0..5.0f64) {
        let model = RobotModel::new(&Robot::reference());
        let t = model.terms(&q, &[0.0; JOINTS], &[0.0; JOINTS], [m, 0.0]);
        let mm = t.mass_matrix;
        prop_assert!((mm - mm.transpose()).abs().max() < 1e-12);
        for r in 0..ARM_JOINTS {
            for c in ARM_JOINTS..JOINTS {
                prop_assert_eq!(mm[(r, c)], 0.0);
                prop_assert_eq!(mm[(c, r)], 0.0);
            }
        }
        let eig = mm.symmetric_eigenvalues();
        // The smallest eigenvalue is at least the smallest reflected rotor inertia, N²·Jm.
        prop_assert!(eig.min() > 0.08, "eigenvalues {eig}");
    }

    #[test]
    fn inverse_dynamics_equals_mass_matrix_times_qdd_plus_bias(
        q in joint_vec(3.0), qd in joint_vec(2.0), qdd in joint_vec(5.0), m in 0.0..5.0f64,
    ) {
        // RNEA at (q, q̇, q̈) against CRBA's M·q̈ plus RNEA's bias at q̈ = 0: two algorithms.
        let model = RobotModel::new(&Robot::reference());
        let full = model.terms(&q, &qd, &qdd, [m, 2.0 * m]).inverse_dynamics;
        let bias = model.terms(&q, &qd, &[0.0; JOINTS], [m, 2.0 * m]);
        let mqdd = bias.mass_matrix * SMatrix::<f64, JOINTS, 1>::from(qdd);
        for j in 0..JOINTS {
            prop_assert!((full[j] - (mqdd[j] + bias.inverse_dynamics[j])).abs() < 1e-9);
        }
    }

    #[test]
    fn forward_dynamics_inverts_inverse_dynamics(
        q in joint_vec(3.0), qd in joint_vec(2.0), qdd in joint_vec(5.0),
    ) {
        let model = RobotModel::new(&Robot::reference());
        let tau = model.terms(&q, &qd, &qdd, [0.7, 0.0]).inverse_dynamics;
        let back = model.forward_dynamics(&q, &qd, &tau, [0.7, 0.0]).unwrap();
        for j in 0..JOINTS {
            prop_assert!((back[j] - qdd[j]).abs() < 1e-9, "joint {}: {} vs {}", j, back[j], qdd[j]);
        }
    }

    #[test]
    fn payload_adds_jacobian_transpose_times_weight(q in joint_vec(3.0), m in 0.1..10.0f64) {
        let robot = Robot::reference();
        let model = RobotModel::new(&robot);
        let zero = [0.0; JOINTS];
        let without = model.terms(&q, &zero, &zero, [0.0; 2]).gravity;
        let with = model.terms(&q, &zero, &zero, [m, m]).gravity;
        for arm in Arm::BOTH {
            let chain = robot.arm(arm);
            let jac = chain.jacobian(&chain.pose(&arm_q(&q, arm)));
            // Holding torque for the weight m·g (along −z) at the TCP: Jᵥᵀ·(0, 0, m·g).
            let jt_w = jac.fixed_view::<3, 4>(0, 0).transpose() * Vector3::new(0.0, 0.0, m * GRAVITY);
            for k in 0..ARM_JOINTS {
                let j = arm.offset() + k;
                prop_assert!((with[j] - without[j] - jt_w[k]).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn static_gravity_torques_match_hand_calculation() {
    let model = RobotModel::new(&Robot::reference());
    let (m2, m3, m4) = (9.952, 4.2, 1.8);
    let g = GRAVITY;
    let zero = [0.0; JOINTS];
    let gravity = |q: JointVec| model.terms(&q, &zero, &zero, [0.0; 2]).gravity;
    // Stretched (q = 0): links horizontal along +x. A weight at distance x along +x pulls
    // the arm towards −z, which is a positive rotation about +y: holding torque −g·Σm·x.
    let shoulder = -g * (m2 * 0.255 + m3 * (0.51 + 0.18) + m4 * (0.51 + 0.36 + 0.005));
    let elbow = -g * (m3 * 0.18 + m4 * (0.36 + 0.005));
    let wrist = -g * m4 * 0.005;
    let want = [0.0, shoulder, elbow, wrist];
    let got = gravity([0.0; JOINTS]);
    assert_close(&got[..4], &want, 1e-9, "stretched left");
    assert_close(&got[4..], &want, 1e-9, "stretched right");
    // Folded down: elbow at +90°, forearm hangs straight down below the elbow.
    let got = gravity([0.0, 0.0, PI_2, 0.0, 0.0, 0.0, PI_2, 0.0]);
    let want = [0.0, -g * (m2 * 0.255 + (m3 + m4) * 0.51), 0.0, 0.0];
    assert_close(&got[..4], &want, 1e-9, "folded down");
    // Folded up: upper arm vertical (−90°), forearm horizontal again (+90° at the elbow).
    let got = gravity([0.3, -PI_2, PI_2, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let forearm = -g * (m3 * 0.18 + m4 * (0.36 + 0.005));
    let want = [0.0, forearm, forearm, -g * m4 * 0.005];
    assert_close(&got[..4], &want, 1e-9, "folded up");
}

fn free_plant(substep: f64) -> Plant {
    let config = PlantConfig {
        substep,
        friction: false,
        brakes: false,
    };
    let mut plant = Plant::new(&Robot::reference(), config);
    plant.payload = [0.5, 0.0];
    plant.state = PlantState::at_rest([0.4, -0.6, 0.9, 0.5, -0.3, 0.2, -0.8, 1.0]);
    plant
}

/// Largest deviation of the total energy from its start over 2 s of free swing, and the
/// peak kinetic energy reached (for scale).
fn energy_drift(substep: f64) -> (f64, f64) {
    let mut plant = free_plant(substep);
    let e0 = plant.energy();
    let (mut drift, mut kinetic): (f64, f64) = (0.0, 0.0);
    for _ in 0..(2.0 / substep).round() as usize {
        plant.substep(&DriveInput::OFF);
        let e = plant.energy();
        let potential = plant
            .model()
            .energy(&plant.state.q, &[0.0; JOINTS], plant.payload);
        drift = drift.max((e - e0).abs());
        kinetic = kinetic.max(e - potential);
    }
    (drift, kinetic)
}

#[test]
fn free_swing_conserves_energy_to_integrator_accuracy() {
    // Friction off, drives off, no brakes: the arms swing freely under gravity.
    // Semi-implicit Euler is first order, so the energy error is O(h): at h = 0.1 ms over 2 s
    // of swing it must stay below 0.1 % of the peak kinetic energy (measured: 0.039 J of
    // 162 J, 0.024 %), and halving h must roughly halve it (measured: 0.0195 J); a model
    // error, e.g. a wrong Coriolis term, would not shrink with h.
    let (drift, kinetic) = energy_drift(1e-4);
    let (drift_half, _) = energy_drift(5e-5);
    // The figures of docs/tests.md: `cargo test -p octotwin-twin --test physics -- --nocapture`.
    eprintln!(
        "energy drift {drift:.4} J (h = 0.1 ms), {drift_half:.4} J (h = 0.05 ms), peak kinetic {kinetic:.1} J"
    );
    assert!(
        kinetic > 10.0,
        "the arms did swing: peak kinetic {kinetic} J"
    );
    assert!(
        drift < 1e-3 * kinetic,
        "drift {drift} J vs kinetic {kinetic} J"
    );
    assert!(
        drift_half < 0.7 * drift,
        "drift {drift} → {drift_half} J when halving h"
    );
}

proptest! {
    #[test]
    fn recursive_algorithms_agree_with_the_closed_static_formulas(
        q in joint_vec(3.0), m in 0.0..5.0f64,
    ) {
        // The controller's gravity feed-forward and nominal inertias (octotwin_core::statics) are
        // closed sums over bodies; RNEA's gravity and CRBA's diagonal must equal them.
        let robot = Robot::reference();
        let model = RobotModel::new(&robot);
        let zero = [0.0; JOINTS];
        let t = model.terms(&q, &zero, &zero, [m, m]);
        for arm in Arm::BOTH {
            let chain = robot.arm(arm);
            let pose = chain.pose(&arm_q(&q, arm));
            let g = chain.gravity_torques(&pose, m);
            let inertia = chain.locked_joint_inertia(&pose, m);
            for k in 0..ARM_JOINTS {
                let j = arm.offset() + k;
                let rotor = robot.drives[j].reflected_inertia();
                prop_assert!((t.gravity[j] - g[k]).abs() < 1e-9);
                prop_assert!((t.mass_matrix[(j, j)] - rotor - inertia[k]).abs() < 1e-9);
            }
        }
    }
}

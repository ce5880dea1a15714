//! The parameter-linear regressor of the shared library against the twin's own Newton–Euler
//! inverse dynamics: Y(q, q̇, q̈)·θ equals the RNEA torques at random states, for the
//! reference robot with payloads and for a perturbed one.

use octotwin_core::dynamics::RobotModel;
use octotwin_core::regressor::{
    ARM_PARAMS, arm_regressor, coulomb_col, standard_parameters, viscous_col,
};
use octotwin_core::{ARM_JOINTS, Arm, JOINTS, Robot};
use octotwin_twin::perturb::Perturbation;

fn check(robot: &Robot, payload: [f64; 2], seed: u64) -> f64 {
    let model = RobotModel::new(robot);
    let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let q: [f64; JOINTS] = std::array::from_fn(|_| 3.0 * next());
        let qd: [f64; JOINTS] = std::array::from_fn(|_| 2.0 * next());
        let qdd: [f64; JOINTS] = std::array::from_fn(|_| 5.0 * next());
        let want = model.terms(&q, &qd, &qdd, payload).inverse_dynamics;
        for arm in Arm::BOTH {
            let o = arm.offset();
            let part =
                |v: &[f64; JOINTS]| -> [f64; ARM_JOINTS] { std::array::from_fn(|k| v[o + k]) };
            let mut theta = standard_parameters(robot, arm, payload[arm.index()]);
            // The twin's inverse dynamics has no friction (the plant adds it separately).
            for k in 0..ARM_JOINTS {
                theta[viscous_col(k)] = 0.0;
                theta[coulomb_col(k)] = 0.0;
            }
            let y = arm_regressor(robot.arm(arm), &part(&q), &part(&qd), &part(&qdd));
            for k in 0..ARM_JOINTS {
                let got: f64 = (0..ARM_PARAMS).map(|c| y[k][c] * theta[c]).sum();
                worst = worst.max((got - want[o + k]).abs());
            }
        }
    }
    worst
}

#[test]
fn regressor_times_parameters_is_the_twins_inverse_dynamics() {
    let reference = Robot::reference();
    let err = check(&reference, [0.0, 0.0], 1);
    assert!(err < 1e-9, "reference: {err:e} N·m");
    let err = check(&reference, [0.7, 0.25], 2);
    assert!(err < 1e-9, "with payload: {err:e} N·m");
    let p = Perturbation::from_toml(
        "[random]\nseed = 9\nmass = 0.3\ncom = 0.3\ninertia = 0.3\nrotor_inertia = 0.3",
    )
    .unwrap();
    let err = check(&p.apply(&reference), [0.4, 0.0], 3);
    assert!(err < 1e-9, "perturbed: {err:e} N·m");
    println!("largest |Y·θ − RNEA| over 600 random states: {err:e} N·m");
}

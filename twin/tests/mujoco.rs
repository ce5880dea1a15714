//! The twin's rigid-body model against MuJoCo's model of the same robot (its URDF plus the
//! drive table's rotor inertias, built by `twin/mujoco/octotwin_mujoco.py`): mass matrix
//! (`mj_fullM`) and bias forces C·q̇ + G (`qfrc_bias`) at random states and payloads. Says
//! SKIPPED when python3 cannot import mujoco (`.ci/run` installs it).

use std::path::Path;

use octotwin_core::dynamics::RobotModel;
use octotwin_core::{JOINTS, Robot};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, Uniform};
use serde::Deserialize;

/// Agreement asked (the goal of the dynamics: 1e-12), relative to the largest entry of the compared quantity (M: ~5 kg·m²,
/// bias: ~70 N·m), far below anything a modelling difference would give (a missing rotor
/// inertia alone is 0.08 kg·m²), above the rounding of two ways of summing.
const RELATIVE: f64 = 1e-12;

#[derive(Deserialize)]
struct Answer {
    mass_matrix: Vec<Vec<f64>>,
    bias: Vec<f64>,
}

#[test]
fn mass_matrix_and_bias_forces_agree_with_mujoco() {
    let robot_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../robot");
    let robot = Robot::load(&robot_dir).unwrap();
    let model = RobotModel::new(&robot);
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let unit = Uniform::new(-1.0, 1.0).unwrap();
    let states: Vec<_> = (0..200)
        .map(|k| {
            let q: [f64; JOINTS] = std::array::from_fn(|_| 3.0 * unit.sample(&mut rng));
            let qd: [f64; JOINTS] = std::array::from_fn(|_| 2.5 * unit.sample(&mut rng));
            // A few payloads (the script compiles one model per payload).
            let payload = [[0.0, 0.0], [2.5, 0.0], [0.7, 6.0]][k % 3];
            (q, qd, payload)
        })
        .collect();
    let input: String = states
        .iter()
        .map(|(q, qd, payload)| {
            format!(
                "{}\n",
                serde_json::json!({"q": q, "qd": qd, "payload": payload})
            )
        })
        .collect();
    let out = match octotwin_twin::mujoco::run("agree", &robot_dir, &input) {
        Ok(out) => out,
        Err(why) => {
            eprintln!("SKIPPED: {why}");
            return;
        }
    };
    let answers: Vec<Answer> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(answers.len(), states.len());
    let (mut worst_m, mut worst_b): (f64, f64) = (0.0, 0.0);
    for ((q, qd, payload), answer) in states.iter().zip(&answers) {
        let ours = model.terms(q, qd, &[0.0; JOINTS], *payload);
        let m_scale = ours.mass_matrix.abs().max();
        let b_scale = ours
            .inverse_dynamics
            .iter()
            .fold(1.0f64, |a, b| a.max(b.abs()));
        for r in 0..JOINTS {
            for c in 0..JOINTS {
                let d = (ours.mass_matrix[(r, c)] - answer.mass_matrix[r][c]).abs() / m_scale;
                assert!(
                    d <= RELATIVE,
                    "M[{r},{c}] at q = {q:?}, payload {payload:?}: {} vs MuJoCo {}",
                    ours.mass_matrix[(r, c)],
                    answer.mass_matrix[r][c]
                );
                worst_m = worst_m.max(d);
            }
            let d = (ours.inverse_dynamics[r] - answer.bias[r]).abs() / b_scale;
            assert!(
                d <= RELATIVE,
                "bias[{r}] at q = {q:?}, q̇ = {qd:?}: {} vs MuJoCo {}",
                ours.inverse_dynamics[r],
                answer.bias[r]
            );
            worst_b = worst_b.max(d);
        }
    }
    // The figures of docs/tests.md: `cargo test -p octotwin-twin --test mujoco -- --nocapture`.
    eprintln!("worst relative difference: mass matrix {worst_m:.1e}, bias {worst_b:.1e}");
}

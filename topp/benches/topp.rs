//! Cost of one bound: an 8-joint path on 250 to 2000 grid points (linear in the grid).
//!
//! `cargo bench --workspace --bench topp` on the 2-core development machine, otherwise idle,
//! medians: 250 points 0.63 ms, 500 1.09 ms, 1000 2.19 ms, 2000 5.80 ms (default limits:
//! voltage on, up to two refinement passes).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use octotwin_core::Robot;
use octotwin_core::dynamics::RobotModel;
use octotwin_core::robot::{JOINTS, JointVec};
use octotwin_topp::{Limits, Path, parameterize};

/// Every joint moves along q_j(s) = c_j + A_j·sin(ω_j·s + φ_j), s ∈ [0, 1].
fn path(points: usize) -> Path {
    let c: JointVec = std::array::from_fn(|j| 0.1 * (j as f64 - 3.5));
    let amp: JointVec = std::array::from_fn(|j| 0.4 + 0.05 * j as f64);
    let w: JointVec = std::array::from_fn(|j| 2.0 + 0.7 * j as f64);
    let phi: JointVec = std::array::from_fn(|j| 0.3 * j as f64);
    let s: Vec<f64> = (0..points)
        .map(|k| k as f64 / (points - 1) as f64)
        .collect();
    let q = s
        .iter()
        .map(|&s| std::array::from_fn(|j| c[j] + amp[j] * (w[j] * s + phi[j]).sin()));
    let dq = s
        .iter()
        .map(|&s| std::array::from_fn(|j| amp[j] * w[j] * (w[j] * s + phi[j]).cos()));
    let ddq = s.iter().map(|&s| {
        std::array::from_fn::<f64, JOINTS, _>(|j| -amp[j] * w[j] * w[j] * (w[j] * s + phi[j]).sin())
    });
    Path::from_samples(s.clone(), q.collect(), dq.collect(), ddq.collect())
        .expect("the benchmark path is valid")
}

fn bench(c: &mut Criterion) {
    let robot = Robot::reference();
    let model = RobotModel::new(&robot);
    let limits = Limits::default();
    let mut group = c.benchmark_group("topp_8_joint_path");
    for points in [250, 500, 1000, 2000] {
        let p = path(points);
        group.bench_with_input(BenchmarkId::from_parameter(points), &p, |b, p| {
            b.iter(|| parameterize(&robot, &model, [0.0; 2], p, &limits).expect("feasible"))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

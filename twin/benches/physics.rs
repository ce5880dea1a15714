//! Physics speed: forward dynamics alone, one plant substep, one control period.
//! `cargo bench -p octotwin-twin --bench physics`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use octotwin_core::dynamics::RobotModel;
use octotwin_core::{JOINTS, Robot};
use octotwin_twin::plant::{DriveInput, Plant, PlantConfig, PlantState};

const Q: [f64; JOINTS] = [0.3, -0.5, 0.8, 0.2, -0.4, 0.6, -0.9, -0.3];

fn physics(c: &mut Criterion) {
    let robot = Robot::reference();
    let model = RobotModel::new(&robot);
    let qd = [0.4; JOINTS];
    let tau = [5.0; JOINTS];
    c.bench_function("forward dynamics (both arms)", |b| {
        b.iter(|| {
            model.forward_dynamics(black_box(&Q), black_box(&qd), black_box(&tau), [1.0, 0.0])
        })
    });
    let mut plant = Plant::new(&robot, PlantConfig::default());
    plant.state = PlantState::at_rest(Q);
    let input = DriveInput {
        current: [0.5; JOINTS],
        enabled: true,
    };
    c.bench_function("plant substep (drives + dynamics + friction)", |b| {
        b.iter(|| plant.substep(black_box(&input)))
    });
    let mut plant = Plant::new(&robot, PlantConfig::default());
    plant.state = PlantState::at_rest(Q);
    c.bench_function("control period (10 substeps)", |b| {
        b.iter(|| {
            // Stay near the start pose so every iteration does comparable work.
            plant.state = PlantState::at_rest(Q);
            plant.advance(black_box(&input), 10)
        })
    });
}

criterion_group!(benches, physics);
criterion_main!(benches);

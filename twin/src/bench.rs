//! `octotwin-twin bench`: the time of the plant's physics (forward dynamics, one substep,
//! one control period), of the shadow's step and its detection latency, and MuJoCo's step of
//! the same robot beside them.

use octotwin_core::JOINTS;
use octotwin_core::dynamics::RobotModel;
use octotwin_core::robot::Robot;

use crate::plant::{DriveInput, Plant, PlantConfig, PlantState};

/// Median time of forward dynamics, one substep and one control period (10 substeps), ns
/// (printed as JSON by `octotwin-twin bench`): 50 batches, each timed over many calls; then
/// MuJoCo's step of the same robot (the one in `dir`, else `robot` is the reference) where
/// python3 has the `mujoco` package. For `octotwin bench`; criterion's
/// `cargo bench -p octotwin-twin` gives the same figures with confidence intervals.
pub fn time_physics(
    robot: &Robot,
    dir: Option<&std::path::Path>,
) -> octotwin_core::bench::PhysicsBench {
    use std::hint::black_box;
    use std::time::Instant;
    let q = [0.3, -0.5, 0.8, 0.2, -0.4, 0.6, -0.9, -0.3];
    let median = |mut f: Box<dyn FnMut()>, per_batch: u32| {
        let mut times: Vec<f64> = (0..50)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..per_batch {
                    f();
                }
                t.elapsed().as_secs_f64() * 1e9 / f64::from(per_batch)
            })
            .collect();
        times.sort_by(f64::total_cmp);
        times[times.len() / 2]
    };
    let model = RobotModel::new(robot);
    let fd = median(
        Box::new(move || {
            black_box(model.forward_dynamics(
                black_box(&q),
                &[0.4; JOINTS],
                &[5.0; JOINTS],
                [1.0, 0.0],
            ));
        }),
        2000,
    );
    let input = DriveInput {
        current: [0.5; JOINTS],
        enabled: true,
    };
    let mut plant = Plant::new(robot, PlantConfig::default());
    plant.state = PlantState::at_rest(q);
    let substep = median(Box::new(move || plant.substep(black_box(&input))), 2000);
    let mut plant = Plant::new(robot, PlantConfig::default());
    let period = median(
        Box::new(move || {
            plant.state = PlantState::at_rest(q);
            plant.advance(black_box(&input), 10);
        }),
        200,
    );
    let shadow = median(crate::shadow::exercise::shadow_step(robot, q), 200);
    octotwin_core::bench::PhysicsBench {
        forward_dynamics_ns: fd,
        substep_ns: substep,
        period_ns: period,
        shadow_step_ns: shadow,
        shadow_detection: crate::shadow::exercise::detection_latency(robot),
        mujoco: crate::mujoco::bench(dir),
    }
}

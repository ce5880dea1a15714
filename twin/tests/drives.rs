//! Drives, friction, brakes, sensors and determinism of the simulated robot.

#![allow(clippy::needless_range_loop)] // joint loops index several 8-vectors at once

use octotwin_core::dynamics::RobotModel;
use octotwin_core::msg::{JointCommand, ResetRequest, StateFlags};
use octotwin_core::{JOINTS, Message, Robot};
use octotwin_twin::plant::{DriveInput, Plant, PlantConfig, PlantState};
use octotwin_twin::sim::{Sim, SimConfig, StopCause};

fn command(step: u64, current: [f64; JOINTS], enable: bool) -> JointCommand {
    JointCommand {
        schema: JointCommand::VERSION,
        step,
        current,
        enable,
    }
}

fn stretched_plant() -> Plant {
    let mut plant = Plant::new(&Robot::reference(), PlantConfig::default());
    plant.state = PlantState::at_rest([0.0; JOINTS]);
    plant
}

#[test]
fn engaged_brakes_hold_the_stretched_arms_against_gravity() {
    let mut plant = stretched_plant();
    plant.payload = [2.0, 2.0];
    plant.advance(&DriveInput::OFF, 10_000); // 1 s
    for j in 0..JOINTS {
        assert_eq!(plant.state.q[j], 0.0, "joint {j} moved under the brakes");
        assert_eq!(plant.state.qd[j], 0.0);
    }
    // Without brakes the same arms fall.
    let mut free = Plant::new(
        &Robot::reference(),
        PlantConfig {
            brakes: false,
            ..PlantConfig::default()
        },
    );
    free.advance(&DriveInput::OFF, 1000);
    assert!(
        free.state.q[1] > 0.05,
        "shoulder fell to {}",
        free.state.q[1]
    );
}

#[test]
fn coulomb_friction_sticks_without_chatter() {
    // Waist (vertical axis, no gravity load): a torque below the Coulomb level leaves the
    // joint exactly at rest; one above it starts it turning.
    let robot = Robot::reference();
    let mut plant = stretched_plant();
    let waist = &robot.drives[0];
    let mut input = DriveInput {
        current: [0.0; JOINTS],
        enabled: true,
    };
    // Hold the other joints with their gravity current so only the waist is in question.
    let model = RobotModel::new(&robot);
    let g = model
        .terms(&[0.0; JOINTS], &[0.0; JOINTS], &[0.0; JOINTS], [0.0; 2])
        .gravity;
    for j in 0..JOINTS {
        input.current[j] = g[j] / robot.drives[j].torque_per_amp();
    }
    input.current[0] = 0.8 * waist.coulomb / waist.torque_per_amp();
    plant.advance(&input, 5000);
    assert_eq!(
        plant.state.qd[0], 0.0,
        "waist slipped below the Coulomb level"
    );
    assert_eq!(plant.state.q[0], 0.0);
    input.current[0] = 3.0 * waist.coulomb / waist.torque_per_amp();
    plant.advance(&input, 5000);
    assert!(
        plant.state.qd[0] > 0.01,
        "waist did not break away: {}",
        plant.state.qd[0]
    );
}

#[test]
fn current_loop_tracks_and_clips_to_the_limit() {
    let robot = Robot::reference();
    let mut plant = stretched_plant();
    let mut input = DriveInput {
        current: [0.0; JOINTS],
        enabled: true,
    };
    input.current[0] = 2.0; // waist
    input.current[4] = 50.0; // right waist, far beyond its 6 A limit
    plant.advance(&input, 20); // 2 ms
    assert!(
        (plant.state.current[0] - 2.0).abs() < 0.02,
        "{}",
        plant.state.current[0]
    );
    let limit = robot.drives[4].current_limit;
    assert!(
        plant.state.current[4] <= limit * 1.001,
        "{}",
        plant.state.current[4]
    );
    // Within 2 %: the PI loop lags the back-EMF ramp of the accelerating waist a little.
    assert!(
        (plant.state.current[4] - limit).abs() < 0.02 * limit,
        "{}",
        plant.state.current[4]
    );
    assert!((plant.joint_torque()[0] - 2.0 * robot.drives[0].torque_per_amp()).abs() < 1.0);
}

fn run_sim(seed: Option<u64>) -> Vec<Vec<u8>> {
    use octotwin_core::Message;
    let config = SimConfig {
        noise_seed: seed,
        ..SimConfig::default()
    };
    let mut sim = Sim::new(&Robot::reference(), &config).unwrap();
    (0..300)
        .map(|k| {
            let current = std::array::from_fn(|j| ((k + j) as f64 * 0.01).sin());
            sim.command(&command(sim.step(), current, true));
            sim.advance();
            sim.state().encode()
        })
        .collect()
}

#[test]
fn same_commands_and_seed_give_identical_bytes() {
    assert_eq!(run_sim(None), run_sim(None));
    assert_eq!(run_sim(Some(7)), run_sim(Some(7)));
    assert_ne!(run_sim(Some(7)), run_sim(Some(8)));
    assert_ne!(run_sim(None), run_sim(Some(7)));
}

#[test]
fn encoder_quantises_to_whole_counts() {
    let robot = Robot::reference();
    let config = SimConfig {
        initial_q: [0.1234567; JOINTS],
        ..SimConfig::default()
    };
    let mut sim = Sim::new(&robot, &config).unwrap();
    let state = sim.state();
    for j in 0..JOINTS {
        let res = robot.drives[j].encoder_resolution(robot.electronics.encoder_counts_per_rev);
        let counts = state.q[j] / res;
        assert!(
            (counts - counts.round()).abs() < 1e-6,
            "joint {j}: {counts} counts"
        );
        assert!((state.q[j] - 0.1234567).abs() <= res / 2.0 + 1e-12);
    }
}

#[test]
fn protective_stop_latches_until_an_explicit_re_enable() {
    let mut sim = Sim::new(&Robot::reference(), &SimConfig::default()).unwrap();
    let hold = [0.5; JOINTS];
    sim.command(&command(0, hold, true));
    assert!(sim.enabled());
    sim.protective_stop(StopCause::Watchdog);
    let flags = sim.state().flags;
    assert!(flags.contains(StateFlags::PROTECTIVE_STOP) && flags.contains(StateFlags::WATCHDOG));
    assert!(flags.contains(StateFlags::BRAKES) && !flags.contains(StateFlags::ENABLED));
    // A restarted controller sending enable = true is ignored…
    sim.command(&command(1, hold, true));
    assert!(!sim.enabled());
    // …until it first sends enable = false, then enable = true.
    sim.command(&command(2, hold, false));
    assert!(!sim.enabled() && sim.stop().is_none());
    sim.command(&command(3, hold, true));
    assert!(sim.enabled());
}

#[test]
fn invalid_reset_changes_nothing() {
    let mut sim = Sim::new(&Robot::reference(), &SimConfig::default()).unwrap();
    let before = sim.state();
    let far = ResetRequest {
        schema: ResetRequest::VERSION,
        q: Some([0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        payload: None,
    };
    assert!(sim.reset(&far).is_err());
    assert_eq!(sim.step(), before.step);
    let ok = ResetRequest {
        schema: ResetRequest::VERSION,
        q: Some([0.1; JOINTS]),
        payload: Some([1.0, 0.0]),
    };
    let reply = sim.reset(&ok).unwrap();
    assert_eq!(reply.step, before.step + 1);
    assert_eq!(sim.plant().payload, [1.0, 0.0]);
}

//! The perturbed plant: the drive delay shifts the response by whole periods, the unknown
//! payload is carried but not reported in the reset reply, the reported torque uses the
//! nominal Kt, and the plant's own parameters are the scaled ones.

use octotwin_core::msg::{JointCommand, ResetRequest};
use octotwin_core::{JOINTS, Message, Robot};
use octotwin_twin::perturb::Perturbation;
use octotwin_twin::sim::{Sim, SimConfig};

fn command(step: u64, current: f64) -> JointCommand {
    JointCommand {
        schema: JointCommand::VERSION,
        step,
        current: [current; JOINTS],
        enable: true,
    }
}

/// Measured currents over `periods` periods of a 0.5 A step from period 3 on.
fn step_response(p: &Perturbation, periods: usize) -> Vec<f64> {
    let mut sim = Sim::perturbed(&Robot::reference(), &SimConfig::default(), p).unwrap();
    (0..periods)
        .map(|k| {
            let i = if k >= 3 { 0.5 } else { 0.0 };
            sim.command(&command(sim.step(), i));
            sim.advance();
            sim.state().current[3]
        })
        .collect()
}

#[test]
fn drive_delay_shifts_the_response_by_whole_periods() {
    let none = step_response(&Perturbation::default(), 12);
    for delay in [1usize, 3] {
        let p = Perturbation::from_toml(&format!("drive_delay = {delay}")).unwrap();
        let delayed = step_response(&p, 12);
        for k in 4 + delay..12 {
            assert!(
                (delayed[k] - none[k - delay]).abs() < 1e-9,
                "delay {delay}, period {k}: {} vs {}",
                delayed[k],
                none[k - delay]
            );
        }
        assert!(delayed[3 + delay - 1].abs() < 1e-9);
    }
}

#[test]
fn unknown_payload_and_parameters_are_the_plants_only() {
    let p = Perturbation::from_toml(
        "payload = [0.4, 0.1]\nkt_scale = [0.9, 1, 1, 1, 1, 1, 1, 1]\n\
         mass_scale = [1, 1.1, 1, 1, 1, 1, 1, 1]",
    )
    .unwrap();
    let nominal = Robot::reference();
    let mut sim = Sim::perturbed(&nominal, &SimConfig::default(), &p).unwrap();
    let reply = sim
        .reset(&ResetRequest {
            schema: ResetRequest::VERSION,
            q: None,
            payload: Some([0.5, 0.0]),
        })
        .unwrap();
    assert_eq!(reply.payload, [0.5, 0.0]);
    assert_eq!(sim.requested_payload(), [0.5, 0.0]);
    assert!((sim.plant().payload[0] - 0.9).abs() < 1e-12);
    assert!((sim.plant().payload[1] - 0.1).abs() < 1e-12);
    let truth = p.apply(&nominal);
    assert!((truth.arms[0].links[1].mass - 1.1 * nominal.arms[0].links[1].mass).abs() < 1e-12);
    // The plant's torque is N·Kt_true·i, the reported one N·Kt_nominal·i.
    for _ in 0..5 {
        sim.command(&command(sim.step(), 1.0));
        sim.advance();
    }
    let state = sim.state();
    let plant_torque = sim.plant().joint_torque()[0];
    let reported = state.torque[0];
    let nominal_gain = nominal.drives[0].torque_per_amp();
    assert!((reported - nominal_gain * state.current[0]).abs() < 1e-9);
    assert!((plant_torque - 0.9 * nominal_gain * sim.plant().state.current[0]).abs() < 1e-9);
}

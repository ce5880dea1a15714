//! A whole cell in one process: the twin's simulation ([`octotwin_twin::sim::Sim`]) and the
//! controller's run ([`Run`], [`JointControllers`]) called directly, one after the other, as
//! a lockstep cell does across processes.
//!
//! The code is the binaries' own: the distributed twin wraps the same `Sim` (reset, command,
//! advance, state) and the distributed controller the same `Run` and controllers, built from
//! the same [`NodeConfig`]. Only the transport is gone, so a plan gives the same record as on
//! a lockstep cell of `octotwin-twin` and `octotwin-controller` (the optimiser's tests check
//! it field for field). The order of the calls is the lockstep cell's, so that even a noisy
//! plant draws its noise in the same sequence: one state when the twin starts, one after each
//! reset and after each period; after a run, drives off for one more period (the cell's
//! drives-off command, answered with a state).
//!
//! For evaluating plans fast (the optimiser's `--embedded`, robust plans on many perturbed
//! plants); a real robot is always run by the distributed cell.

use octotwin::msg::{JointCommand, Plan, RunOutcome, RunRecord, StateFlags};
use octotwin::{JOINTS, Robot, SCHEMA_VERSION};
use octotwin_twin::perturb::Perturbation;
use octotwin_twin::sim::{Sim, SimConfig};

use crate::joint::JointControllers;
use crate::node::{NodeConfig, PROTECTIVE_STOP_REASON, reset_request};
use crate::run::{Run, Step};

/// A twin and a controller in this process.
pub struct EmbeddedCell {
    /// The controller's description of the robot (the plant may differ from it).
    robot: Robot,
    config: NodeConfig,
    controllers: JointControllers,
    sim: Sim,
}

impl EmbeddedCell {
    /// A cell of the simulation `sim` and a controller with `config` that knows `robot`.
    pub fn new(robot: &Robot, mut sim: Sim, config: NodeConfig) -> EmbeddedCell {
        sim.state(); // the state a starting twin publishes
        EmbeddedCell {
            controllers: config.controllers(robot),
            robot: robot.clone(),
            config,
            sim,
        }
    }

    /// The cell that `octotwin-twin [--perturb FILE]` and `octotwin-controller` make with
    /// their defaults, the plant perturbed by `perturbation`.
    pub fn with_defaults(robot: &Robot, perturbation: &Perturbation) -> anyhow::Result<Self> {
        let sim = Sim::perturbed(robot, &SimConfig::default(), perturbation)?;
        Ok(EmbeddedCell::new(robot, sim, NodeConfig::default()))
    }

    /// How the simulated plant differs from the controller's description.
    pub fn perturbation(&self) -> &Perturbation {
        self.sim.perturbation()
    }

    /// Runs `plan` from rest at its first via point to its record, as the distributed cell
    /// does (the record names no samples file: nothing is written). A plan outside the
    /// robot's limits, or a reset the simulation refuses, is an error and runs nothing.
    pub fn run(&mut self, plan: &Plan) -> Result<RunRecord, String> {
        plan.check_limits(&self.robot)?;
        self.controllers.reset();
        let reply = self.sim.reset(&reset_request(plan))?;
        let mut run = Run::new(
            plan.clone(),
            &self.robot,
            self.config.run.clone(),
            reply.step,
        );
        let (outcome, reason) = loop {
            let state = self.sim.state();
            if state.flags.contains(StateFlags::PROTECTIVE_STOP) && state.step > run.start_step {
                break (
                    RunOutcome::Aborted,
                    Some(PROTECTIVE_STOP_REASON.to_string()),
                );
            }
            match run.step(&state, &mut self.controllers) {
                Step::Command(out, _) => self.apply(state.step, out.current, true),
                Step::Done(outcome) => {
                    self.apply(state.step, [0.0; JOINTS], false);
                    break (outcome, None);
                }
            }
        };
        if outcome == RunOutcome::Aborted {
            self.apply(self.sim.step(), [0.0; JOINTS], false);
        }
        self.sim.state(); // the state that answers the drives-off command
        Ok(run.record(outcome, reason))
    }

    /// The twin's answer to the command for `step`: apply it and integrate one period.
    fn apply(&mut self, step: u64, current: [f64; JOINTS], enable: bool) {
        self.sim.command(&JointCommand {
            schema: SCHEMA_VERSION,
            step,
            current,
            enable,
        });
        self.sim.advance();
    }
}

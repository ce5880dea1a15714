//! A whole cell in one process: the twin's simulation ([`octotwin_twin::sim::Sim`]) and the
//! controller's [`Lifecycle`] called directly, one after the other, as a lockstep cell does
//! across processes.
//!
//! The code is the binaries' own: the distributed twin wraps the same `Sim` (reset, command,
//! advance, state) and the distributed controller the same lifecycle, built from the same
//! [`LifecycleConfig`]. Only the transport is gone, so a plan gives the same record as on
//! a lockstep cell of `octotwin-twin` and `octotwin-controller` (the optimiser's tests check
//! it field for field). The order of the calls is the lockstep cell's, so that even a noisy
//! plant draws its noise in the same sequence: one state when the twin starts, one after each
//! reset and after each period; after a run, drives off for one more period (the cell's
//! drives-off command, answered with a state).
//!
//! For evaluating plans fast (the optimiser's `--embedded`, robust plans on many perturbed
//! plants); a real robot is always run by the distributed cell.

use std::time::Instant;

use octotwin_core::msg::{JointCommand, JointState, Plan, ResetReply, RunRecord};
use octotwin_core::{Message, Robot};
use octotwin_twin::perturb::Perturbation;
use octotwin_twin::sim::{Sim, SimConfig};

use octotwin_controller::lifecycle::{Lifecycle, LifecycleConfig, Output};

/// What passed between the twin and the controller in one run, in order (for replaying
/// either side alone: [`crate::bench`] times them apart).
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// The simulation's answer to the run's reset.
    pub reset: Option<Result<ResetReply, String>>,
    /// Every state the controller was given after the reset.
    pub states: Vec<JointState>,
    /// Every command the simulation applied and integrated a period with.
    pub commands: Vec<JointCommand>,
}

/// A twin and a controller in this process.
pub struct EmbeddedCell {
    /// The controller, which knows the robot's description (the plant may differ from it).
    lifecycle: Lifecycle,
    sim: Sim,
}

impl EmbeddedCell {
    /// A cell of the simulation `sim` and a controller with `config` that knows `robot`.
    pub fn new(robot: &Robot, mut sim: Sim, config: LifecycleConfig) -> EmbeddedCell {
        let mut lifecycle = Lifecycle::new(robot, &config);
        lifecycle.on_state(sim.state(), Instant::now()); // the state a starting twin publishes
        EmbeddedCell { lifecycle, sim }
    }

    /// The cell that `octotwin-twin [--perturb FILE]` and `octotwin-controller` make with
    /// their defaults, the plant perturbed by `perturbation`.
    pub fn with_defaults(robot: &Robot, perturbation: &Perturbation) -> anyhow::Result<Self> {
        let sim = Sim::perturbed(robot, &SimConfig::default(), perturbation)?;
        Ok(EmbeddedCell::new(robot, sim, LifecycleConfig::default()))
    }

    /// How the simulated plant differs from the controller's description.
    pub fn perturbation(&self) -> &Perturbation {
        self.sim.perturbation()
    }

    /// Runs `plan` from rest at its first via point to its record, as the distributed cell
    /// does (the record names no samples file: nothing is written). A plan the controller
    /// refuses (invalid, or outside the robot's limits) is an error and runs nothing. A reset
    /// the simulation refuses (only a simulation of another robot than the controller's
    /// description can) is answered as the distributed controller answers a twin that
    /// refuses its reset: the slow move to the plan's start, then the plan.
    pub fn run(&mut self, plan: &Plan) -> Result<RunRecord, String> {
        self.run_traced(plan, None)
    }

    /// [`EmbeddedCell::run`], keeping what passed between the two sides in `trace`.
    pub fn run_traced(
        &mut self,
        plan: &Plan,
        mut trace: Option<&mut Trace>,
    ) -> Result<RunRecord, String> {
        // The lifecycle's clock only times out silent twins, which this cell never is.
        let now = Instant::now();
        let admission = self.lifecycle.admit(&plan.encode());
        self.lifecycle.outputs().for_each(drop);
        let Some(reset) = admission.reset else {
            return Err(admission.reply.reason.unwrap_or_default());
        };
        let answer = self.sim.reset(&reset);
        if let Some(t) = trace.as_deref_mut() {
            t.reset = Some(answer.clone());
        }
        self.lifecycle.reset_answer(answer, now);
        let mut record = None;
        self.answer(&mut record, trace.as_deref_mut());
        loop {
            // The state the twin publishes after its reset, and after each period.
            let state = self.sim.state();
            if let Some(t) = trace.as_deref_mut() {
                t.states.push(state.clone());
            }
            self.lifecycle.on_state(state, now);
            if !self.answer(&mut record, trace.as_deref_mut()) {
                break; // nothing commanded: a lockstep twin would wait here
            }
        }
        record.ok_or_else(|| format!("run {} ended without a record", plan.run_id))
    }

    /// Carries out the controller's outputs as the lockstep twin does: a command for the
    /// twin's step is applied and integrated over one period (one for another step is
    /// dropped); a finished run's record goes to `record`. Whether a period was integrated.
    fn answer(&mut self, record: &mut Option<RunRecord>, trace: Option<&mut Trace>) -> bool {
        let mut integrated = false;
        let mut trace = trace;
        for output in self.lifecycle.outputs() {
            match output {
                Output::Command(cmd) if cmd.step == self.sim.step() => {
                    self.sim.command(&cmd);
                    self.sim.advance();
                    if let Some(t) = trace.as_deref_mut() {
                        t.commands.push(cmd);
                    }
                    integrated = true;
                }
                Output::Finished(finished) => *record = Some(finished.record()),
                _ => {}
            }
        }
        integrated
    }
}

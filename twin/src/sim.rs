//! The simulated robot as its controller sees it: the plant stepped per control period,
//! sensors, and the safety state machine (drives, brakes, latched protective stops).
//! No networking here: [`crate::node`] puts this on Zenoh.

use octotwin_core::msg::{JointCommand, JointState, ResetReply, ResetRequest, StateFlags};
use octotwin_core::robot::{JOINTS, JointVec, Robot};
use octotwin_core::{Message, codec::all_finite};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use std::collections::VecDeque;

use crate::fault::{ArmedFault, Fault, FaultKind};
use crate::perturb::Perturbation;
use crate::plant::{DriveInput, Plant, PlantConfig, PlantState};

/// Options of the simulation.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// Control period, s (1 ms: 1 kHz).
    pub period: f64,
    /// Plant options (substep, friction, brakes).
    pub plant: PlantConfig,
    /// Seeded measurement noise: `Some(seed)` turns it on (σ from the drive table).
    pub noise_seed: Option<u64>,
    /// Initial rest configuration.
    pub initial_q: JointVec,
    /// Initial payload at the left and right TCP, kg.
    pub payload: [f64; 2],
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            period: octotwin_core::CONTROL_PERIOD,
            plant: PlantConfig::default(),
            noise_seed: None,
            initial_q: [0.0; JOINTS],
            payload: [0.0; 2],
        }
    }
}

/// Why a protective stop is latched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopCause {
    /// No command within the watchdog time (real-time mode).
    Watchdog,
}

/// Encoders and current sensors.
#[derive(Clone, Debug)]
struct Sensors {
    /// Joint angle per encoder count, rad.
    resolution: JointVec,
    torque_per_amp: JointVec,
    noise: Option<(ChaCha8Rng, f64, f64)>,
    last_q: JointVec,
    /// Injected encoder offsets, rad.
    offset: JointVec,
}

impl Sensors {
    /// Sensors of the plant `truth` (encoders, noise) that report torque with the
    /// `nominal` N·Kt.
    fn new(nominal: &Robot, truth: &Robot, noise_seed: Option<u64>) -> Sensors {
        let robot = truth;
        let counts = robot.electronics.encoder_counts_per_rev;
        Sensors {
            resolution: std::array::from_fn(|j| robot.drives[j].encoder_resolution(counts)),
            torque_per_amp: std::array::from_fn(|j| nominal.drives[j].torque_per_amp()),
            noise: noise_seed.map(|seed| {
                (
                    ChaCha8Rng::seed_from_u64(seed),
                    robot.electronics.noise_position_counts,
                    robot.electronics.noise_current,
                )
            }),
            last_q: [0.0; JOINTS],
            offset: [0.0; JOINTS],
        }
    }

    /// Encoder reading: position in counts (plus noise), rounded to whole counts.
    fn position(&mut self, q: &JointVec) -> JointVec {
        std::array::from_fn(|j| {
            let mut counts = (q[j] + self.offset[j]) / self.resolution[j];
            if let Some((rng, sigma, _)) = &mut self.noise {
                let n: f64 = StandardNormal.sample(rng);
                counts += *sigma * n;
            }
            counts.round() * self.resolution[j]
        })
    }

    /// Reads every sensor; velocity is the encoder difference over the period.
    fn read(&mut self, plant: &Plant, period: f64) -> (JointVec, JointVec, JointVec) {
        let q = self.position(&plant.state.q);
        let qd = std::array::from_fn(|j| (q[j] - self.last_q[j]) / period);
        self.last_q = q;
        let current = std::array::from_fn(|j| {
            let i = plant.state.current[j];
            match &mut self.noise {
                Some((rng, _, sigma)) => {
                    let n: f64 = StandardNormal.sample(rng);
                    i + *sigma * n
                }
                None => i,
            }
        });
        (q, qd, current)
    }

    /// Restarts the velocity difference at `q` (after a reset).
    fn rest_at(&mut self, q: &JointVec) {
        let q = self.position(q);
        self.last_q = q;
    }
}

/// The simulated robot: plant, sensors, safety state and step counter.
#[derive(Clone, Debug)]
pub struct Sim {
    robot: Robot,
    plant: Plant,
    sensors: Sensors,
    substeps: usize,
    period: f64,
    step: u64,
    sim_time: f64,
    input: DriveInput,
    stop: Option<StopCause>,
    realtime: bool,
    perturbation: Perturbation,
    /// Payload the last reset asked for (the plant carries this plus the perturbation's).
    requested_payload: [f64; 2],
    /// Drive inputs waiting out the drive delay, oldest first.
    delayed: VecDeque<DriveInput>,
    /// Injected faults, armed at each reset.
    faults: Vec<ArmedFault>,
    /// Step of the last reset (fault times count from it).
    reset_step: u64,
}

impl Sim {
    /// A simulation of `robot`, at rest at `config.initial_q` with drives off.
    pub fn new(robot: &Robot, config: &SimConfig) -> anyhow::Result<Sim> {
        Sim::perturbed(robot, config, &Perturbation::default())
    }

    /// A simulation of a plant that differs from its description `robot` by
    /// `perturbation` (a resolved one: see [`Perturbation::from_toml`]). The perturbation's
    /// noise seed, if any, replaces `config.noise_seed`.
    pub fn perturbed(
        robot: &Robot,
        config: &SimConfig,
        perturbation: &Perturbation,
    ) -> anyhow::Result<Sim> {
        anyhow::ensure!(
            config.period > 0.0 && config.plant.substep > 0.0,
            "period and substep must be positive"
        );
        let ratio = config.period / config.plant.substep;
        let substeps = ratio.round() as usize;
        anyhow::ensure!(
            substeps >= 1 && (ratio - substeps as f64).abs() < 1e-6,
            "the control period must be a whole number of substeps"
        );
        let truth = perturbation.apply(robot);
        let noise_seed = perturbation.noise_seed.or(config.noise_seed);
        let mut sim = Sim {
            robot: robot.clone(),
            plant: Plant::new(&truth, config.plant),
            sensors: Sensors::new(robot, &truth, noise_seed),
            substeps,
            period: config.period,
            step: 0,
            sim_time: 0.0,
            input: DriveInput::OFF,
            stop: None,
            realtime: false,
            perturbation: perturbation.clone(),
            requested_payload: [0.0; 2],
            delayed: VecDeque::new(),
            faults: Vec::new(),
            reset_step: 0,
        };
        sim.reset(&ResetRequest {
            schema: ResetRequest::VERSION,
            q: Some(config.initial_q),
            payload: Some(config.payload),
        })
        .map_err(anyhow::Error::msg)?;
        sim.step = 0;
        sim.reset_step = 0;
        Ok(sim)
    }

    /// Injects `faults` (see [`crate::fault`]): each strikes at its time into every run.
    pub fn with_faults(mut self, faults: &[Fault]) -> Sim {
        self.faults = faults
            .iter()
            .map(|&fault| ArmedFault { fault, onset: None })
            .collect();
        self
    }

    /// The injected faults and their onsets in the current run.
    pub fn faults(&self) -> &[ArmedFault] {
        &self.faults
    }

    /// Applies the faults due at the start of the coming period.
    fn strike_faults(&mut self) {
        let since_reset = (self.step - self.reset_step) as f64 * self.period;
        for armed in &mut self.faults {
            let f = armed.fault;
            // Half a period of slack: the fault strikes at the period that starts at `at`.
            if armed.onset.is_some() || since_reset + 0.5 * self.period < f.at {
                continue;
            }
            armed.onset = Some(self.sim_time);
            tracing::info!(fault = ?f, sim_time = self.sim_time, "injected fault strikes");
            match f.kind {
                FaultKind::Torque => self.plant.external_torque[f.target] += f.value,
                FaultKind::Payload => {
                    let m = &mut self.plant.payload[f.target];
                    *m = (*m + f.value).max(0.0);
                }
                FaultKind::Friction => self.plant.friction_scale[f.target] *= f.value,
                FaultKind::Kt => self.plant.kt_scale[f.target] *= f.value,
                FaultKind::Encoder => self.sensors.offset[f.target] += f.value,
            }
        }
    }

    /// Marks states as coming from a wall-clock loop.
    pub fn set_realtime(&mut self, realtime: bool) {
        self.realtime = realtime;
    }

    /// How the plant differs from its description.
    pub fn perturbation(&self) -> &Perturbation {
        &self.perturbation
    }

    /// The payload the last reset asked for, kg (the plant's also holds the perturbation's).
    pub fn requested_payload(&self) -> [f64; 2] {
        self.requested_payload
    }

    /// The plant (for checks and benchmarks).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Index of the state that will be published next.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Substeps per control period.
    pub fn substeps(&self) -> usize {
        self.substeps
    }

    /// The latched protective stop, if any.
    pub fn stop(&self) -> Option<StopCause> {
        self.stop
    }

    /// Applies a command: drives on with its currents, or off. While a protective stop is
    /// latched, commands keep the drives off; a command with `enable = false` clears the
    /// latch so that a following `enable = true` is an explicit re-enable.
    pub fn command(&mut self, cmd: &JointCommand) {
        if self.stop.is_some() {
            if !cmd.enable {
                tracing::info!("protective stop acknowledged (enable = false): may re-enable");
                self.stop = None;
            }
            self.input = DriveInput::OFF;
            return;
        }
        self.input = if cmd.enable {
            DriveInput {
                current: cmd.current,
                enabled: true,
            }
        } else {
            DriveInput::OFF
        };
    }

    /// Latches a protective stop (IEC 60204-1 category 0): drives off, brakes engaged.
    pub fn protective_stop(&mut self, cause: StopCause) {
        if self.stop.is_none() {
            tracing::warn!(
                step = self.step,
                ?cause,
                "protective stop: drives off, brakes engaged"
            );
        }
        self.stop = Some(cause);
        self.input = DriveInput::OFF;
    }

    /// Whether the drives are currently enabled.
    pub fn enabled(&self) -> bool {
        self.input.enabled
    }

    /// Integrates one control period with the current input and advances the step.
    pub fn advance(&mut self) {
        self.strike_faults();
        let input = self.delayed_input();
        self.plant.advance(&input, self.substeps);
        self.step += 1;
        self.sim_time = self.step as f64 * self.period;
    }

    /// The input the drives act on this period: the commanded one `drive_delay` periods
    /// ago. Drives off (a stop) acts at once and clears what was waiting.
    fn delayed_input(&mut self) -> DriveInput {
        let delay = self.perturbation.drive_delay as usize;
        if delay == 0 {
            return self.input;
        }
        if !self.input.enabled {
            self.delayed.clear();
            return DriveInput::OFF;
        }
        self.delayed.push_back(self.input);
        if self.delayed.len() > delay {
            self.delayed.pop_front().unwrap_or(DriveInput::OFF)
        } else {
            // Just enabled: the first command has not reached the drives yet, whose
            // brakes still hold.
            DriveInput::OFF
        }
    }

    /// Reads the sensors and builds the state message of the current step.
    pub fn state(&mut self) -> JointState {
        let (q, qd, current) = self.sensors.read(&self.plant, self.period);
        let torque = std::array::from_fn(|j| self.sensors.torque_per_amp[j] * current[j]);
        let mut flags = StateFlags::default();
        flags.set(StateFlags::ENABLED, self.input.enabled);
        flags.set(
            StateFlags::BRAKES,
            !self.input.enabled && self.plant.config().brakes,
        );
        flags.set(StateFlags::PROTECTIVE_STOP, self.stop.is_some());
        flags.set(StateFlags::WATCHDOG, self.stop == Some(StopCause::Watchdog));
        flags.set(StateFlags::REALTIME, self.realtime);
        flags.set(StateFlags::VOLTAGE_SATURATED, self.plant.voltage_saturated);
        self.plant.voltage_saturated = false;
        JointState {
            schema: JointState::VERSION,
            step: self.step,
            sim_time: self.sim_time,
            q,
            qd,
            current,
            torque,
            flags,
        }
    }

    /// Resets to rest at the requested configuration and payload (drives off, stop
    /// cleared). The step counter keeps counting, so the next state has a new step.
    /// An invalid request changes nothing.
    pub fn reset(&mut self, req: &ResetRequest) -> Result<ResetReply, String> {
        let q = req.q.unwrap_or(self.plant.state.q);
        if !all_finite(&q) || !self.robot.within_position_limits(&q) {
            return Err(format!("rest position {q:?} is outside the joint limits"));
        }
        let payload = req.payload.unwrap_or(self.requested_payload);
        octotwin_core::msg::check_payload(&payload)?;
        self.plant.state = PlantState::at_rest(q);
        self.requested_payload = payload;
        self.plant.payload = std::array::from_fn(|a| payload[a] + self.perturbation.payload[a]);
        self.delayed.clear();
        self.plant.external_torque = [0.0; JOINTS];
        self.plant.friction_scale = [1.0; JOINTS];
        self.plant.kt_scale = [1.0; JOINTS];
        self.sensors.offset = [0.0; JOINTS];
        for armed in &mut self.faults {
            armed.onset = None;
        }
        self.sensors.rest_at(&q);
        self.input = DriveInput::OFF;
        self.stop = None;
        self.step += 1;
        self.reset_step = self.step;
        self.sim_time = self.step as f64 * self.period;
        Ok(ResetReply {
            schema: ResetReply::VERSION,
            step: self.step,
            q,
            payload,
        })
    }
}

//! The controller's run lifecycle as a state machine without I/O.
//!
//! Inputs are a plan's bytes ([`Lifecycle::admit`]), the twin's answer to the reset a plan
//! asks for ([`Lifecycle::reset_answer`]), states ([`Lifecycle::on_state`]), the twin's
//! liveliness ([`Lifecycle::twin_gone`]), shadow alarms ([`Lifecycle::on_alarm`]), stop
//! requests ([`Lifecycle::stop_run`]), streamed setpoints ([`Lifecycle::on_stream`]) and the
//! time ([`Lifecycle::tick`]); outputs — commands, setpoints, status events, the plan about to
//! run and finished runs — queue until [`Lifecycle::outputs`] takes them. The distributed
//! node wires it to Zenoh and the file system; the embedded cell to the twin's simulation in
//! the same process. So both run plans by the same rules.
//!
//! The stages ([`Stage`]) and what moves between them:
//!
//! | from | input | to | outputs |
//! |---|---|---|---|
//! | idle, disabling | valid plan | resetting | `Accepted`, the active plan; a reset request |
//! | any | invalid plan, or a plan while busy | unchanged | `Rejected` |
//! | resetting | reset answer | execute | `Started`; a command if its state came first |
//! | resetting | no reset, a state known | approach | (acknowledges a protective stop) |
//! | resetting | no reset, no state | idle | the aborted record |
//! | approach | the slow move completes | execute | the holding command, `Started` |
//! | approach, execute | a state | unchanged | command and setpoint (or the last command again for a repeated state) |
//! | approach, execute, stream | the run ends, trips, is stopped or aborted | disabling | drives off, the record |
//! | resetting, approach, execute, stream | a stop request | disabling | drives off, the record (aborted, `cancelled by …`) |
//! | idle, disabling | the first setpoint of a new stream, a state known | stream | `Accepted`, `Started`, the active plan |
//! | stream | a setpoint | stream | (the new target) |
//! | stream | a state | stream | command and setpoint toward the target |
//! | stream | a setpoint with `end` | disabling | drives off, the record (completed) |
//! | stream | no setpoint for the stream timeout | disabling | drives off, the record (aborted) |
//! | disabling | a state with the drives on | disabling | drives off again |
//! | disabling | a state with the drives off | idle | — |

use std::time::{Duration, Instant};

use octotwin_core::cartesian::Floors;
use octotwin_core::codec::DecodeError;
use octotwin_core::msg::{
    AlarmClass, ControllerEvent, ControllerStatus, JointCommand, JointState, Plan, PlanReply,
    ResetReply, ResetRequest, RunOutcome, RunRecord, Setpoint, ShadowAlarm, StateFlags, StopReply,
    StopRequest, StreamSetpoint,
};
use octotwin_core::tasks::safe_timing;
use octotwin_core::{JOINTS, JointVec, Message, Robot};

use crate::joint::JointControllers;
use crate::run::{Run, RunConfig, Step};
use crate::stream::{Servo, StreamConfig, check_positions};

/// Why a run ends when the twin reports a protective stop during it.
pub const PROTECTIVE_STOP_REASON: &str = "the twin made a protective stop";

/// Why a run ends when no new state step arrives in time.
pub const TIMEOUT_REASON: &str = "no new state from the twin within the timeout";

/// Why a streaming run ends when its setpoints stop ([`StreamConfig::timeout`]).
pub const STREAM_STOPPED_REASON: &str =
    "protective stop: no streamed setpoint within the stream timeout";

/// What the lifecycle asks its wiring to do, in order.
// The setpoint is carried inline: outputs live in one reused vector, drained every period, so
// a large variant costs nothing, while boxing it would allocate on the 1 kHz path.
#[allow(clippy::large_enum_variant)]
pub enum Output {
    /// Send this command to the twin.
    Command(JointCommand),
    /// Publish this setpoint (the desired motion of the period just commanded).
    Setpoint(Setpoint),
    /// Publish this status event.
    Status(ControllerStatus),
    /// Publish the plan about to run.
    ActivePlan(Box<Plan>),
    /// Write and publish this finished run's record.
    Finished(Box<Finished>),
}

/// Where the lifecycle is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// No plan; the drives are off (or were never switched on).
    Idle,
    /// No plan; drives-off is sent for every state until the twin reports its drives off.
    Disabling,
    /// A plan accepted; waiting for the twin's answer to its reset.
    Resetting,
    /// The slow safe move to the plan's first via point (no twin reset).
    Approach,
    /// Executing the plan.
    Execute,
    /// Servoing to streamed setpoints.
    Stream,
}

/// The verdict on a plan.
#[derive(Debug)]
pub struct Admission {
    /// The answer to whoever sent the plan.
    pub reply: PlanReply,
    /// For an accepted plan, the reset to ask the twin for (answer with
    /// [`Lifecycle::reset_answer`]).
    pub reset: Option<ResetRequest>,
    /// Why the payload itself was bad (malformed, or outside the robot's limits): to count
    /// it as a rejected payload. `None` for a valid plan, even one refused as busy.
    pub invalid: Option<DecodeError>,
}

/// A finished run, to be recorded.
pub struct Finished {
    /// The run, with its rows.
    pub run: Run,
    /// How it ended.
    pub outcome: RunOutcome,
    /// Why it was aborted, if it was.
    pub reason: Option<String>,
    /// The shadow alarm that stopped it, if one did.
    pub alarm: Option<ShadowAlarm>,
}

impl Finished {
    /// The run's record (it names no samples file: writing them is the wiring's).
    pub fn record(&self) -> RunRecord {
        let mut record = self.run.record(self.outcome, self.reason.clone());
        record.alarm = self.alarm.clone();
        record
    }
}

// The run is boxed: the phase moves in and out of the lifecycle every period, and a run
// (its plan, motion and robot description) is kilobytes.
enum StageData {
    Idle { disabling: bool },
    Resetting(Box<Plan>),
    Approach(Box<Run>, Box<Plan>),
    Execute(Box<Run>),
    Stream(Box<Run>, Box<Servo>),
}

/// The run lifecycle of one controller (see the [module documentation](self)).
pub struct Lifecycle {
    robot: Robot,
    run_config: RunConfig,
    stop_on: Vec<AlarmClass>,
    timeout: Duration,
    stream: StreamConfig,
    /// The last streaming run: its setpoints are refused once it has ended.
    last_stream: Option<u64>,
    controllers: JointControllers,
    phase: StageData,
    last_state: Option<JointState>,
    /// The last command sent, sent again if the twin repeats its state.
    last_command: Option<JointCommand>,
    /// When the run last saw a new state step (or started).
    last_progress: Instant,
    runs: u64,
    outputs: Vec<Output>,
}

/// The reset that brings the twin to rest at the start of `plan`, with its payload.
pub fn reset_request(plan: &Plan) -> ResetRequest {
    ResetRequest {
        schema: ResetRequest::VERSION,
        q: Some(plan.via[0]),
        payload: Some(plan.payload),
    }
}

/// Options of the run lifecycle: the joint controllers' tuning, the limit monitor, how long
/// the twin may stay silent and which shadow alarms stop a run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LifecycleConfig {
    /// Joint-controller bandwidth, Hz.
    pub bandwidth_hz: f64,
    /// Gravity feed-forward from the robot description.
    pub gravity_ff: bool,
    /// Limit monitor and settling.
    pub run: RunConfig,
    /// A run is aborted when no state arrives for this long, s.
    pub twin_timeout: f64,
    /// Shadow-twin alarm classes that stop a run (protective stop: drives off, brakes on).
    pub stop_on: Vec<AlarmClass>,
    /// Streaming runs.
    pub stream: StreamConfig,
}

impl Default for LifecycleConfig {
    fn default() -> Self {
        LifecycleConfig {
            bandwidth_hz: 5.0,
            gravity_ff: true,
            run: RunConfig::default(),
            twin_timeout: 2.0,
            stop_on: Vec::new(),
            stream: StreamConfig::default(),
        }
    }
}

impl LifecycleConfig {
    /// The joint controllers these options make for `robot`.
    pub fn controllers(&self, robot: &Robot) -> JointControllers {
        JointControllers::new(robot, self.bandwidth_hz, self.run.period, self.gravity_ff)
    }
}

impl Lifecycle {
    /// An idle lifecycle of a controller with `config` that knows `robot`.
    pub fn new(robot: &Robot, config: &LifecycleConfig) -> Lifecycle {
        Lifecycle {
            robot: robot.clone(),
            run_config: config.run.clone(),
            stop_on: config.stop_on.clone(),
            timeout: Duration::from_secs_f64(config.twin_timeout),
            stream: config.stream.clone(),
            last_stream: None,
            controllers: config.controllers(robot),
            phase: StageData::Idle { disabling: false },
            last_state: None,
            last_command: None,
            last_progress: Instant::now(),
            runs: 0,
            outputs: Vec::new(),
        }
    }

    /// Where the lifecycle is.
    pub fn stage(&self) -> Stage {
        match self.phase {
            StageData::Idle { disabling: false } => Stage::Idle,
            StageData::Idle { disabling: true } => Stage::Disabling,
            StageData::Resetting(_) => Stage::Resetting,
            StageData::Approach(..) => Stage::Approach,
            StageData::Execute(_) => Stage::Execute,
            StageData::Stream(..) => Stage::Stream,
        }
    }

    /// Whether a plan is accepted and not yet finished.
    pub fn busy(&self) -> bool {
        !matches!(self.phase, StageData::Idle { .. })
    }

    /// Whether a run (the approach or the plan itself) is being driven by states.
    pub fn in_run(&self) -> bool {
        matches!(
            self.phase,
            StageData::Approach(..) | StageData::Execute(_) | StageData::Stream(..)
        )
    }

    /// Whether any state has arrived.
    pub fn has_state(&self) -> bool {
        self.last_state.is_some()
    }

    /// Plans accepted so far.
    pub fn runs(&self) -> u64 {
        self.runs
    }

    /// The joint controllers (their gains).
    pub fn controllers(&self) -> &JointControllers {
        &self.controllers
    }

    /// When the run in progress is aborted unless a new state step (or for a streaming run,
    /// a new setpoint) arrives first.
    pub fn deadline(&self) -> Option<Instant> {
        // No deadline for a timeout too long for the clock (never: it is the node's option).
        let progress = self
            .in_run()
            .then(|| self.last_progress.checked_add(self.timeout))
            .flatten();
        match &self.phase {
            StageData::Stream(_, servo) => progress.into_iter().chain(servo.deadline()).min(),
            _ => progress,
        }
    }

    /// The outputs queued since they were last taken, oldest first.
    pub fn outputs(&mut self) -> std::vec::Drain<'_, Output> {
        self.outputs.drain(..)
    }

    /// Decodes and checks a plan: accepted when valid, within the robot's limits and no
    /// other plan is busy; then the lifecycle waits for the twin's reset.
    pub fn admit(&mut self, bytes: &[u8]) -> Admission {
        let checked = Plan::decode(bytes).and_then(|p| {
            // Outside this robot's limits: as much a rejected payload as a malformed one.
            p.check_limits(&self.robot)
                .map(|_| p)
                .map_err(|reason| DecodeError::Invalid {
                    kind: Plan::KIND,
                    reason,
                })
        });
        let (plan, invalid) = match checked {
            Ok(plan) => (Some(plan), None),
            Err(e) => (None, Some(e)),
        };
        let run_id = plan.as_ref().map_or_else(|| run_id_of(bytes), |p| p.run_id);
        let refusal = match (&plan, &invalid) {
            (_, Some(e)) => Some(e.to_string()),
            (Some(p), None) if self.busy() => {
                Some(format!("busy with another run; run {} refused", p.run_id))
            }
            _ => None,
        };
        let reply = PlanReply {
            schema: PlanReply::VERSION,
            run_id,
            accepted: refusal.is_none(),
            // A valid plan that arrives during a run is refused for now only.
            retry: refusal.is_some() && invalid.is_none(),
            reason: refusal,
        };
        let reset = match (&reply.reason, plan) {
            (None, Some(plan)) => Some(self.accept(plan)),
            (reason, _) => {
                tracing::warn!(run_id, "plan refused: {}", reason.as_deref().unwrap_or("?"));
                self.status(run_id, ControllerEvent::Rejected, reply.reason.clone());
                None
            }
        };
        Admission {
            reply,
            reset,
            invalid,
        }
    }

    /// Readies an accepted plan: announces it, resets the controllers, waits for the reset.
    fn accept(&mut self, plan: Plan) -> ResetRequest {
        self.status(plan.run_id, ControllerEvent::Accepted, None);
        self.outputs
            .push(Output::ActivePlan(Box::new(plan.clone())));
        self.controllers.reset();
        self.last_command = None;
        self.runs += 1;
        let reset = reset_request(&plan);
        self.phase = StageData::Resetting(Box::new(plan));
        reset
    }

    /// The twin's answer to the reset of the accepted plan: executes the plan from the reset
    /// state (acted on at once if it came first), or without a reset, moves slowly to the
    /// plan's start. Returns whether a state was acted on and the run goes on (ignored when
    /// no reset is awaited).
    pub fn reset_answer(&mut self, reset: Result<ResetReply, String>, now: Instant) -> bool {
        let plan = match std::mem::replace(&mut self.phase, StageData::Idle { disabling: false }) {
            StageData::Resetting(plan) => plan,
            other => {
                self.phase = other;
                return false;
            }
        };
        self.last_progress = now;
        match reset {
            Ok(reply) => {
                tracing::info!(run = plan.run_id, step = reply.step, label = %plan.label, "run started after reset");
                self.status(plan.run_id, ControllerEvent::Started, None);
                let run = Run::new(*plan, &self.robot, self.run_config.clone(), reply.step);
                self.phase = StageData::Execute(Box::new(run));
                match self.last_state.clone().filter(|s| s.step == reply.step) {
                    Some(state) => self.drive(&state, true, now),
                    None => false,
                }
            }
            Err(why) => {
                self.phase = self.approach(*plan, &why);
                false
            }
        }
    }

    /// One (newest) state: kept as the last state; while disabling, drives-off again while
    /// the twin reports its drives on; during a run, the run's step. Returns whether a run
    /// goes on after it.
    pub fn on_state(&mut self, state: JointState, now: Instant) -> bool {
        let new_step = self
            .last_state
            .as_ref()
            .is_none_or(|s| s.step != state.step);
        if let StageData::Idle { disabling: true } = self.phase {
            let enabled = state.flags.contains(StateFlags::ENABLED);
            self.phase = StageData::Idle { disabling: enabled };
            if enabled {
                self.send(state.step, [0.0; JOINTS], false);
            }
        }
        self.last_state = Some(state.clone());
        self.drive(&state, new_step, now)
    }

    /// The twin's liveliness token disappeared: the run, if any, is aborted.
    pub fn twin_gone(&mut self) {
        self.abort_run("the twin's liveliness token disappeared");
    }

    /// The time is `now`: a run that has seen no new state step for the timeout is aborted
    /// (silence, or the twin repeating a state whose command it keeps refusing).
    pub fn tick(&mut self, now: Instant) {
        if let StageData::Stream(_, servo) = &self.phase
            && servo.deadline().is_some_and(|due| now >= due)
        {
            tracing::warn!(run = servo.run_id, "the setpoint stream stopped");
            return self.abort_run(STREAM_STOPPED_REASON);
        }
        if self.deadline().is_some_and(|due| now >= due) {
            self.abort_run(TIMEOUT_REASON);
        }
    }

    /// A shadow alarm of a `stop_on` class (not a refinement) raised at or after the first
    /// state of the run, or of the approach to its start, stops it: drives off, and a record
    /// that names the alarm. Any other alarm changes nothing.
    pub fn on_alarm(&mut self, alarm: ShadowAlarm) {
        let started = match &self.phase {
            StageData::Execute(run) | StageData::Approach(run, _) | StageData::Stream(run, _) => {
                run.start_step
            }
            _ => return,
        };
        if alarm.refined || !self.stop_on.contains(&alarm.class) || alarm.step < started {
            return;
        }
        tracing::warn!(?alarm, "protective stop on a shadow alarm");
        let reason = format!(
            "protective stop: shadow alarm {} on joint {} ({:.4} over {:.4}) at {:.3} s",
            alarm.class.name(),
            alarm.joint,
            alarm.value,
            alarm.threshold,
            alarm.sim_time
        );
        let run = match self.stop() {
            StageData::Execute(run) | StageData::Stream(run, _) => run,
            // Stopped before it started: the record is the plan's, with no samples.
            StageData::Approach(_, plan) => self.unstarted(*plan),
            _ => return,
        };
        self.finish(run, RunOutcome::Aborted, Some(reason), Some(alarm));
    }

    /// Advances the run, if any, by `state` (a new step counts as progress).
    fn drive(&mut self, state: &JointState, new_step: bool, now: Instant) -> bool {
        if !self.in_run() {
            return false;
        }
        if new_step {
            self.last_progress = now;
        }
        let phase = std::mem::replace(&mut self.phase, StageData::Idle { disabling: false });
        self.phase = self.advance(phase, state);
        self.in_run()
    }

    /// One state during a run.
    fn advance(&mut self, phase: StageData, state: &JointState) -> StageData {
        let start = match &phase {
            StageData::Approach(run, _) | StageData::Execute(run) | StageData::Stream(run, _) => {
                run.start_step
            }
            _ => return phase,
        };
        if state.step < start {
            return phase; // from before the reset
        }
        if let Some(cmd) = self
            .last_command
            .as_ref()
            .filter(|c| c.step == state.step)
            .cloned()
        {
            // The twin repeated a state: our command was lost. Send it again.
            self.outputs.push(Output::Command(cmd));
            return phase;
        }
        if state.flags.contains(StateFlags::PROTECTIVE_STOP) && state.step > start {
            self.phase = phase;
            return self.abort(PROTECTIVE_STOP_REASON);
        }
        match phase {
            StageData::Approach(run, plan) => self.step(run, Some(plan), state),
            StageData::Execute(run) => self.step(run, None, state),
            StageData::Stream(run, servo) => self.stream_step(run, servo, state),
            other => other,
        }
    }

    /// A streaming run's step for a new state: toward the newest target, or its end.
    fn stream_step(
        &mut self,
        mut run: Box<Run>,
        mut servo: Box<Servo>,
        state: &JointState,
    ) -> StageData {
        let t = run.time_of(state);
        if t >= self.stream.max_seconds {
            self.send(state.step, [0.0; JOINTS], false);
            let reason = format!("streaming runs last at most {} s", self.stream.max_seconds);
            self.finish(run, RunOutcome::Completed, Some(reason), None);
            return StageData::Idle { disabling: true };
        }
        // The record's final error is measured against the newest target.
        run.plan.via[1] = *servo.target();
        let desired = servo.next(self.run_config.period);
        match run.step_toward(state, &mut self.controllers, desired) {
            Step::Command(out, desired) => {
                self.send(state.step, out.current, true);
                self.outputs.push(Output::Setpoint(Setpoint {
                    schema: Setpoint::VERSION,
                    step: state.step,
                    run_id: servo.run_id,
                    time: t,
                    segment: 0,
                    q: desired.q,
                    qd: desired.qd,
                    qdd: desired.qdd,
                    current: out.current,
                }));
                StageData::Stream(run, servo)
            }
            Step::Done(outcome) => {
                self.send(state.step, [0.0; JOINTS], false);
                self.finish(run, outcome, None, None);
                StageData::Idle { disabling: true }
            }
        }
    }

    /// A stop request: the run in progress (of `request.run_id`, if given) ends as an
    /// aborted run does, drives off, its record's reason `cancelled by {by}`; a plan still
    /// waiting for its reset is recorded the same way, with no samples. Refused (changing
    /// nothing) when no run is in progress or another run is.
    pub fn stop_run(&mut self, request: &StopRequest) -> StopReply {
        let active = match &self.phase {
            StageData::Resetting(plan) | StageData::Approach(_, plan) => Some(plan.run_id),
            StageData::Execute(run) | StageData::Stream(run, _) => Some(run.plan.run_id),
            StageData::Idle { .. } => None,
        };
        let refusal = match (active, request.run_id) {
            (None, _) => Some("no run in progress".to_string()),
            (Some(a), Some(r)) if a != r => {
                Some(format!("run {r} is not in progress (run {a} is)"))
            }
            _ => None,
        };
        let run_id = active.unwrap_or(0);
        let reply = |stopped, reason| StopReply {
            schema: StopReply::VERSION,
            run_id,
            stopped,
            reason,
        };
        if let Some(why) = refusal {
            return reply(false, Some(why));
        }
        let reason = format!("cancelled by {}", request.by);
        tracing::info!(run_id, "{reason}");
        match std::mem::replace(&mut self.phase, StageData::Idle { disabling: true }) {
            StageData::Resetting(plan) => {
                // Answered later, the reset is then ignored: no run waits for it.
                let unstarted = self.unstarted(*plan);
                self.finish(unstarted, RunOutcome::Aborted, Some(reason), None);
            }
            running => {
                self.phase = running;
                self.phase = self.abort(&reason);
            }
        }
        reply(true, None)
    }

    /// A streamed setpoint: the target of the streaming run it belongs to, or with the
    /// controller idle and a state known, the start of a new streaming run from where the
    /// robot is (acknowledging a protective stop, as a new plan does). Refused with the
    /// reason, changing nothing, when its positions are outside the joints' ranges, its step
    /// too long ([`Servo::update`]), another run is in progress, or its run has ended.
    pub fn on_stream(&mut self, sp: &StreamSetpoint, now: Instant) -> Result<(), String> {
        check_positions(&sp.q, &self.robot.limits)?;
        if let StageData::Stream(_, servo) = &mut self.phase
            && servo.run_id == sp.run_id
        {
            servo.update(sp, now)?;
            if sp.end {
                self.end_stream();
            }
            return Ok(());
        }
        if self.busy() {
            return Err(format!(
                "busy with another run; streamed run {} refused",
                sp.run_id
            ));
        }
        if self.last_stream == Some(sp.run_id) {
            return Err(format!(
                "streaming run {} has ended: start a new one",
                sp.run_id
            ));
        }
        let state = self
            .last_state
            .clone()
            .ok_or("no robot state yet: the start is unknown")?;
        if sp.end {
            return Err("the first setpoint of a stream cannot end it".into());
        }
        let mut servo = Box::new(Servo::new(
            &self.robot,
            &self.stream,
            sp.run_id,
            state.q,
            now,
        ));
        servo.update(sp, now)?;
        self.start_stream(servo, &state, now);
        Ok(())
    }

    /// Starts a streaming run from `state` toward the servo's target.
    fn start_stream(&mut self, servo: Box<Servo>, state: &JointState, now: Instant) {
        let plan = stream_plan(servo.run_id, &state.q);
        tracing::info!(run = plan.run_id, "streaming run started");
        self.status(plan.run_id, ControllerEvent::Accepted, None);
        self.outputs
            .push(Output::ActivePlan(Box::new(plan.clone())));
        self.status(plan.run_id, ControllerEvent::Started, None);
        self.controllers.reset();
        self.last_command = None;
        self.runs += 1;
        self.last_stream = Some(servo.run_id);
        self.last_progress = now;
        let mut start = state.step;
        if state.flags.contains(StateFlags::PROTECTIVE_STOP) {
            // A new stream is the operator's explicit re-enable: acknowledge the stop.
            self.send(state.step, [0.0; JOINTS], false);
            start += 1;
        }
        let run = Run::new(plan, &self.robot, self.run_config.clone(), start);
        self.phase = StageData::Stream(Box::new(run), servo);
    }

    /// Ends the streaming run on its explicit last setpoint: drives off, completed.
    fn end_stream(&mut self) {
        if let StageData::Stream(run, _) = self.stop() {
            self.finish(run, RunOutcome::Completed, None, None);
        }
    }

    /// The run's step for a new state: its command and setpoint, or its end.
    fn step(
        &mut self,
        mut run: Box<Run>,
        next: Option<Box<Plan>>,
        state: &JointState,
    ) -> StageData {
        match run.step(state, &mut self.controllers) {
            Step::Command(out, desired) => {
                self.send(state.step, out.current, true);
                self.outputs.push(Output::Setpoint(Setpoint {
                    schema: Setpoint::VERSION,
                    step: state.step,
                    run_id: run.plan.run_id,
                    time: run.time_of(state),
                    segment: desired.segment as u32,
                    q: desired.q,
                    qd: desired.qd,
                    qdd: desired.qdd,
                    current: out.current,
                }));
                in_phase(run, next)
            }
            Step::Done(outcome) => match next {
                Some(plan) if outcome == RunOutcome::Completed => {
                    // At rest at P_0: the real run starts with the next state.
                    self.controllers.reset();
                    self.send(state.step, hold_current(&run), true);
                    self.status(plan.run_id, ControllerEvent::Started, None);
                    let start = state.step.saturating_add(1);
                    let run = Run::new(*plan, &self.robot, self.run_config.clone(), start);
                    StageData::Execute(Box::new(run))
                }
                Some(plan) => {
                    self.send(state.step, [0.0; JOINTS], false);
                    let unstarted = self.unstarted(*plan);
                    let reason = "the slow move to P_0 tripped a limit".to_string();
                    self.finish(unstarted, RunOutcome::Aborted, Some(reason), None);
                    StageData::Idle { disabling: true }
                }
                None => {
                    self.send(state.step, [0.0; JOINTS], false);
                    self.finish(run, outcome, None, None);
                    StageData::Idle { disabling: true }
                }
            },
        }
    }

    /// Without a twin reset: the slow safe move from the last state to P_0 of `plan`.
    fn approach(&mut self, plan: Plan, why: &str) -> StageData {
        let Some(state) = self.last_state.clone() else {
            let reason = format!("no twin reset ({why}) and no robot state yet");
            let unstarted = self.unstarted(plan);
            self.finish(unstarted, RunOutcome::Aborted, Some(reason), None);
            return StageData::Idle { disabling: false };
        };
        tracing::info!(
            run = plan.run_id,
            "no twin reset ({why}): slow safe move to P_0"
        );
        let mut start = state.step;
        if state.flags.contains(StateFlags::PROTECTIVE_STOP) {
            // A new plan is the operator's explicit re-enable: acknowledge the stop.
            self.send(state.step, [0.0; JOINTS], false);
            start += 1;
        }
        let approach = approach_plan(&self.robot, &state.q, &plan);
        let run = Run::new(approach, &self.robot, self.run_config.clone(), start);
        StageData::Approach(Box::new(run), Box::new(plan))
    }

    /// Aborts the run, if any, for `reason`.
    fn abort_run(&mut self, reason: &str) {
        if self.in_run() {
            self.phase = self.abort(reason);
        }
    }

    /// Stops the run in progress: drives off; the phase it was in.
    fn stop(&mut self) -> StageData {
        if let Some(step) = self.last_state.as_ref().map(|s| s.step) {
            self.send(step, [0.0; JOINTS], false);
        }
        std::mem::replace(&mut self.phase, StageData::Idle { disabling: true })
    }

    /// Stops the run in progress and records it as aborted for `reason`.
    fn abort(&mut self, reason: &str) -> StageData {
        let run = match self.stop() {
            StageData::Execute(run) | StageData::Stream(run, _) => run,
            StageData::Approach(_, plan) => self.unstarted(*plan),
            _ => return StageData::Idle { disabling: true },
        };
        self.finish(run, RunOutcome::Aborted, Some(reason.into()), None);
        StageData::Idle { disabling: true }
    }

    /// The run of a plan that never started (its record has no samples).
    fn unstarted(&self, plan: Plan) -> Box<Run> {
        Box::new(Run::new(plan, &self.robot, self.run_config.clone(), 0))
    }

    fn finish(
        &mut self,
        run: Box<Run>,
        outcome: RunOutcome,
        reason: Option<String>,
        alarm: Option<ShadowAlarm>,
    ) {
        self.outputs.push(Output::Finished(Box::new(Finished {
            run: *run,
            outcome,
            reason,
            alarm,
        })));
    }

    fn send(&mut self, step: u64, current: JointVec, enable: bool) {
        let cmd = JointCommand {
            schema: JointCommand::VERSION,
            step,
            current,
            enable,
        };
        self.last_command = Some(cmd.clone());
        self.outputs.push(Output::Command(cmd));
    }

    fn status(&mut self, run_id: u64, event: ControllerEvent, detail: Option<String>) {
        self.outputs.push(Output::Status(ControllerStatus {
            schema: ControllerStatus::VERSION,
            run_id,
            event,
            detail,
        }));
    }
}

/// The run in the phase it belongs to: the approach to `next`, or the plan itself.
fn in_phase(run: Box<Run>, next: Option<Box<Plan>>) -> StageData {
    match next {
        Some(plan) => StageData::Approach(run, plan),
        None => StageData::Execute(run),
    }
}

/// The run id of a plan that did not decode, if its JSON names one (else 0).
fn run_id_of(bytes: &[u8]) -> u64 {
    serde_json::from_slice::<serde_json::Value>(bytes)
        .ok()
        .and_then(|v| v["run_id"].as_u64())
        .unwrap_or(0)
}

/// The slow safe move from `from` to the plan's P_0 (rest to rest, safe timing).
fn approach_plan(robot: &Robot, from: &JointVec, plan: &Plan) -> Plan {
    let via = vec![*from, plan.via[0]];
    let (segment_times, transition_times) = safe_timing(robot, &via, &Floors::none(1));
    Plan {
        schema: Plan::VERSION,
        run_id: plan.run_id,
        via,
        segment_times,
        transition_times,
        payload: plan.payload,
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: format!("approach for run {}", plan.run_id),
    }
}

/// The plan a streaming run is recorded under: at rest at `q`, where the stream started
/// (its motion, one nominal second of rest, is not followed: the streamed targets are).
fn stream_plan(run_id: u64, q: &JointVec) -> Plan {
    Plan {
        schema: Plan::VERSION,
        run_id,
        via: vec![*q, *q],
        segment_times: vec![1.0],
        transition_times: vec![0.25, 0.25],
        payload: [0.0; 2],
        tcp_path: None,
        constraints: Vec::new(),
        timing: None,
        label: format!("streamed setpoints, run {run_id}"),
    }
}

/// The currents of the last recorded period (to hold the pose between two phases).
fn hold_current(run: &Run) -> JointVec {
    run.rows()
        .last()
        .map_or([0.0; JOINTS], |r| r.output.current)
}

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_core::CONTROL_PERIOD;
    use octotwin_core::motion::Motion;

    /// The run's first step after the twin's reset in these tests.
    const RESET_STEP: u64 = 10;

    fn lifecycle() -> Lifecycle {
        let config = LifecycleConfig {
            stop_on: vec![AlarmClass::Collision],
            ..LifecycleConfig::default()
        };
        Lifecycle::new(&Robot::reference(), &config)
    }

    /// A valid three-via plan, 2.5 s long, run 7, with payloads.
    fn plan() -> Plan {
        Plan {
            payload: [0.1, 0.2],
            ..crate::run::tests::small_plan()
        }
    }

    /// A state at step `step`, at rest at `q`, drives on.
    fn at_rest(step: u64, q: JointVec) -> JointState {
        JointState {
            schema: JointState::VERSION,
            step,
            sim_time: step as f64 * CONTROL_PERIOD,
            q,
            qd: [0.0; JOINTS],
            current: [0.0; JOINTS],
            torque: [0.0; JOINTS],
            flags: StateFlags::ENABLED,
        }
    }

    /// The state at `step` that follows `plan` started at `start` exactly.
    fn tracking(plan: &Plan, start: u64, step: u64) -> JointState {
        let desired = Motion::new(plan).sample((step - start) as f64 * CONTROL_PERIOD);
        JointState {
            qd: desired.qd,
            ..at_rest(step, desired.q)
        }
    }

    fn reset_reply(step: u64) -> Result<ResetReply, String> {
        let plan = plan();
        Ok(ResetReply {
            schema: ResetReply::VERSION,
            step,
            q: plan.via[0],
            payload: plan.payload,
        })
    }

    fn taken(l: &mut Lifecycle) -> Vec<Output> {
        l.outputs().collect()
    }

    fn commands(outputs: &[Output]) -> Vec<JointCommand> {
        outputs
            .iter()
            .filter_map(|o| match o {
                Output::Command(c) => Some(c.clone()),
                _ => None,
            })
            .collect()
    }

    fn events(outputs: &[Output]) -> Vec<ControllerEvent> {
        outputs
            .iter()
            .filter_map(|o| match o {
                Output::Status(s) => Some(s.event),
                _ => None,
            })
            .collect()
    }

    /// The records of the finished runs among `outputs`, with their number of rows.
    fn records(outputs: &[Output]) -> Vec<(RunRecord, usize)> {
        outputs
            .iter()
            .filter_map(|o| match o {
                Output::Finished(f) => Some((f.record(), f.run.rows().len())),
                _ => None,
            })
            .collect()
    }

    fn drives_off(step: u64) -> JointCommand {
        JointCommand {
            schema: JointCommand::VERSION,
            step,
            current: [0.0; JOINTS],
            enable: false,
        }
    }

    /// A lifecycle executing [`plan`] from [`RESET_STEP`], its first state acted on at `now`.
    fn executing(now: Instant) -> Lifecycle {
        let mut l = lifecycle();
        assert!(l.admit(&plan().encode()).reply.accepted);
        l.reset_answer(reset_reply(RESET_STEP), now);
        assert!(l.on_state(tracking(&plan(), RESET_STEP, RESET_STEP), now));
        taken(&mut l);
        l
    }

    /// A lifecycle on the slow move to [`plan`]'s start from `from`, reached at step 0.
    fn approaching(from: JointVec) -> Lifecycle {
        let mut l = lifecycle();
        l.on_state(at_rest(0, from), Instant::now());
        l.admit(&plan().encode());
        l.reset_answer(Err("no reply".into()), Instant::now());
        assert_eq!(l.stage(), Stage::Approach);
        taken(&mut l);
        l
    }

    #[test]
    fn a_valid_plan_is_accepted_announced_and_waits_for_the_reset() {
        let mut l = lifecycle();
        let admission = l.admit(&plan().encode());
        assert!(admission.reply.accepted && !admission.reply.retry);
        assert_eq!(admission.reply.run_id, 7);
        assert!(admission.invalid.is_none());
        let reset = admission.reset.expect("a reset request");
        assert_eq!(
            (reset.q, reset.payload),
            (Some([0.0; JOINTS]), Some([0.1, 0.2]))
        );
        let outputs = taken(&mut l);
        assert_eq!(events(&outputs), [ControllerEvent::Accepted]);
        assert!(matches!(&outputs[1], Output::ActivePlan(p) if **p == plan()));
        assert_eq!(outputs.len(), 2);
        assert_eq!((l.stage(), l.busy(), l.runs()), (Stage::Resetting, true, 1));
        assert_eq!(l.deadline(), None, "no timeout while the reset is out");
        // A state while the reset is out is kept, not acted on.
        assert!(!l.on_state(at_rest(3, [0.0; JOINTS]), Instant::now()));
        assert!(taken(&mut l).is_empty());
    }

    #[test]
    fn a_malformed_plan_is_refused_counted_and_changes_nothing() {
        for (bytes, run_id) in [
            (&b"{\"run_id\": 42, \"via\": 3}"[..], 42),
            (&b"\xff\x00 not json"[..], 0),
        ] {
            let mut l = lifecycle();
            let admission = l.admit(bytes);
            assert!(!admission.reply.accepted && !admission.reply.retry);
            assert_eq!(admission.reply.run_id, run_id);
            assert!(admission.reset.is_none());
            assert!(matches!(
                admission.invalid,
                Some(DecodeError::Malformed { .. })
            ));
            let outputs = taken(&mut l);
            assert_eq!(events(&outputs), [ControllerEvent::Rejected]);
            assert_eq!(outputs.len(), 1);
            assert_eq!((l.stage(), l.runs()), (Stage::Idle, 0));
        }
    }

    #[test]
    fn a_plan_outside_the_limits_is_refused_as_an_invalid_payload() {
        let mut far = plan();
        far.via[1][2] = 100.0;
        let mut l = lifecycle();
        let admission = l.admit(&far.encode());
        assert!(!admission.reply.accepted && !admission.reply.retry);
        assert!(matches!(
            admission.invalid,
            Some(DecodeError::Invalid { .. })
        ));
        assert!(
            admission
                .reply
                .reason
                .expect("a reason")
                .contains("via point 1 joint 3")
        );
        assert_eq!((l.stage(), l.runs()), (Stage::Idle, 0));
    }

    #[test]
    fn a_valid_plan_while_busy_is_refused_for_now_only() {
        let mut l = executing(Instant::now());
        let mut other = plan();
        other.run_id = 8;
        let admission = l.admit(&other.encode());
        assert!(!admission.reply.accepted && admission.reply.retry);
        assert!(admission.invalid.is_none() && admission.reset.is_none());
        assert_eq!(admission.reply.run_id, 8);
        assert_eq!(events(&taken(&mut l)), [ControllerEvent::Rejected]);
        assert_eq!((l.stage(), l.runs()), (Stage::Execute, 1));
    }

    #[test]
    fn the_reset_answer_starts_the_run_at_its_step() {
        let mut l = lifecycle();
        l.admit(&plan().encode());
        taken(&mut l);
        assert!(!l.reset_answer(reset_reply(RESET_STEP), Instant::now()));
        assert_eq!(events(&taken(&mut l)), [ControllerEvent::Started]);
        assert_eq!(l.stage(), Stage::Execute);
        assert!(l.on_state(tracking(&plan(), RESET_STEP, RESET_STEP), Instant::now()));
        let outputs = taken(&mut l);
        let cmd = &commands(&outputs)[0];
        assert!(cmd.enable && cmd.step == RESET_STEP);
        assert!(
            matches!(&outputs[1], Output::Setpoint(s) if s.step == RESET_STEP && s.run_id == 7)
        );
        assert_eq!(outputs.len(), 2);
    }

    #[test]
    fn a_reset_state_that_came_before_the_answer_is_acted_on_at_once() {
        let mut l = lifecycle();
        l.admit(&plan().encode());
        l.on_state(tracking(&plan(), RESET_STEP, RESET_STEP), Instant::now());
        taken(&mut l);
        assert!(l.reset_answer(reset_reply(RESET_STEP), Instant::now()));
        let outputs = taken(&mut l);
        assert_eq!(events(&outputs), [ControllerEvent::Started]);
        assert_eq!(commands(&outputs)[0].step, RESET_STEP);
        // An answer when none is awaited changes nothing.
        assert!(!l.reset_answer(reset_reply(RESET_STEP + 5), Instant::now()));
        assert!(taken(&mut l).is_empty());
        assert_eq!(l.stage(), Stage::Execute);
    }

    #[test]
    fn without_a_reset_the_slow_move_reaches_the_start_then_the_plan_runs() {
        let from = [0.05; JOINTS];
        let mut l = approaching(from);
        let approach = approach_plan(&Robot::reference(), &from, &plan());
        let mut step = 0;
        while l.stage() == Stage::Approach {
            assert!(step < 100_000, "the slow move never ended");
            let outputs = {
                assert!(l.on_state(tracking(&approach, 0, step), Instant::now()));
                taken(&mut l)
            };
            let cmd = &commands(&outputs)[0];
            assert!(cmd.enable && cmd.step == step);
            if l.stage() == Stage::Execute {
                // At rest at P_0: the pose held, the plan started with the next state.
                assert_eq!(events(&outputs), [ControllerEvent::Started]);
                assert_eq!(commands(&outputs).len(), 1);
            }
            step += 1;
        }
        assert!(l.on_state(tracking(&plan(), step, step), Instant::now()));
        let outputs = taken(&mut l);
        assert!(matches!(&outputs[1], Output::Setpoint(s) if s.time == 0.0 && s.run_id == 7));
    }

    #[test]
    fn without_a_reset_a_protective_stop_is_acknowledged_before_the_slow_move() {
        let mut l = lifecycle();
        let stopped = JointState {
            flags: StateFlags::PROTECTIVE_STOP,
            ..at_rest(5, [0.05; JOINTS])
        };
        l.on_state(stopped.clone(), Instant::now());
        l.admit(&plan().encode());
        taken(&mut l);
        l.reset_answer(Err("no reply".into()), Instant::now());
        assert_eq!(commands(&taken(&mut l)), [drives_off(5)]);
        assert_eq!(l.stage(), Stage::Approach);
        // The stopped state itself is from before the slow move's start.
        assert!(l.on_state(stopped, Instant::now()));
        assert!(taken(&mut l).is_empty());
    }

    #[test]
    fn without_a_reset_or_any_state_the_plan_is_recorded_as_aborted() {
        let mut l = lifecycle();
        l.admit(&plan().encode());
        taken(&mut l);
        l.reset_answer(Err("no reply".into()), Instant::now());
        let outputs = taken(&mut l);
        assert!(commands(&outputs).is_empty());
        let [(record, rows)] = &records(&outputs)[..] else {
            panic!("one record");
        };
        assert_eq!(
            (record.outcome, record.run_id, *rows),
            (RunOutcome::Aborted, 7, 0)
        );
        let reason = record.reason.as_deref().unwrap_or_default();
        assert!(reason.contains("no twin reset (no reply)"), "{reason}");
        assert_eq!((l.stage(), l.busy()), (Stage::Idle, false));
    }

    #[test]
    fn a_state_from_before_the_reset_is_ignored() {
        let mut l = executing(Instant::now());
        assert!(l.on_state(at_rest(RESET_STEP - 1, [0.3; JOINTS]), Instant::now()));
        assert!(taken(&mut l).is_empty());
        assert_eq!(l.stage(), Stage::Execute);
    }

    #[test]
    fn a_repeated_state_gets_the_same_command_again_and_is_no_progress() {
        let t0 = Instant::now();
        let mut l = lifecycle();
        l.admit(&plan().encode());
        l.reset_answer(reset_reply(RESET_STEP), t0);
        l.on_state(tracking(&plan(), RESET_STEP, RESET_STEP), t0);
        let first = commands(&taken(&mut l));
        let later = t0 + Duration::from_secs(1);
        assert!(l.on_state(tracking(&plan(), RESET_STEP, RESET_STEP), later));
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), first);
        assert_eq!(outputs.len(), 1, "no setpoint for a repeated state");
        assert_eq!(l.deadline(), Some(t0 + Duration::from_secs(2)));
    }

    #[test]
    fn a_protective_stop_during_the_run_ends_it_with_drives_off() {
        let mut l = executing(Instant::now());
        let stop = JointState {
            flags: StateFlags::PROTECTIVE_STOP,
            ..tracking(&plan(), RESET_STEP, RESET_STEP + 1)
        };
        assert!(!l.on_state(stop, Instant::now()));
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(RESET_STEP + 1)]);
        let record = &records(&outputs)[0].0;
        assert_eq!(record.outcome, RunOutcome::Aborted);
        assert_eq!(record.reason.as_deref(), Some(PROTECTIVE_STOP_REASON));
        assert_eq!(l.stage(), Stage::Disabling);
    }

    #[test]
    fn a_protective_stop_flag_on_the_reset_state_itself_does_not_end_the_run() {
        let mut l = lifecycle();
        l.admit(&plan().encode());
        l.reset_answer(reset_reply(RESET_STEP), Instant::now());
        let first = JointState {
            flags: StateFlags::PROTECTIVE_STOP,
            ..tracking(&plan(), RESET_STEP, RESET_STEP)
        };
        assert!(l.on_state(first, Instant::now()));
        assert!(commands(&taken(&mut l))[0].enable);
    }

    #[test]
    fn a_run_that_trips_is_recorded_and_the_drives_go_off() {
        let mut l = executing(Instant::now());
        let over = JointState {
            current: [100.0; JOINTS],
            ..tracking(&plan(), RESET_STEP, RESET_STEP + 1)
        };
        assert!(!l.on_state(over, Instant::now()));
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(RESET_STEP + 1)]);
        assert_eq!(records(&outputs)[0].0.outcome, RunOutcome::Tripped);
        assert_eq!((l.stage(), l.busy()), (Stage::Disabling, false));
    }

    #[test]
    fn a_run_followed_to_its_end_is_recorded_completed() {
        let mut l = executing(Instant::now());
        let mut step = RESET_STEP + 1;
        while l.on_state(tracking(&plan(), RESET_STEP, step), Instant::now()) {
            assert!(step < 10_000, "the run never ended");
            taken(&mut l);
            step += 1;
        }
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(step)]);
        let [(record, rows)] = &records(&outputs)[..] else {
            panic!("one record");
        };
        assert_eq!(record.outcome, RunOutcome::Completed);
        assert_eq!(*rows as u64, step - RESET_STEP + 1);
        assert_eq!(l.stage(), Stage::Disabling);
    }

    #[test]
    fn disabling_repeats_drives_off_until_the_twin_reports_its_drives_off() {
        let mut l = executing(Instant::now());
        l.twin_gone();
        taken(&mut l);
        assert_eq!(l.stage(), Stage::Disabling);
        assert!(!l.on_state(at_rest(20, [0.0; JOINTS]), Instant::now()));
        assert_eq!(commands(&taken(&mut l)), [drives_off(20)]);
        assert_eq!(l.stage(), Stage::Disabling);
        let off = JointState {
            flags: StateFlags::BRAKES,
            ..at_rest(21, [0.0; JOINTS])
        };
        assert!(!l.on_state(off.clone(), Instant::now()));
        assert!(taken(&mut l).is_empty());
        assert_eq!(l.stage(), Stage::Idle);
        // Idle: states are only kept.
        l.on_state(at_rest(22, [0.0; JOINTS]), Instant::now());
        assert!(taken(&mut l).is_empty());
    }

    #[test]
    fn when_the_twin_disappears_the_run_is_aborted_with_drives_off() {
        let mut l = executing(Instant::now());
        l.twin_gone();
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(RESET_STEP)]);
        let record = &records(&outputs)[0].0;
        assert_eq!(record.outcome, RunOutcome::Aborted);
        assert!(
            record
                .reason
                .as_deref()
                .unwrap_or_default()
                .contains("liveliness")
        );
        // Without a run it changes nothing.
        let mut idle = lifecycle();
        idle.twin_gone();
        assert!(taken(&mut idle).is_empty());
        assert_eq!(idle.stage(), Stage::Idle);
    }

    #[test]
    fn a_run_without_a_new_state_step_is_aborted_at_its_deadline() {
        let t0 = Instant::now();
        let mut l = executing(t0);
        let due = t0 + Duration::from_secs_f64(LifecycleConfig::default().twin_timeout);
        assert_eq!(l.deadline(), Some(due));
        l.tick(due - Duration::from_millis(1));
        assert!(taken(&mut l).is_empty());
        l.tick(due);
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(RESET_STEP)]);
        let record = &records(&outputs)[0].0;
        assert_eq!(record.reason.as_deref(), Some(TIMEOUT_REASON));
        assert_eq!((l.stage(), l.deadline()), (Stage::Disabling, None));
    }

    fn alarm(class: AlarmClass, step: u64, refined: bool) -> ShadowAlarm {
        ShadowAlarm {
            schema: ShadowAlarm::VERSION,
            class,
            joint: 1,
            step,
            sim_time: step as f64 * CONTROL_PERIOD,
            value: 2.0,
            threshold: 1.0,
            refined,
        }
    }

    #[test]
    fn only_a_stop_class_alarm_raised_during_the_run_stops_it() {
        let mut l = executing(Instant::now());
        for ignored in [
            alarm(AlarmClass::FrictionChange, RESET_STEP, false),
            alarm(AlarmClass::Collision, RESET_STEP, true),
            alarm(AlarmClass::Collision, RESET_STEP - 1, false),
        ] {
            l.on_alarm(ignored);
            assert!(taken(&mut l).is_empty());
            assert_eq!(l.stage(), Stage::Execute);
        }
        let stop = alarm(AlarmClass::Collision, RESET_STEP, false);
        l.on_alarm(stop.clone());
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(RESET_STEP)]);
        let (record, rows) = &records(&outputs)[0];
        assert_eq!((record.outcome, *rows), (RunOutcome::Aborted, 1));
        assert_eq!(record.alarm.as_ref(), Some(&stop));
        let reason = record.reason.as_deref().unwrap_or_default();
        assert!(
            reason.contains("shadow alarm collision on joint 1"),
            "{reason}"
        );
        assert_eq!(l.stage(), Stage::Disabling);
    }

    #[test]
    fn an_alarm_during_the_slow_move_records_the_plan_without_samples() {
        let mut l = approaching([0.05; JOINTS]);
        l.on_alarm(alarm(AlarmClass::Collision, 0, false));
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(0)]);
        let (record, rows) = &records(&outputs)[0];
        assert_eq!(
            (record.run_id, record.label.as_str(), *rows),
            (7, "synthetic", 0)
        );
        assert!(record.alarm.is_some());
    }

    #[test]
    fn a_slow_move_that_trips_aborts_the_plan() {
        let mut l = approaching([0.05; JOINTS]);
        let over = JointState {
            current: [100.0; JOINTS],
            ..at_rest(0, [0.05; JOINTS])
        };
        assert!(!l.on_state(over, Instant::now()));
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(0)]);
        let (record, rows) = &records(&outputs)[0];
        assert_eq!(
            (record.outcome, record.label.as_str(), *rows),
            (RunOutcome::Aborted, "synthetic", 0)
        );
        assert_eq!(
            record.reason.as_deref(),
            Some("the slow move to P_0 tripped a limit")
        );
        assert_eq!(l.stage(), Stage::Disabling);
    }

    fn stop_request(run_id: Option<u64>) -> StopRequest {
        StopRequest {
            schema: StopRequest::VERSION,
            run_id,
            by: "a test".into(),
        }
    }

    #[test]
    fn a_stop_request_aborts_the_run_with_drives_off_and_its_reason() {
        let mut l = executing(Instant::now());
        let reply = l.stop_run(&stop_request(Some(7)));
        assert!(reply.stopped && reply.reason.is_none(), "{reply:?}");
        assert_eq!(reply.run_id, 7);
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(RESET_STEP)]);
        let (record, rows) = &records(&outputs)[0];
        assert_eq!(
            (record.outcome, record.run_id, *rows),
            (RunOutcome::Aborted, 7, 1)
        );
        assert_eq!(record.reason.as_deref(), Some("cancelled by a test"));
        assert_eq!((l.stage(), l.busy()), (Stage::Disabling, false));
        // Then as any aborted run: drives off until the twin reports them off.
        assert!(!l.on_state(at_rest(RESET_STEP + 1, [0.0; JOINTS]), Instant::now()));
        assert_eq!(commands(&taken(&mut l)), [drives_off(RESET_STEP + 1)]);
    }

    #[test]
    fn a_stop_request_without_a_run_or_for_another_run_changes_nothing() {
        let mut idle = lifecycle();
        let reply = idle.stop_run(&stop_request(None));
        assert!(!reply.stopped && reply.run_id == 0, "{reply:?}");
        assert_eq!(reply.reason.as_deref(), Some("no run in progress"));
        assert!(taken(&mut idle).is_empty());
        let mut l = executing(Instant::now());
        let reply = l.stop_run(&stop_request(Some(8)));
        assert!(!reply.stopped && reply.run_id == 7, "{reply:?}");
        assert!(
            reply
                .reason
                .unwrap_or_default()
                .contains("run 8 is not in progress")
        );
        assert!(taken(&mut l).is_empty());
        assert_eq!(l.stage(), Stage::Execute);
    }

    #[test]
    fn a_stop_request_before_the_reset_answer_records_the_plan_unstarted() {
        let mut l = lifecycle();
        l.admit(&plan().encode());
        taken(&mut l);
        assert!(l.stop_run(&stop_request(None)).stopped);
        let outputs = taken(&mut l);
        let (record, rows) = &records(&outputs)[0];
        assert_eq!((record.outcome, *rows), (RunOutcome::Aborted, 0));
        assert_eq!(record.reason.as_deref(), Some("cancelled by a test"));
        // The reset's answer, when it comes, starts nothing.
        assert!(!l.reset_answer(reset_reply(RESET_STEP), Instant::now()));
        assert!(taken(&mut l).is_empty());
        assert!(!l.busy());
    }

    fn streamed(run_id: u64, seq: u64, q: JointVec, end: bool) -> StreamSetpoint {
        StreamSetpoint {
            schema: StreamSetpoint::VERSION,
            run_id,
            seq,
            q,
            end,
        }
    }

    /// A lifecycle streaming run 30 from rest at zero (state step 5) toward `target`.
    fn streaming(target: JointVec, now: Instant) -> Lifecycle {
        let mut l = lifecycle();
        l.on_state(at_rest(5, [0.0; JOINTS]), now);
        l.on_stream(&streamed(30, 1, target, false), now).unwrap();
        l
    }

    #[test]
    fn the_first_setpoint_starts_a_streaming_run_that_servoes_to_the_target() {
        let t0 = Instant::now();
        let mut target = [0.0; JOINTS];
        target[1] = 0.1;
        let mut l = streaming(target, t0);
        let outputs = taken(&mut l);
        assert_eq!(
            events(&outputs),
            [ControllerEvent::Accepted, ControllerEvent::Started]
        );
        assert!(matches!(&outputs[1], Output::ActivePlan(p) if p.run_id == 30));
        assert_eq!((l.stage(), l.runs()), (Stage::Stream, 1));
        let timeout = Duration::from_secs_f64(StreamConfig::default().timeout);
        assert_eq!(l.deadline(), Some(t0 + timeout));
        // Each state (the robot where the last setpoint wanted it): an enabled command and a
        // setpoint that moves toward the target only.
        let (mut last, mut at, mut at_qd) = (0.0, [0.0; JOINTS], [0.0; JOINTS]);
        for step in 5..105 {
            let state = JointState {
                qd: at_qd,
                ..at_rest(step, at)
            };
            assert!(l.on_state(state, t0), "step {step}");
            let outputs = taken(&mut l);
            assert!(commands(&outputs)[0].enable);
            let Some(Output::Setpoint(sp)) = outputs.get(1) else {
                panic!("a setpoint");
            };
            assert_eq!(sp.run_id, 30);
            assert!(sp.q[1] > last && sp.q[1] <= 0.1, "{:?}", sp.q);
            assert!(sp.q.iter().enumerate().all(|(j, q)| j == 1 || *q == 0.0));
            (last, at, at_qd) = (sp.q[1], sp.q, sp.qd);
        }
        // A newer setpoint moves the watchdog.
        let later = t0 + Duration::from_millis(50);
        l.on_stream(&streamed(30, 2, target, false), later).unwrap();
        assert_eq!(l.deadline(), Some(later + timeout));
    }

    #[test]
    fn a_stream_that_stops_ends_in_a_protective_stop_at_its_timeout() {
        let t0 = Instant::now();
        let mut l = streaming([0.0; JOINTS], t0);
        l.on_state(at_rest(6, [0.0; JOINTS]), t0);
        taken(&mut l);
        let due = t0 + Duration::from_secs_f64(StreamConfig::default().timeout);
        l.tick(due - Duration::from_millis(1));
        assert!(taken(&mut l).is_empty());
        l.tick(due);
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(6)]);
        let (record, rows) = &records(&outputs)[0];
        assert_eq!(
            (record.outcome, record.run_id, *rows),
            (RunOutcome::Aborted, 30, 1)
        );
        assert_eq!(record.reason.as_deref(), Some(STREAM_STOPPED_REASON));
        assert_eq!(l.stage(), Stage::Disabling);
        // Its late setpoints start nothing.
        let late = l.on_stream(&streamed(30, 2, [0.0; JOINTS], false), due);
        assert!(late.unwrap_err().contains("has ended"));
        assert!(taken(&mut l).is_empty());
    }

    #[test]
    fn a_setpoint_with_end_completes_the_streaming_run_with_drives_off() {
        let t0 = Instant::now();
        let mut l = streaming([0.0; JOINTS], t0);
        l.on_state(at_rest(6, [0.0; JOINTS]), t0);
        taken(&mut l);
        l.on_stream(&streamed(30, 2, [0.0; JOINTS], true), t0)
            .unwrap();
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(6)]);
        let (record, _) = &records(&outputs)[0];
        assert_eq!(
            (record.outcome, record.reason.as_ref()),
            (RunOutcome::Completed, None)
        );
        assert_eq!(l.stage(), Stage::Disabling);
    }

    #[test]
    fn bad_or_untimely_setpoints_are_refused_and_move_nothing() {
        let now = Instant::now();
        let robot = Robot::reference();
        // No state yet: the start is unknown.
        let mut l = lifecycle();
        let why = l.on_stream(&streamed(30, 1, [0.0; JOINTS], false), now);
        assert!(why.unwrap_err().contains("no robot state"));
        assert_eq!((l.stage(), l.runs()), (Stage::Idle, 0));
        // Outside a joint's range, or a step too long, refused during a stream.
        let mut l = streaming([0.0; JOINTS], now);
        taken(&mut l);
        let mut outside = [0.0; JOINTS];
        outside[6] = robot.limits[6].lower - 0.01;
        let why = l
            .on_stream(&streamed(30, 2, outside, false), now)
            .unwrap_err();
        assert!(
            why.contains("joint right_3") && why.contains("outside"),
            "{why}"
        );
        let mut far = [0.0; JOINTS];
        far[0] = 0.9 * robot.limits[0].upper;
        let why = l.on_stream(&streamed(30, 3, far, false), now).unwrap_err();
        assert!(why.contains("steps"), "{why}");
        assert!(taken(&mut l).is_empty());
        assert!(l.on_state(at_rest(6, [0.0; JOINTS]), now));
        let outputs = taken(&mut l);
        let Some(Output::Setpoint(sp)) = outputs.get(1) else {
            panic!("a setpoint");
        };
        assert_eq!(sp.q, [0.0; JOINTS], "the target did not move");
        // A stream while a plan runs.
        let mut l = executing(now);
        let why = l
            .on_stream(&streamed(31, 1, [0.0; JOINTS], false), now)
            .unwrap_err();
        assert!(why.contains("busy"), "{why}");
        assert!(taken(&mut l).is_empty());
        assert_eq!(l.stage(), Stage::Execute);
    }

    #[test]
    fn a_stop_request_ends_a_streaming_run_too() {
        let mut l = streaming([0.0; JOINTS], Instant::now());
        taken(&mut l);
        let reply = l.stop_run(&stop_request(Some(30)));
        assert!(reply.stopped);
        let outputs = taken(&mut l);
        assert_eq!(commands(&outputs), [drives_off(5)]);
        assert_eq!(
            records(&outputs)[0].0.reason.as_deref(),
            Some("cancelled by a test")
        );
    }
}

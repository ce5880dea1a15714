//! The controller on Zenoh: takes plans (queryable and subscriber on `{p}/plan`), brings the
//! robot to rest at P_0 (the twin's `reset`, or a slow safe move where there is none), runs
//! the plan against the state stream, and writes then publishes the run record.
//!
//! All inputs are decoded in Zenoh's callbacks. A lockstep state (one without the
//! `REALTIME` flag) is acted on in the state callback itself: the control step and the
//! command, one thread hand-off fewer on the lockstep round trip. Everything else — plans,
//! queries, liveliness, alarms and real-time states, of which the newest is taken when the
//! loop falls behind — goes through one channel to the loop thread. Both take the node's
//! mutex; the loop thread never holds it while it waits for the twin's reset answer (which
//! arrives on Zenoh's threads, perhaps behind a state waiting for the mutex).
//!
//! What acting in the callback costs: while the step runs (and its command is published,
//! blocking on congestion), Zenoh's receiving thread for the twin's link reads nothing else;
//! and in real-time mode with `--zenoh-priority` below `--rt-priority` the lockstep step
//! would run at Zenoh's priority (the loop thread's only applies to real-time states).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use octotwin::cartesian::Floors;
use octotwin::codec::RejectCounter;
use octotwin::histogram::{LatencyHistogram, micros};
use octotwin::msg::{
    AlarmClass, ControllerEvent, ControllerStatus, JointCommand, JointState, Plan, PlanReply,
    ResetReply, ResetRequest, RunOutcome, RunRecord, Setpoint, ShadowAlarm, StateFlags,
};
use octotwin::tasks::safe_timing;
use octotwin::{Component, JOINTS, JointVec, Keys, Message, Robot, SCHEMA_VERSION};
use serde::Serialize;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::joint::JointControllers;
use crate::run::{Run, RunConfig, Step};

/// Options of the controller node.
#[derive(Clone, Debug, Serialize)]
pub struct NodeConfig {
    /// Joint-controller bandwidth, Hz.
    pub bandwidth_hz: f64,
    /// Gravity feed-forward from the robot description.
    pub gravity_ff: bool,
    /// Limit monitor and settling.
    pub run: RunConfig,
    /// Where run records and samples are written.
    pub runs_dir: PathBuf,
    /// A run is aborted when no state arrives for this long, s.
    pub twin_timeout: f64,
    /// Shadow-twin alarm classes that stop a run (protective stop: drives off, brakes on).
    pub stop_on: Vec<AlarmClass>,
    /// The real-time measures taken at start-up.
    pub realtime: octotwin::realtime::RealtimeMeasures,
}

impl Default for NodeConfig {
    fn default() -> Self {
        NodeConfig {
            bandwidth_hz: 5.0,
            gravity_ff: true,
            run: RunConfig::default(),
            runs_dir: PathBuf::from("runs"),
            twin_timeout: 2.0,
            stop_on: Vec::new(),
            realtime: octotwin::realtime::RealtimeMeasures::default(),
        }
    }
}

impl NodeConfig {
    /// The joint controllers these options make for `robot`.
    pub fn controllers(&self, robot: &Robot) -> JointControllers {
        JointControllers::new(robot, self.bandwidth_hz, self.run.period, self.gravity_ff)
    }
}

/// The reset that brings the twin to rest at the start of `plan`, with its payload.
pub fn reset_request(plan: &Plan) -> ResetRequest {
    ResetRequest {
        schema: SCHEMA_VERSION,
        q: Some(plan.via[0]),
        payload: Some(plan.payload),
    }
}

/// Why a run ends when the twin reports a protective stop during it.
pub const PROTECTIVE_STOP_REASON: &str = "the twin made a protective stop";

enum Event {
    /// A state, with the instant its sample arrived.
    State(JointState, Instant),
    PlanQuery(Query),
    PlanPut(Vec<u8>),
    Info(Query),
    TwinGone,
    Alarm(ShadowAlarm),
}

/// Why a reset query failed.
enum ResetError {
    /// No twin answered (none reachable, or not yet announced).
    NoReply,
    /// A twin answered with an error, or the answer did not decode.
    Refused(String),
}

/// A plan waiting for, or in, execution.
enum Phase {
    /// Slow safe move to P_0 of `plan` (no twin reset available).
    Approach(Run, Box<Plan>),
    /// Executing the plan.
    Execute(Run),
}

/// Runs the controller until the session closes.
pub fn run(
    session: &Session,
    keys: &Keys,
    robot: &Robot,
    config: &NodeConfig,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(&config.runs_dir)?;
    let (tx, rx) = mpsc::channel();
    let rejected = Arc::new(RejectCounter::default());
    let (command, setpoint) = declare_publishers(session, keys)?;
    let (recorder, recorder_thread) = RecordWriter {
        session: session.clone(),
        keys: keys.clone(),
        runs_dir: config.runs_dir.clone(),
    }
    .spawn()?;
    let node = Arc::new(Mutex::new(Node {
        recorder,
        session: session.clone(),
        keys: keys.clone(),
        robot: robot.clone(),
        config: config.clone(),
        controllers: config.controllers(robot),
        command,
        setpoint,
        rejected: rejected.clone(),
        last_state: None,
        last_command: None,
        disabling: false,
        runs: 0,
        handling: LatencyHistogram::default(),
        phase: None,
        last_progress: Instant::now(),
    }));
    let inputs = Inputs::declare(session, keys, config, (&tx, &node), &rejected)?;
    drop(tx);
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Controller))
        .wait()
        .map_err(zerr("liveliness token"))?;
    tracing::info!(cell = keys.prefix(), runs_dir = %config.runs_dir.display(), "controller ready");
    event_loop(&node, &rx, Duration::from_secs_f64(config.twin_timeout));
    drop(inputs); // undeclared: no new callback takes the node
    drop(node); // closes the recorder's channel: it writes what is queued, then ends
    if recorder_thread.join().is_err() {
        tracing::error!("the recorder thread panicked");
    }
    Ok(())
}

/// The node, whatever a thread that panicked while holding it left.
fn lock(node: &Mutex<Node>) -> MutexGuard<'_, Node> {
    node.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Maps a Zenoh error of declaring `what` to an error that names it.
fn zerr(what: &str) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    let what = what.to_string();
    move |e: zenoh::Error| anyhow::anyhow!("{what}: {e}")
}

/// The subscribers and queryables that feed the node (lockstep states) and the loop's
/// channel (everything else), held for the node's life.
///
/// Fields are listed in the reverse order of their declaration so that they drop (are
/// undeclared) last-declared first, as the separate locals they replace did.
struct Inputs {
    _alarms: Option<Subscriber<()>>,
    _twin_alive: Subscriber<()>,
    _info: Queryable<()>,
    _plan_put: Subscriber<()>,
    _plan_query: Queryable<()>,
    _state: Subscriber<()>,
}

impl Inputs {
    /// Declares, in this order, the state subscriber, the plan queryable and subscriber, the
    /// info queryable, the twin-liveliness subscriber and (when `stop_on` is set) the shadow
    /// alarm subscriber; each forwards its decoded input to `tx`, but for lockstep states,
    /// which the state subscriber acts on itself.
    fn declare(
        session: &Session,
        keys: &Keys,
        config: &NodeConfig,
        (tx, node): (&Sender<Event>, &Arc<Mutex<Node>>),
        rejected: &Arc<RejectCounter>,
    ) -> anyhow::Result<Self> {
        let _state = declare_state_subscriber(session, keys, (tx, node), rejected)?;
        let _plan_query = forward(session, &keys.plan(), tx, Event::PlanQuery)?;
        let _plan_put = {
            let tx = tx.clone();
            session
                .declare_subscriber(keys.plan())
                .callback(move |s| {
                    let _ = tx.send(Event::PlanPut(s.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(zerr("plan subscriber"))?
        };
        let _info = forward(session, &keys.info(Component::Controller), tx, Event::Info)?;
        let _twin_alive = {
            let tx = tx.clone();
            session
                .liveliness()
                .declare_subscriber(keys.alive(Component::Twin))
                .callback(move |s| {
                    if s.kind() == SampleKind::Delete {
                        let _ = tx.send(Event::TwinGone);
                    }
                })
                .wait()
                .map_err(zerr("liveliness subscriber"))?
        };
        let _alarms = if config.stop_on.is_empty() {
            None
        } else {
            Some(declare_alarm_subscriber(session, keys, tx, rejected)?)
        };
        Ok(Inputs {
            _alarms,
            _twin_alive,
            _info,
            _plan_put,
            _plan_query,
            _state,
        })
    }
}

/// Declares the subscriber that decodes the twin's states: a lockstep state is acted on
/// here, a real-time one is sent with the instant it arrived to `tx` (a payload that does
/// not decode is counted as rejected).
fn declare_state_subscriber(
    session: &Session,
    keys: &Keys,
    (tx, node): (&Sender<Event>, &Arc<Mutex<Node>>),
    rejected: &Arc<RejectCounter>,
) -> anyhow::Result<Subscriber<()>> {
    let (tx, node) = (tx.clone(), node.clone());
    let (rejected, key) = (rejected.clone(), keys.twin_state());
    session
        .declare_subscriber(keys.twin_state())
        .callback(move |s| {
            let arrived = Instant::now(); // before any wait for the node
            match JointState::decode(&s.payload().to_bytes()) {
                Ok(state) if state.flags.contains(StateFlags::REALTIME) => {
                    let _ = tx.send(Event::State(state, arrived));
                }
                Ok(state) => lock(&node).on_state(state, arrived),
                Err(e) => rejected.reject(&key, &e),
            }
        })
        .wait()
        .map_err(zerr("state subscriber"))
}

/// Declares the subscriber that decodes the shadow twin's alarms and sends each to `tx` (a
/// payload that does not decode is counted as rejected).
fn declare_alarm_subscriber(
    session: &Session,
    keys: &Keys,
    tx: &Sender<Event>,
    rejected: &Arc<RejectCounter>,
) -> anyhow::Result<Subscriber<()>> {
    let (tx, rejected, key) = (tx.clone(), rejected.clone(), keys.shadow_alarm());
    session
        .declare_subscriber(keys.shadow_alarm())
        .callback(
            move |s| match ShadowAlarm::decode(&s.payload().to_bytes()) {
                Ok(alarm) => {
                    let _ = tx.send(Event::Alarm(alarm));
                }
                Err(e) => rejected.reject(&key, &e),
            },
        )
        .wait()
        .map_err(zerr("alarm subscriber"))
}

/// Declares the command publisher (express, real-time priority, blocking on congestion) and
/// the setpoint publisher (express, dropped on congestion).
fn declare_publishers(
    session: &Session,
    keys: &Keys,
) -> anyhow::Result<(Publisher<'static>, Publisher<'static>)> {
    let command = session
        .declare_publisher(keys.command())
        .encoding(JointCommand::encoding())
        .express(true)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr("command publisher"))?;
    let setpoint = session
        .declare_publisher(keys.setpoint())
        .encoding(Setpoint::encoding())
        .express(true)
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(zerr("setpoint publisher"))?;
    Ok((command, setpoint))
}

fn forward(
    session: &Session,
    key: &str,
    tx: &Sender<Event>,
    wrap: fn(Query) -> Event,
) -> anyhow::Result<zenoh::query::Queryable<()>> {
    let tx = tx.clone();
    session
        .declare_queryable(key)
        .callback(move |q| {
            let _ = tx.send(wrap(q));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("queryable {key}: {e}"))
}

/// Drains the events already in the channel and returns the newest state among them (or the
/// given one), putting every other event, in order, at the back of `backlog`.
fn newest_state(
    rx: &Receiver<Event>,
    backlog: &mut VecDeque<Event>,
    mut state: JointState,
    mut arrived: Instant,
) -> (JointState, Instant) {
    while let Ok(ev) = rx.try_recv() {
        match ev {
            Event::State(newer, at) => (state, arrived) = (newer, at),
            other => backlog.push_back(other),
        }
    }
    (state, arrived)
}

struct Node {
    /// Finished runs to the recorder thread.
    recorder: Sender<Finished>,
    session: Session,
    keys: Keys,
    robot: Robot,
    config: NodeConfig,
    controllers: JointControllers,
    command: Publisher<'static>,
    setpoint: Publisher<'static>,
    rejected: Arc<RejectCounter>,
    last_state: Option<JointState>,
    /// The last command sent, sent again if the twin repeats its state.
    last_command: Option<JointCommand>,
    /// After a run ends, drives-off answers every state until the twin reports its drives
    /// off: a lockstep twin may already be a step ahead of the one the stop was sent for (it
    /// drops a command for an old step), and a lossy link may lose the command; an enabled
    /// twin left without commands would end in a watchdog stop.
    disabling: bool,
    runs: u64,
    /// Arrival of a state during a run to its command sent (and the setpoint), µs.
    handling: LatencyHistogram,
    /// The plan waiting for, or in, execution.
    phase: Option<Phase>,
    /// When the run last saw a new state step (or started).
    last_progress: Instant,
}

/// The loop thread: every event but lockstep states, until the channel closes. A run that
/// sees no new state step for `timeout` is aborted (silence, or the twin repeating a state
/// whose command it keeps refusing).
fn event_loop(node: &Mutex<Node>, rx: &Receiver<Event>, timeout: Duration) {
    // Events taken out of the channel while looking for the newest state.
    let mut backlog = VecDeque::new();
    loop {
        // Lockstep states do not come through here: wake when the run's timeout falls due.
        let wait = match &*lock(node) {
            Node {
                phase: Some(_),
                last_progress,
                ..
            } => timeout.saturating_sub(last_progress.elapsed()),
            _ => Duration::from_secs(3600),
        };
        let event = match backlog
            .pop_front()
            .map(Ok)
            .unwrap_or_else(|| rx.recv_timeout(wait))
        {
            Ok(e) => Some(e),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => return,
        };
        lock(node).check_progress(timeout);
        let Some(event) = event else { continue };
        match event {
            Event::State(state, arrived) => {
                // Act on the newest state only: when the loop falls behind a real-time
                // twin, older states are history (their commands would be stale).
                let (state, arrived) = newest_state(rx, &mut backlog, state, arrived);
                lock(node).on_state(state, arrived);
            }
            Event::PlanQuery(query) => on_plan_query(node, &query),
            Event::PlanPut(bytes) => {
                let (_, plan) = lock(node).check_plan(&bytes);
                if let Some(plan) = plan {
                    start(node, plan);
                }
            }
            Event::Info(query) => lock(node).info(&query),
            Event::TwinGone => lock(node).abort_run("the twin's liveliness token disappeared"),
            Event::Alarm(alarm) => {
                let mut n = lock(node);
                let phase = n.phase.take();
                n.phase = n.on_alarm(phase, alarm);
            }
        }
    }
}

/// A plan by query: checks it, replies with the verdict (an error reply if refused), then
/// starts it if accepted.
fn on_plan_query(node: &Mutex<Node>, query: &Query) {
    let bytes = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let (reply, plan) = lock(node).check_plan(&bytes);
    if reply.accepted {
        octotwin::session::reply(query, &reply);
    } else {
        octotwin::session::reply_err(query, &reply);
    }
    if let Some(plan) = plan {
        start(node, plan);
    }
}

/// Starts an accepted plan: resets the twin to its start (without holding the node), then
/// executes it, or moves slowly to its start where there is no twin reset.
fn start(node: &Mutex<Node>, plan: Plan) {
    let (session, key, timeout) = lock(node).prepare(&plan);
    let has_state = || lock(node).last_state.is_some();
    let reply = reset_twin(&session, &key, &reset_request(&plan), timeout, has_state);
    lock(node).begin(plan, reply);
}

/// Resets the twin to the plan's start. Before the first state, a query that no twin
/// answers is asked again for up to `timeout`: a twin that has just started (or a
/// controller that has just connected) may not have announced its reset queryable yet.
/// (A twin declares it before it publishes a state, so once states arrive, silence means
/// there is no twin reset: a real robot.)
fn reset_twin(
    session: &Session,
    key: &str,
    req: &ResetRequest,
    timeout: Duration,
    has_state: impl Fn() -> bool,
) -> Result<ResetReply, String> {
    let until = Instant::now() + timeout;
    loop {
        // Asked before the query: a state that arrives while it is out does not mean that
        // the twin had no reset queryable when it was sent.
        let had_state = has_state();
        match query_reset(session, key, req) {
            Err(ResetError::NoReply) if !had_state && Instant::now() < until => {
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(ResetError::NoReply) => return Err("no reply".into()),
            Err(ResetError::Refused(why)) => return Err(why),
            Ok(reply) => return Ok(reply),
        }
    }
}

fn query_reset(session: &Session, key: &str, req: &ResetRequest) -> Result<ResetReply, ResetError> {
    let replies = session
        .get(key)
        .payload(req.encode())
        .timeout(Duration::from_secs(5))
        .wait()
        .map_err(|e| ResetError::Refused(e.to_string()))?;
    let reply = replies.recv().map_err(|_| ResetError::NoReply)?;
    match reply.result() {
        Ok(sample) => ResetReply::decode(&sample.payload().to_bytes())
            .map_err(|e| ResetError::Refused(e.to_string())),
        Err(err) => Err(ResetError::Refused(
            String::from_utf8_lossy(&err.payload().to_bytes()).into_owned(),
        )),
    }
}

impl Node {
    /// Aborts a run that has seen no new state step for `timeout`.
    fn check_progress(&mut self, timeout: Duration) {
        if self.phase.is_some() && self.last_progress.elapsed() >= timeout {
            self.abort_run("no new state from the twin within the timeout");
        }
    }

    /// Aborts the run, if any, for `reason`.
    fn abort_run(&mut self, reason: &str) {
        if self.phase.is_some() {
            let phase = self.phase.take();
            self.phase = self.abort(phase, reason);
        }
    }

    /// One (newest) state: keeps it as the last state, repeats drives-off while the twin
    /// still reports its drives on after a run, and advances the run, if any.
    fn on_state(&mut self, state: JointState, arrived: Instant) {
        let new_step = self
            .last_state
            .as_ref()
            .is_none_or(|s| s.step != state.step);
        self.last_state = Some(state.clone());
        if self.phase.is_none() && self.disabling {
            self.disabling = state.flags.contains(StateFlags::ENABLED);
            if self.disabling {
                self.send(state.step, [0.0; JOINTS], false);
            }
        }
        self.drive(&state, new_step, arrived);
    }

    /// Advances the run, if any, by `state` (a new step counts as progress; the handling
    /// time is recorded while the run goes on).
    fn drive(&mut self, state: &JointState, new_step: bool, arrived: Instant) {
        if let Some(p) = self.phase.take() {
            if new_step {
                self.last_progress = Instant::now();
            }
            self.phase = self.advance(p, state);
            if self.phase.is_some() {
                self.handling.record(micros(arrived.elapsed()));
            }
        }
    }

    /// Decodes and validates a plan; publishes the verdict on the status key.
    fn check_plan(&self, bytes: &[u8]) -> (PlanReply, Option<Plan>) {
        let busy = self.phase.is_some();
        let result = Plan::decode(bytes)
            .map_err(|e| {
                self.rejected.reject(&self.keys.plan(), &e);
                e.to_string()
            })
            .and_then(|p| {
                // Outside this robot's limits: as much a rejected payload as a malformed one.
                p.check_limits(&self.robot).map(|_| p).map_err(|reason| {
                    let e = octotwin::DecodeError::Invalid {
                        kind: Plan::KIND,
                        reason,
                    };
                    self.rejected.reject(&self.keys.plan(), &e);
                    e.to_string()
                })
            });
        // A valid plan that arrives during a run is refused for now only.
        let retry = busy && result.is_ok();
        let result = result.and_then(|p| {
            if busy {
                Err(format!("busy with another run; run {} refused", p.run_id))
            } else {
                Ok(p)
            }
        });
        let run_id = match &result {
            Ok(p) => p.run_id,
            Err(_) => serde_json::from_slice::<serde_json::Value>(bytes)
                .ok()
                .and_then(|v| v["run_id"].as_u64())
                .unwrap_or(0),
        };
        let (reply, plan) = match result {
            Ok(plan) => (
                PlanReply {
                    schema: SCHEMA_VERSION,
                    run_id,
                    accepted: true,
                    reason: None,
                    retry: false,
                },
                Some(plan),
            ),
            Err(reason) => {
                tracing::warn!(run_id, "plan refused: {reason}");
                (
                    PlanReply {
                        schema: SCHEMA_VERSION,
                        run_id,
                        accepted: false,
                        reason: Some(reason),
                        retry,
                    },
                    None,
                )
            }
        };
        let event = if reply.accepted {
            ControllerEvent::Accepted
        } else {
            ControllerEvent::Rejected
        };
        self.status(run_id, event, reply.reason.clone());
        (reply, plan)
    }

    fn status(&self, run_id: u64, event: ControllerEvent, detail: Option<String>) {
        publish_status(&self.session, &self.keys, run_id, event, detail);
    }

    /// Readies the node for `plan`: announces it, resets the controllers; returns what the
    /// twin reset needs (session, key, how long to retry before the first state).
    fn prepare(&mut self, plan: &Plan) -> (Session, String, Duration) {
        self.disabling = false;
        octotwin::session::publish(&self.session, &self.keys.active_plan(), plan);
        self.controllers.reset();
        self.last_command = None;
        self.runs += 1;
        let timeout = Duration::from_secs_f64(self.config.twin_timeout);
        (self.session.clone(), self.keys.twin_reset(), timeout)
    }

    /// Brings the robot to rest at P_0 after the twin's `reset` answer: executes the plan
    /// from the reset state (acted on at once if it came while the reset was awaited), or,
    /// without a reset, moves slowly to P_0 first.
    fn begin(&mut self, plan: Plan, reset: Result<ResetReply, String>) {
        self.last_progress = Instant::now();
        match reset {
            Ok(reply) => {
                tracing::info!(run = plan.run_id, step = reply.step, label = %plan.label, "run started after reset");
                self.status(plan.run_id, ControllerEvent::Started, None);
                let run = Run::new(plan, &self.robot, self.config.run.clone(), reply.step);
                self.phase = Some(Phase::Execute(run));
                // Its handling time counts from here: the state's arrival was before the run.
                if let Some(state) = self.last_state.clone().filter(|s| s.step == reply.step) {
                    self.drive(&state, true, Instant::now());
                }
            }
            Err(why) => self.phase = self.approach(plan, &why),
        }
    }

    /// Without a twin reset: the slow safe move from the last state to P_0 of `plan`.
    fn approach(&mut self, plan: Plan, why: &str) -> Option<Phase> {
        let Some(state) = self.last_state.clone() else {
            self.abort_plan(
                &plan,
                &format!("no twin reset ({why}) and no robot state yet"),
            );
            return None;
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
        Some(Phase::Approach(
            Run::new(approach, &self.robot, self.config.run.clone(), start),
            Box::new(plan),
        ))
    }

    /// One state during a run.
    fn advance(&mut self, phase: Phase, state: &JointState) -> Option<Phase> {
        let run = match &phase {
            Phase::Approach(run, _) | Phase::Execute(run) => run,
        };
        if state.step < run.start_step {
            return Some(phase); // from before the reset
        }
        if let Some(cmd) = &self.last_command
            && cmd.step == state.step
        {
            // The twin repeated a state: our command was lost. Send it again.
            let _ = self.command.put(cmd.encode()).wait();
            return Some(phase);
        }
        if state.flags.contains(StateFlags::PROTECTIVE_STOP) && state.step > run.start_step {
            return self.abort(Some(phase), PROTECTIVE_STOP_REASON);
        }
        let (mut run, next) = match phase {
            Phase::Approach(run, plan) => (run, Some(plan)),
            Phase::Execute(run) => (run, None),
        };
        match run.step(state, &mut self.controllers) {
            Step::Command(out, desired) => {
                self.send(state.step, out.current, true);
                let sp = Setpoint {
                    schema: SCHEMA_VERSION,
                    step: state.step,
                    run_id: run.plan.run_id,
                    time: run.time_of(state),
                    segment: desired.segment as u32,
                    q: desired.q,
                    qd: desired.qd,
                    qdd: desired.qdd,
                    current: out.current,
                };
                let _ = self.setpoint.put(sp.encode()).wait();
                Some(match next {
                    Some(plan) => Phase::Approach(run, plan),
                    None => Phase::Execute(run),
                })
            }
            Step::Done(outcome) => match next {
                Some(plan) if outcome == RunOutcome::Completed => {
                    // At rest at P_0: the real run starts with the next state.
                    self.controllers.reset();
                    self.send(state.step, hold_current(&run), true);
                    self.status(plan.run_id, ControllerEvent::Started, None);
                    Some(Phase::Execute(Run::new(
                        *plan,
                        &self.robot,
                        self.config.run.clone(),
                        state.step.saturating_add(1),
                    )))
                }
                Some(plan) => {
                    self.send(state.step, [0.0; JOINTS], false);
                    self.disabling = true;
                    self.abort_plan(&plan, "the slow move to P_0 tripped a limit");
                    None
                }
                None => {
                    self.send(state.step, [0.0; JOINTS], false);
                    self.disabling = true;
                    self.finish(run, outcome, None, None);
                    None
                }
            },
        }
    }

    fn send(&mut self, step: u64, current: JointVec, enable: bool) {
        let cmd = JointCommand {
            schema: SCHEMA_VERSION,
            step,
            current,
            enable,
        };
        if let Err(e) = self.command.put(cmd.encode()).wait() {
            tracing::warn!("publishing command: {e}");
        }
        self.last_command = Some(cmd);
    }

    /// A shadow alarm of a `stop_on` class during a run (or the approach to its start),
    /// raised at or after its first state, stops it: drives off, and a record that names
    /// the alarm.
    fn on_alarm(&mut self, phase: Option<Phase>, alarm: ShadowAlarm) -> Option<Phase> {
        let stops = !alarm.refined && self.config.stop_on.contains(&alarm.class);
        let started = match &phase {
            Some(Phase::Execute(run) | Phase::Approach(run, _)) => run.start_step,
            None => return None,
        };
        if !stops || alarm.step < started {
            return phase;
        }
        tracing::warn!(?alarm, "protective stop on a shadow alarm");
        if let Some(step) = self.last_state.as_ref().map(|s| s.step) {
            self.send(step, [0.0; JOINTS], false);
        }
        self.disabling = true;
        let reason = format!(
            "protective stop: shadow alarm {} on joint {} ({:.4} over {:.4}) at {:.3} s",
            alarm.class.name(),
            alarm.joint,
            alarm.value,
            alarm.threshold,
            alarm.sim_time
        );
        let run = match phase {
            Some(Phase::Execute(run)) => run,
            // Stopped before it started: the record is the plan's, with no samples.
            Some(Phase::Approach(_, plan)) => {
                Run::new(*plan, &self.robot, self.config.run.clone(), 0)
            }
            None => return None,
        };
        self.finish(run, RunOutcome::Aborted, Some(reason), Some(alarm));
        None
    }

    fn abort(&mut self, phase: Option<Phase>, reason: &str) -> Option<Phase> {
        if let Some(step) = self.last_state.as_ref().map(|s| s.step) {
            self.send(step, [0.0; JOINTS], false);
        }
        self.disabling = true;
        match phase {
            Some(Phase::Execute(run)) => {
                self.finish(run, RunOutcome::Aborted, Some(reason.into()), None)
            }
            Some(Phase::Approach(_, plan)) => self.abort_plan(&plan, reason),
            None => {}
        }
        None
    }

    /// Records and publishes an aborted run that never started.
    fn abort_plan(&mut self, plan: &Plan, reason: &str) {
        let run = Run::new(plan.clone(), &self.robot, self.config.run.clone(), 0);
        self.finish(run, RunOutcome::Aborted, Some(reason.into()), None);
    }

    /// Hands a finished run to the recorder thread (files and publication off the loop).
    fn finish(
        &mut self,
        run: Run,
        outcome: RunOutcome,
        reason: Option<String>,
        alarm: Option<ShadowAlarm>,
    ) {
        let finished = Finished {
            run,
            outcome,
            reason,
            alarm,
        };
        if let Err(mpsc::SendError(f)) = self.recorder.send(finished) {
            // The recorder is gone (it panicked): write on this thread rather than lose it.
            tracing::error!(
                "recorder thread gone; writing run {} here",
                f.run.plan.run_id
            );
            self.record_writer().write(f);
        }
    }

    fn record_writer(&self) -> RecordWriter {
        RecordWriter {
            session: self.session.clone(),
            keys: self.keys.clone(),
            runs_dir: self.config.runs_dir.clone(),
        }
    }

    fn info(&self, query: &Query) {
        let busy = self.phase.is_some();
        let config = octotwin::msg::ControllerInfo {
            node: serde_json::json!(self.config),
            gains: serde_json::json!(self.controllers.gains()),
            busy,
            runs: self.runs,
            rejected: self.rejected.count(),
            handling: self.handling.spread(),
        };
        octotwin::session::reply_info(
            query,
            Component::Controller,
            &self.keys,
            &self.robot,
            &config,
        );
    }
}

/// File stem of the record and samples of run `id` in `dir`: `run-000042`, or when that
/// record exists (the optimiser runs an aborted plan again under its id) `run-000042.2`,
/// `.3`, …, so that no record on disk is ever overwritten.
fn record_stem(dir: &Path, id: u64) -> String {
    let base = format!("run-{id:06}");
    std::iter::once(base.clone())
        .chain((2..).map(|k| format!("{base}.{k}")))
        .find(|stem| {
            !dir.join(format!("{stem}.json")).exists() && !dir.join(format!("{stem}.csv")).exists()
        })
        .unwrap_or(base) // unreachable: the candidates never end
}

/// A finished run on its way to disk and the network.
struct Finished {
    run: Run,
    outcome: RunOutcome,
    reason: Option<String>,
    alarm: Option<ShadowAlarm>,
}

/// Writes finished runs' records (JSON) and samples (CSV), then publishes the record and the
/// controller status. It runs on a thread of its own under the normal scheduling policy: a
/// run's files take tens of milliseconds, which on the thread that ends the run (Zenoh's
/// callback in lockstep, the loop thread in real time, perhaps under SCHED_FIFO and pinned
/// to the twin's CPU) would stall the cell.
struct RecordWriter {
    session: Session,
    keys: Keys,
    runs_dir: PathBuf,
}

impl RecordWriter {
    /// Starts the recorder thread; it ends when the sender is dropped and every run sent
    /// before is written.
    fn spawn(self) -> std::io::Result<(Sender<Finished>, std::thread::JoinHandle<()>)> {
        let (tx, rx) = mpsc::channel::<Finished>();
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                octotwin::realtime::leave_realtime();
                for finished in rx {
                    self.write(finished);
                }
            })?;
        Ok((tx, handle))
    }

    fn write(&self, f: Finished) {
        let Finished {
            run,
            outcome,
            reason,
            alarm,
        } = f;
        let mut record = run.record(outcome, reason.clone());
        record.alarm = alarm;
        let dir = &self.runs_dir;
        let stem = record_stem(dir, record.run_id);
        let csv = dir.join(format!("{stem}.csv"));
        match run.write_samples(&csv) {
            Ok(()) => record.samples_file = Some(csv.display().to_string()),
            Err(e) => tracing::error!("writing samples of run {}: {e}", record.run_id),
        }
        let bytes = record.encode();
        let json = dir.join(format!("{stem}.json"));
        if let Err(e) = std::fs::write(&json, &bytes) {
            tracing::error!("writing {}: {e}", json.display());
        }
        tracing::info!(
            run = record.run_id,
            outcome = ?record.outcome,
            p_tot = record.planned_p_tot,
            current_ratio = record.worst_current_ratio,
            velocity_ratio = record.worst_velocity_ratio,
            "run finished"
        );
        let put = self
            .session
            .put(self.keys.run_record(record.run_id), bytes)
            .encoding(RunRecord::encoding())
            // A record spans many batches: wait for room rather than drop one of them.
            .congestion_control(CongestionControl::Block)
            .wait();
        if let Err(e) = put {
            tracing::error!("publishing record: {e}");
        }
        let event = match outcome {
            RunOutcome::Completed => ControllerEvent::Completed,
            RunOutcome::Tripped => ControllerEvent::Tripped,
            RunOutcome::Aborted => ControllerEvent::Aborted,
        };
        let detail = reason.or_else(|| record.trip.as_ref().map(|t| format!("{t:?}")));
        publish_status(&self.session, &self.keys, record.run_id, event, detail);
    }
}

/// Publishes a [`ControllerStatus`] event of run `run_id`.
fn publish_status(
    session: &Session,
    keys: &Keys,
    run_id: u64,
    event: ControllerEvent,
    detail: Option<String>,
) {
    let status = ControllerStatus {
        schema: SCHEMA_VERSION,
        run_id,
        event,
        detail,
    };
    octotwin::session::publish(session, &keys.controller_status(), &status);
}

/// The slow safe move from `from` to the plan's P_0 (rest to rest, safe timing).
fn approach_plan(robot: &Robot, from: &JointVec, plan: &Plan) -> Plan {
    let via = vec![*from, plan.via[0]];
    let (segment_times, transition_times) = safe_timing(robot, &via, &Floors::none(1));
    Plan {
        schema: SCHEMA_VERSION,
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

/// The currents of the last recorded period (to hold the pose between two phases).
fn hold_current(run: &Run) -> JointVec {
    run.rows()
        .last()
        .map_or([0.0; JOINTS], |r| r.output.current)
}

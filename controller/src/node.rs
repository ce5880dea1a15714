//! The controller on Zenoh: takes plans (queryable and subscriber on `{p}/plan`), brings the
//! robot to rest at P_0 (the twin's `reset`, or a slow safe move where there is none), runs
//! the plan against the state stream, and writes then publishes the run record. What to do
//! with each input is the [`Lifecycle`]'s; this module only wires it to Zenoh (decoding,
//! publishing, the reset query) and hands finished runs to the recorder thread
//! ([`crate::recorder`]).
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
use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use octotwin_core::batch::Batcher;
use octotwin_core::codec::RejectCounter;
use octotwin_core::histogram::{LatencyHistogram, micros};
use octotwin_core::msg::{
    JointCommand, JointState, ResetReply, ResetRequest, Setpoint, SetpointBatch, ShadowAlarm,
    StateFlags, StopRequest, StreamSetpoint,
};
use octotwin_core::{Component, Keys, Message, Robot};
use serde::Serialize;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::lifecycle::{Admission, Finished, Lifecycle, LifecycleConfig, Output};
use crate::recorder::RecordWriter;

/// Options of the controller node: the lifecycle's, and where its records go.
#[derive(Clone, Debug, Serialize)]
pub struct NodeConfig {
    /// The run lifecycle's options (flattened: the info's JSON names them at its top level).
    #[serde(flatten)]
    pub lifecycle: LifecycleConfig,
    /// Where run records and samples are written.
    pub runs_dir: PathBuf,
    /// The real-time measures taken at start-up.
    pub realtime: octotwin_core::realtime::RealtimeMeasures,
}

impl Default for NodeConfig {
    fn default() -> Self {
        NodeConfig {
            lifecycle: LifecycleConfig::default(),
            runs_dir: PathBuf::from("runs"),
            realtime: octotwin_core::realtime::RealtimeMeasures::default(),
        }
    }
}

enum Event {
    /// A state, with the instant its sample arrived.
    State(JointState, Instant),
    PlanQuery(Query),
    PlanPut(Vec<u8>),
    Info(Query),
    TwinGone,
    Alarm(ShadowAlarm),
    Stop(Query),
    Stream(StreamSetpoint),
}

/// Why a reset query failed.
enum ResetError {
    /// No twin answered (none reachable, or not yet announced).
    NoReply,
    /// A twin answered with an error, or the answer did not decode.
    Refused(String),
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
        lifecycle: Lifecycle::new(robot, &config.lifecycle),
        recorder,
        session: session.clone(),
        keys: keys.clone(),
        robot: robot.clone(),
        config: config.clone(),
        command,
        setpoint,
        realtime: false,
        rejected: rejected.clone(),
        handling: LatencyHistogram::default(),
    }));
    let inputs = Inputs::declare(session, keys, config, (&tx, &node), &rejected)?;
    drop(tx);
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Controller))
        .wait()
        .map_err(zerr("liveliness token"))?;
    tracing::info!(cell = keys.prefix(), runs_dir = %config.runs_dir.display(), "controller ready");
    event_loop(&node, &rx);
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
    _stream: Subscriber<()>,
    _stop: Queryable<()>,
    _alarms: Option<Subscriber<()>>,
    _twin_alive: Subscriber<()>,
    _info: Queryable<()>,
    _plan_put: Subscriber<()>,
    _plan_query: Queryable<()>,
    _state: Subscriber<()>,
}

impl Inputs {
    /// Declares, in this order, the state subscriber, the plan queryable and subscriber, the
    /// info queryable, the twin-liveliness subscriber, (when `stop_on` is set) the shadow
    /// alarm subscriber, the stop queryable and the setpoint-stream subscriber; each forwards its decoded input to `tx`, but for lockstep states,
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
        let _alarms = if config.lifecycle.stop_on.is_empty() {
            None
        } else {
            Some(declare_alarm_subscriber(session, keys, tx, rejected)?)
        };
        let _stop = forward(session, &keys.controller_stop(), tx, Event::Stop)?;
        let _stream = declare_stream_subscriber(session, keys, tx, rejected)?;
        Ok(Inputs {
            _stream,
            _stop,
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

/// Declares the subscriber that decodes streamed setpoints and sends each to `tx` (a
/// payload that does not decode is counted as rejected).
fn declare_stream_subscriber(
    session: &Session,
    keys: &Keys,
    tx: &Sender<Event>,
    rejected: &Arc<RejectCounter>,
) -> anyhow::Result<Subscriber<()>> {
    let (tx, rejected, key) = (tx.clone(), rejected.clone(), keys.controller_stream());
    session
        .declare_subscriber(keys.controller_stream())
        .callback(
            move |s| match StreamSetpoint::decode(&s.payload().to_bytes()) {
                Ok(sp) => {
                    let _ = tx.send(Event::Stream(sp));
                }
                Err(e) => rejected.reject(&key, &e),
            },
        )
        .wait()
        .map_err(zerr("stream subscriber"))
}

/// The setpoint publishers, both express: a lockstep cell's blocks on congestion (the cell
/// waits for its slowest subscriber anyway, as the twin's states do, and a recording of it
/// loses no setpoint: dropped ones split a bag's runs); a real-time cell's drops (a slow
/// observer must not stall the loop).
struct SetpointPublishers {
    lockstep: Publisher<'static>,
    realtime: Publisher<'static>,
    /// The same setpoints gathered for observers (`{p}/controller/setpoints`), by the same
    /// rule: blocking in lockstep, dropping in real time.
    lockstep_batch: SetpointBatcher,
    realtime_batch: SetpointBatcher,
}

/// The controller's setpoints gathered into batches for observers.
type SetpointBatcher = Batcher<Setpoint, SetpointBatch>;

impl SetpointPublishers {
    /// Publishes `sp` for the loop's observers and gathers it into their batch (each alone
    /// in real time).
    fn publish(&mut self, sp: Setpoint, realtime: bool) {
        let (single, batch) = if realtime {
            (&self.realtime, &mut self.realtime_batch)
        } else {
            (&self.lockstep, &mut self.lockstep_batch)
        };
        let _ = single.put(sp.encode()).wait();
        batch.push(sp, realtime);
    }
}

/// Declares the command publisher (express, real-time priority, blocking on congestion) and
/// the setpoint publishers.
fn declare_publishers(
    session: &Session,
    keys: &Keys,
) -> anyhow::Result<(Publisher<'static>, SetpointPublishers)> {
    let command = session
        .declare_publisher(keys.command())
        .encoding(JointCommand::encoding())
        .express(true)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr("command publisher"))?;
    let setpoint = |congestion| {
        session
            .declare_publisher(keys.setpoint())
            .encoding(Setpoint::encoding())
            .express(true)
            .congestion_control(congestion)
            .wait()
            .map_err(zerr("setpoint publisher"))
    };
    let batch = |congestion| -> anyhow::Result<SetpointBatcher> {
        let publisher = session
            .declare_publisher(keys.setpoints())
            .encoding(SetpointBatch::encoding())
            .congestion_control(congestion)
            .wait()
            .map_err(zerr("setpoint batch publisher"))?;
        Ok(Batcher::new(publisher, |setpoints| SetpointBatch {
            schema: SetpointBatch::VERSION,
            setpoints,
        }))
    };
    let setpoints = SetpointPublishers {
        lockstep: setpoint(CongestionControl::Block)?,
        realtime: setpoint(CongestionControl::Drop)?,
        lockstep_batch: batch(CongestionControl::Block)?,
        realtime_batch: batch(CongestionControl::Drop)?,
    };
    Ok((command, setpoints))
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

/// The lifecycle wired to Zenoh: its outputs published, its finished runs to the recorder.
struct Node {
    lifecycle: Lifecycle,
    /// Finished runs to the recorder thread.
    recorder: Sender<Finished>,
    session: Session,
    keys: Keys,
    robot: Robot,
    config: NodeConfig,
    command: Publisher<'static>,
    setpoint: SetpointPublishers,
    /// Whether the last state came from a real-time twin (which setpoint publisher).
    realtime: bool,
    rejected: Arc<RejectCounter>,
    /// Arrival of a state during a run to its command sent (and the setpoint), µs.
    handling: LatencyHistogram,
}

/// The loop thread: every event but lockstep states, until the channel closes; it wakes
/// when the run's timeout falls due.
fn event_loop(node: &Mutex<Node>, rx: &Receiver<Event>) {
    // Events taken out of the channel while looking for the newest state.
    let mut backlog = VecDeque::new();
    loop {
        // Lockstep states do not come through here: wake when the run's timeout falls due.
        let wait = lock(node)
            .lifecycle
            .deadline()
            .map_or(Duration::from_secs(3600), |due| {
                due.saturating_duration_since(Instant::now())
            });
        let event = match backlog
            .pop_front()
            .map(Ok)
            .unwrap_or_else(|| rx.recv_timeout(wait))
        {
            Ok(e) => Some(e),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => return,
        };
        lock(node).apply(|l| l.tick(Instant::now()));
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
                let reset = lock(node).admit(&bytes).reset;
                if let Some(reset) = reset {
                    start(node, &reset);
                }
            }
            Event::Info(query) => lock(node).info(&query),
            Event::TwinGone => lock(node).apply(Lifecycle::twin_gone),
            Event::Alarm(alarm) => lock(node).apply(|l| l.on_alarm(alarm)),
            Event::Stop(query) => lock(node).stop(&query),
            Event::Stream(sp) => lock(node).stream(&sp),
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
    let admission = lock(node).admit(&bytes);
    if admission.reply.accepted {
        octotwin_core::session::reply(query, &admission.reply);
    } else {
        octotwin_core::session::reply_err(query, &admission.reply);
    }
    if let Some(reset) = admission.reset {
        start(node, &reset);
    }
}

/// Starts an accepted plan: asks the twin for its reset (without holding the node) and
/// hands the answer to the lifecycle.
fn start(node: &Mutex<Node>, reset: &ResetRequest) {
    let (session, key, timeout) = {
        let n = lock(node);
        let timeout = Duration::from_secs_f64(n.config.lifecycle.twin_timeout);
        (n.session.clone(), n.keys.twin_reset(), timeout)
    };
    let has_state = || lock(node).lifecycle.has_state();
    let reply = reset_twin(&session, &key, reset, timeout, has_state);
    lock(node).reset_answer(reply);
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
    /// Feeds one input to the lifecycle and carries out what it asks.
    fn apply<R>(&mut self, input: impl FnOnce(&mut Lifecycle) -> R) -> R {
        let result = input(&mut self.lifecycle);
        self.carry_out();
        result
    }

    /// One (newest) state; its handling time is recorded while a run goes on.
    fn on_state(&mut self, state: JointState, arrived: Instant) {
        self.realtime = state.flags.contains(StateFlags::REALTIME);
        if self.apply(|l| l.on_state(state, Instant::now())) {
            self.handling.record(micros(arrived.elapsed()));
        }
    }

    /// The twin's answer to the reset; the handling time of a state acted on at once counts
    /// from here (the state's arrival was before the run).
    fn reset_answer(&mut self, reply: Result<ResetReply, String>) {
        let now = Instant::now();
        if self.apply(|l| l.reset_answer(reply, now)) {
            self.handling.record(micros(now.elapsed()));
        }
    }

    /// A plan's bytes: the lifecycle's verdict, a bad payload counted as rejected.
    fn admit(&mut self, bytes: &[u8]) -> Admission {
        let admission = self.apply(|l| l.admit(bytes));
        if let Some(e) = &admission.invalid {
            self.rejected.reject(&self.keys.plan(), e);
        }
        admission
    }

    /// A stop request by query: the lifecycle's answer, an error reply when nothing was
    /// stopped (or the request did not decode, counted as rejected).
    fn stop(&mut self, query: &Query) {
        let bytes = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let request = match StopRequest::decode(&bytes) {
            Ok(r) => r,
            Err(e) => {
                self.rejected.reject(&self.keys.controller_stop(), &e);
                let refused = octotwin_core::msg::StopReply {
                    schema: octotwin_core::msg::StopReply::VERSION,
                    run_id: 0,
                    stopped: false,
                    reason: Some(e.to_string()),
                };
                return octotwin_core::session::reply_err(query, &refused);
            }
        };
        let reply = self.apply(|l| l.stop_run(&request));
        if reply.stopped {
            octotwin_core::session::reply(query, &reply);
        } else {
            octotwin_core::session::reply_err(query, &reply);
        }
    }

    /// A streamed setpoint; a refused one is counted as a rejected payload.
    fn stream(&mut self, sp: &StreamSetpoint) {
        let now = Instant::now();
        if let Err(reason) = self.apply(|l| l.on_stream(sp, now)) {
            let kind = StreamSetpoint::KIND;
            let e = octotwin_core::DecodeError::Invalid { kind, reason };
            self.rejected.reject(&self.keys.controller_stream(), &e);
        }
    }

    /// Publishes the lifecycle's outputs in order and hands finished runs to the recorder.
    fn carry_out(&mut self) {
        for output in self.lifecycle.outputs() {
            match output {
                Output::Command(cmd) => {
                    if let Err(e) = self.command.put(cmd.encode()).wait() {
                        tracing::warn!("publishing command: {e}");
                    }
                }
                Output::Setpoint(sp) => self.setpoint.publish(sp, self.realtime),
                Output::Status(status) => {
                    // A run began or ended: the observers get its setpoints so far.
                    self.setpoint.lockstep_batch.flush();
                    octotwin_core::session::publish(
                        &self.session,
                        &self.keys.controller_status(),
                        &status,
                    );
                }
                Output::ActivePlan(plan) => {
                    octotwin_core::session::publish(
                        &self.session,
                        &self.keys.active_plan(),
                        &*plan,
                    );
                }
                Output::Finished(finished) => {
                    if let Err(mpsc::SendError(f)) = self.recorder.send(*finished) {
                        // The recorder is gone (it panicked): write here rather than lose it.
                        tracing::error!(
                            "recorder thread gone; writing run {} here",
                            f.run.plan.run_id
                        );
                        RecordWriter {
                            session: self.session.clone(),
                            keys: self.keys.clone(),
                            runs_dir: self.config.runs_dir.clone(),
                        }
                        .write(f);
                    }
                }
            }
        }
    }

    fn info(&self, query: &Query) {
        let config = octotwin_core::msg::ControllerInfo {
            node: serde_json::json!(self.config),
            gains: serde_json::json!(self.lifecycle.controllers().gains()),
            busy: self.lifecycle.busy(),
            runs: self.lifecycle.runs(),
            rejected: self.rejected.count(),
            handling: self.handling.spread(),
        };
        octotwin_core::session::reply_info(
            query,
            Component::Controller,
            &self.keys,
            &self.robot,
            &config,
        );
    }
}

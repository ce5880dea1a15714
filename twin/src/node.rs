//! The twin on Zenoh: lockstep or real-time loop, `reset` and `info` queryables, liveliness.
//!
//! Everything that arrives is decoded in Zenoh's callbacks. Queries are handed to the loop
//! thread through a channel. Commands in real time go through the same channel (the loop
//! applies the newest at its next tick); in lockstep, Zenoh's command callback steps the
//! simulation and publishes the next state itself, under the mutex that the loop thread
//! takes for its resets, info replies and republications: one thread hand-off fewer on the
//! lockstep round trip, and the order of publications is the order of the steps. While a
//! step runs and its state is published (blocking on congestion: a slow subscriber of the
//! state slows the twin, as it did before), that Zenoh receiving thread reads nothing else.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use octotwin_core::batch::Batcher;
use octotwin_core::codec::RejectCounter;
use octotwin_core::histogram::{LatencyHistogram, micros};
use octotwin_core::msg::{
    BATCH_IDLE, Clock, JointCommand, JointState, ResetRequest, StateBatch, TwinInfo, TwinNode,
    TwinStats,
};
use octotwin_core::realtime::{ThreadMark, ThreadSpan};
use octotwin_core::{Component, Keys, Message, Robot};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardUniform};

use crate::clock::{
    Lateness, LockstepCommand, Pending, lockstep_command, must_wait, next_deadline,
    realtime_command_applies, watchdog_expired,
};
use crate::sim::{Sim, StopCause};

enum Event {
    Command(JointCommand, Instant),
    Reset(Query),
    Info(Query),
}

/// Where Zenoh's command callback puts a valid command.
enum CommandSink {
    /// Real time: to the loop thread.
    Queue(Sender<Event>),
    /// Lockstep: step the twin here and publish its next state.
    Step(Arc<Mutex<Twin>>, Arc<Publisher<'static>>),
}

impl CommandSink {
    fn take(&self, cmd: JointCommand, arrived: Instant) {
        match self {
            CommandSink::Queue(tx) => {
                let _ = tx.send(Event::Command(cmd, arrived));
            }
            CommandSink::Step(twin, publisher) => {
                lock(twin).on_command(&cmd, arrived, |b| publish(publisher, b));
            }
        }
    }
}

/// The simulation and its node, shared by the loop thread and (in lockstep) the command
/// callback.
struct Twin {
    node: Node,
    sim: Sim,
    /// Lockstep: the last state published, waiting for its command.
    pending: Pending,
    /// The states gathered for observers.
    observers: StateBatcher,
}

/// The twin's states gathered into batches for observers (`{p}/twin/states`).
type StateBatcher = Batcher<JointState, StateBatch>;

/// The twin, whatever a thread that panicked while holding it left (its counters at worst).
fn lock(twin: &Mutex<Twin>) -> MutexGuard<'_, Twin> {
    twin.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn publish(publisher: &Publisher<'_>, bytes: &[u8]) {
    if let Err(e) = publisher.put(bytes).wait() {
        tracing::warn!("publishing state: {e}");
    }
}

/// Runs the twin until `max_steps` or until the process is stopped.
pub fn run(
    session: &Session,
    keys: &Keys,
    robot: &Robot,
    mut sim: Sim,
    config: &TwinNode,
) -> anyhow::Result<TwinStats> {
    let (tx, rx) = mpsc::channel();
    let rejected = Arc::new(RejectCounter::default());
    let dropped = Arc::new(AtomicU64::new(0));
    sim.set_realtime(config.clock == Clock::Realtime);
    let node = Node::new(keys, robot, config, rejected.clone(), dropped.clone());
    let publisher = Arc::new(declare_state_publisher(session, keys)?);
    let observers = Batcher::new(declare_batch_publisher(session, keys)?, |states| {
        StateBatch {
            schema: StateBatch::VERSION,
            states,
        }
    });
    let twin = Arc::new(Mutex::new(Twin {
        pending: Pending::new(Instant::now()),
        observers,
        node,
        sim,
    }));
    let sink = match config.clock {
        Clock::Lockstep => CommandSink::Step(twin.clone(), publisher.clone()),
        Clock::Realtime => CommandSink::Queue(tx.clone()),
    };
    let _commands =
        declare_command_subscriber(session, keys.command(), config, sink, rejected, dropped)?;
    let _reset = declare_event_queryable(
        session,
        keys.twin_reset(),
        tx.clone(),
        Event::Reset,
        "reset",
    )?;
    let _info = declare_event_queryable(
        session,
        keys.info(Component::Twin),
        tx.clone(),
        Event::Info,
        "info",
    )?;
    drop(tx);
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Twin))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring liveliness token: {e}"))?;
    tracing::info!(cell = keys.prefix(), clock = ?config.clock, "twin running");
    let publish = |bytes: &[u8]| publish(&publisher, bytes);
    match config.clock {
        Clock::Lockstep => lockstep(&twin, &rx, publish),
        Clock::Realtime => {
            let mut guard = lock(&twin);
            let Twin {
                node,
                sim,
                observers,
                ..
            } = &mut *guard;
            node.realtime(sim, &rx, publish, observers);
        }
    }
    let mut guard = lock(&twin);
    guard.observers.flush();
    guard.node.finish_stats();
    tracing::info!(stats = ?guard.node.stats, "twin stopped");
    Ok(guard.node.stats.clone())
}

/// Lockstep on the loop thread: publishes the first state, then answers resets and info
/// queries and republishes the pending state when no command has come for `republish`
/// (counted from the last publication, so that stale commands or queries cannot hold it
/// off); the command callback does the stepping.
fn lockstep(twin: &Mutex<Twin>, rx: &Receiver<Event>, publish: impl Fn(&[u8])) {
    {
        let mut t = lock(twin);
        let first = t.pending.state.is_empty().then(|| t.sim.state());
        if let Some(state) = &first {
            // Unless a command came first.
            t.pending.published(state.encode(), Instant::now());
        }
        publish(&t.pending.state);
        t.pending.published_at = Instant::now();
        if let Some(state) = first {
            t.observers.push(state, true);
        }
    }
    loop {
        let wait = {
            let t = lock(twin);
            if t.node.done(&t.sim) {
                break;
            }
            let now = Instant::now();
            let republish = t.pending.wait(now, t.node.config.republish);
            if t.observers.is_empty() {
                republish
            } else {
                republish.min(t.pending.wait(now, BATCH_IDLE))
            }
        };
        match rx.recv_timeout(wait) {
            Ok(Event::Command(cmd, arrived)) => lock(twin).on_command(&cmd, arrived, &publish),
            Ok(Event::Reset(query)) => lock(twin).on_reset(&query, &publish),
            Ok(Event::Info(query)) => {
                let mut t = lock(twin);
                let Twin { node, sim, .. } = &mut *t;
                node.info(sim, &query);
            }
            Err(RecvTimeoutError::Timeout) => {
                let mut t = lock(twin);
                t.republish_if_due(&publish);
                if t.pending.due(Instant::now(), BATCH_IDLE) {
                    t.observers.flush();
                }
            }
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
}

impl Twin {
    /// Lockstep: command k for the current step k is applied, one period integrated and
    /// state k + 1 published; any other is stale and counted. Nothing after `max_steps`.
    fn on_command(&mut self, cmd: &JointCommand, arrived: Instant, publish: impl Fn(&[u8])) {
        match lockstep_command(cmd.step, self.sim.step(), self.node.done(&self.sim)) {
            LockstepCommand::Done => return,
            LockstepCommand::Stale => {
                self.node.stats.stale_commands += 1;
                return;
            }
            LockstepCommand::Step => {}
        }
        let since = arrived.saturating_duration_since(self.pending.published_at);
        self.node.latencies.record(micros(since));
        self.sim.command(cmd);
        self.sim.advance();
        self.node.stats.steps += 1;
        let state = self.sim.state();
        let bytes = state.encode();
        publish(&bytes);
        if let Some(period) = self.pending.stepped(bytes, Instant::now()) {
            self.node.periods.record(micros(period));
        }
        self.observers.push(state, false);
    }

    /// Lockstep: a reset query; a reset that changed the state publishes the new one.
    fn on_reset(&mut self, query: &Query, publish: impl Fn(&[u8])) {
        if self.node.reset(&mut self.sim, query) {
            let state = self.sim.state();
            let bytes = state.encode();
            publish(&bytes);
            self.pending.published(bytes, Instant::now());
            self.observers.push(state, true);
        }
    }

    /// Lockstep: republishes the pending state if no publication for `republish`, to the
    /// observers too (alone: an observer that joined an idle twin sees where it is).
    fn republish_if_due(&mut self, publish: impl Fn(&[u8])) {
        if self.pending.due(Instant::now(), self.node.config.republish) {
            self.node.stats.republished += 1;
            publish(&self.pending.state);
            self.pending.republished(Instant::now());
            if let Ok(state) = JointState::decode(&self.pending.state) {
                self.observers.push(state, true);
            }
        }
    }
}

/// Declares the command subscriber on `key`: decodes each command in Zenoh's callback,
/// counts undecodable ones in `rejected`, drops the `drop_commands` fraction of the valid
/// ones (counted in `dropped`) and gives the rest to `sink` with their arrival instant.
fn declare_command_subscriber(
    session: &Session,
    key: String,
    config: &TwinNode,
    sink: CommandSink,
    rejected: Arc<RejectCounter>,
    dropped: Arc<AtomicU64>,
) -> anyhow::Result<Subscriber<()>> {
    let drop_rate = config.drop_commands;
    let lossy = std::sync::Mutex::new(ChaCha8Rng::seed_from_u64(config.drop_seed));
    let reject_key = key.clone();
    session
        .declare_subscriber(&key)
        .callback(move |sample| {
            let arrived = Instant::now();
            match JointCommand::decode(&sample.payload().to_bytes()) {
                // Injected loss of valid commands (garbage stays counted as rejected).
                Ok(_)
                    if drop_rate > 0.0
                        && lossy.lock().map_or(1.0, |mut rng| {
                            Distribution::<f64>::sample(&StandardUniform, &mut *rng)
                        }) < drop_rate =>
                {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
                Ok(cmd) => sink.take(cmd, arrived),
                Err(e) => rejected.reject(&reject_key, &e),
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring command subscriber: {e}"))
}

/// Declares a queryable on `key` that hands each query to the loop as `event(query)`;
/// `what` names it in the error.
fn declare_event_queryable(
    session: &Session,
    key: String,
    tx: Sender<Event>,
    event: fn(Query) -> Event,
    what: &str,
) -> anyhow::Result<Queryable<()>> {
    session
        .declare_queryable(key)
        .callback(move |q| {
            let _ = tx.send(event(q));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring {what} queryable: {e}"))
}

/// Declares the observers' batch publisher: default priority (below the states the loop
/// waits for), blocking on congestion so that a recorder loses no state.
fn declare_batch_publisher(session: &Session, keys: &Keys) -> anyhow::Result<Publisher<'static>> {
    session
        .declare_publisher(keys.twin_states())
        .encoding(StateBatch::encoding())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the state batch publisher: {e}"))
}

/// Declares the state publisher: express, real-time priority, blocking on congestion so no
/// state is dropped.
fn declare_state_publisher(session: &Session, keys: &Keys) -> anyhow::Result<Publisher<'static>> {
    session
        .declare_publisher(keys.twin_state())
        .encoding(octotwin_core::msg::JointState::encoding())
        .express(true)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring state publisher: {e}"))
}

struct Node {
    keys: Keys,
    robot: Robot,
    config: TwinNode,
    rejected: Arc<RejectCounter>,
    dropped: Arc<AtomicU64>,
    stats: TwinStats,
    latencies: LatencyHistogram,
    periods: LatencyHistogram,
    stages: Stages,
    /// Real time: when the loop began and its period, s (for the real-time factor).
    started: Option<(Instant, f64)>,
}

/// Real time: where each period's time goes, stage by stage.
#[derive(Default)]
struct Stages {
    ready_late: LatencyHistogram,
    compute: LatencyHistogram,
    publish: LatencyHistogram,
}

impl Node {
    /// A node with its counters at zero and its histograms empty.
    fn new(
        keys: &Keys,
        robot: &Robot,
        config: &TwinNode,
        rejected: Arc<RejectCounter>,
        dropped: Arc<AtomicU64>,
    ) -> Self {
        Node {
            keys: keys.clone(),
            robot: robot.clone(),
            config: config.clone(),
            rejected,
            dropped,
            stats: TwinStats::default(),
            latencies: LatencyHistogram::default(),
            periods: LatencyHistogram::default(),
            stages: Stages::default(),
            started: None,
        }
    }

    fn done(&self, sim: &Sim) -> bool {
        self.config.max_steps.is_some_and(|n| self.stats.steps >= n) && sim.step() > 0
    }

    fn realtime(
        &mut self,
        sim: &mut Sim,
        rx: &Receiver<Event>,
        publish: impl Fn(&[u8]),
        observers: &mut StateBatcher,
    ) {
        let period = Duration::from_secs_f64(self.config_period(sim));
        let first = sim.state();
        publish(&first.encode());
        observers.push(first, true);
        // Publication instants of the last two states: a command answers the state published
        // one tick ago (it arrived while the twin slept) and is applied from this tick on.
        let mut published = [(sim.step(), Instant::now()); 2];
        let mut last_command_step = sim.step();
        self.started = Some((Instant::now(), period.as_secs_f64()));
        let mut deadline = Instant::now() + period;
        while !self.done(sim) {
            let mut fresh = self.take_events(sim, rx, &published, &mut last_command_step);
            if must_wait(
                self.config.paced,
                sim.enabled(),
                sim.step(),
                last_command_step,
            ) {
                fresh = self.await_command(sim, rx, &published, &mut last_command_step);
            }
            match (sim.enabled(), fresh) {
                (false, _) => self.stats.idle_periods += 1,
                (true, true) => self.stats.fresh_commands += 1,
                (true, false) => self.stats.missed_commands += 1,
            }
            self.watchdog(sim, last_command_step);
            let began = ThreadMark::now();
            sim.advance();
            self.stats.steps += 1;
            let state = sim.state();
            let bytes = state.encode();
            let computed = ThreadMark::now();
            sleep_until(deadline, self.config.spin);
            let woke = ThreadMark::now();
            publish(&bytes);
            let done = ThreadMark::now();
            let now = done.at();
            self.record_stages(
                computed.since(&began),
                done.since(&woke),
                woke.at(),
                deadline,
            );
            self.periods.record(micros(now - published[1].1));
            published = [published[1], (sim.step(), now)];
            deadline = self.next_deadline(deadline, now, period);
            // After the loop's own publication: the observers' copy, alone (no waiting).
            observers.push(state, true);
        }
    }

    /// Real time: the deadline after one at `deadline` whose state went out at `now`. A
    /// period over half a period late is a deadline miss in the hard mode (caught up, unless
    /// ten periods behind: then resynchronised rather than burst) and a stall absorbed in
    /// the paced mode (always resynchronised: simulated time stretches).
    fn next_deadline(&mut self, deadline: Instant, now: Instant, period: Duration) -> Instant {
        let (next, lateness) = next_deadline(deadline, now, period, self.config.paced);
        match lateness {
            Lateness::OnTime => {}
            Lateness::Stalled => {
                self.stats.paced_stalls += 1;
                self.stats.paced_stretch_us += micros(now - deadline);
            }
            Lateness::Missed | Lateness::MissedResync => self.stats.deadline_misses += 1,
        }
        next
    }

    /// Real time: a protective stop when the drives are on and the last command is older
    /// than `watchdog_periods` (the paced mode has its own, wall-clock watchdog).
    fn watchdog(&mut self, sim: &mut Sim, last_command_step: u64) {
        let (paced, limit) = (self.config.paced, self.config.watchdog_periods);
        if watchdog_expired(paced, sim.enabled(), sim.step(), last_command_step, limit) {
            let age = sim.step() - last_command_step;
            self.stats.watchdog_stops += 1;
            tracing::warn!(age_periods = age, "command watchdog expired");
            sim.protective_stop(StopCause::Watchdog);
        }
    }

    /// Paced: waits for the command that answers the last state published, serving resets
    /// and info queries meanwhile; returns whether it came. None within `paced_timeout`
    /// means the controller is gone: a protective stop.
    fn await_command(
        &mut self,
        sim: &mut Sim,
        rx: &Receiver<Event>,
        published: &[(u64, Instant); 2],
        last_command_step: &mut u64,
    ) -> bool {
        let until = Instant::now() + self.config.paced_timeout;
        let mut applied = false;
        while sim.enabled() && *last_command_step < sim.step() {
            let event = until
                .checked_duration_since(Instant::now())
                .ok_or(RecvTimeoutError::Timeout)
                .and_then(|wait| rx.recv_timeout(wait));
            let Ok(event) = event else {
                self.stats.watchdog_stops += 1;
                tracing::warn!(timeout = ?self.config.paced_timeout, "no command: paced watchdog expired");
                sim.protective_stop(StopCause::Watchdog);
                return false;
            };
            applied |= self.on_event(sim, event, published, last_command_step);
        }
        applied
    }

    /// Real time: takes everything that arrived during the period; returns whether a new
    /// command was applied.
    fn take_events(
        &mut self,
        sim: &mut Sim,
        rx: &Receiver<Event>,
        published: &[(u64, Instant); 2],
        last_command_step: &mut u64,
    ) -> bool {
        let mut fresh = false;
        while let Ok(event) = rx.try_recv() {
            fresh |= self.on_event(sim, event, published, last_command_step);
        }
        fresh
    }

    /// Real time: one event; returns whether it was a command that was applied. The newest
    /// command wins: one older than the last applied, or for a state not yet published, is
    /// not applied.
    fn on_event(
        &mut self,
        sim: &mut Sim,
        event: Event,
        published: &[(u64, Instant); 2],
        last_command_step: &mut u64,
    ) -> bool {
        match event {
            Event::Command(cmd, arrived) => {
                if !realtime_command_applies(cmd.step, sim.step(), *last_command_step) {
                    self.stats.stale_commands += 1;
                    return false;
                }
                if let Some((_, at)) = published.iter().find(|(k, _)| *k == cmd.step) {
                    self.latencies
                        .record(micros(arrived.saturating_duration_since(*at)));
                }
                *last_command_step = (*last_command_step).max(cmd.step);
                sim.command(&cmd);
                true
            }
            Event::Reset(query) => {
                if self.reset(sim, &query) {
                    *last_command_step = sim.step();
                }
                false
            }
            Event::Info(query) => {
                self.info(sim, &query);
                false
            }
        }
    }

    /// Real time: the stage times of one period — its step and encoding, the instant the
    /// loop was ready to publish (late: it woke late, or the step overran), its publication —
    /// and where a stall's time went.
    fn record_stages(
        &mut self,
        compute: ThreadSpan,
        publish: ThreadSpan,
        ready: Instant,
        deadline: Instant,
    ) {
        self.stages.compute.record(micros(compute.wall));
        let late = ready.saturating_duration_since(deadline);
        self.stages.ready_late.record(micros(late));
        self.stages.publish.record(micros(publish.wall));
        if compute.wall + publish.wall > Duration::from_millis(1) {
            let s = &mut self.stats;
            s.busy_stalls += 1;
            s.busy_stall_wall_us += micros(compute.wall + publish.wall);
            s.busy_stall_cpu_us += micros(compute.cpu + publish.cpu);
            s.busy_stall_blocked += compute.blocked + publish.blocked;
            s.busy_stall_preempted += compute.preempted + publish.preempted;
        }
    }

    fn config_period(&self, sim: &Sim) -> f64 {
        sim.plant().config().substep * sim.substeps() as f64
    }

    /// Handles a reset query; returns whether the state changed.
    fn reset(&mut self, sim: &mut Sim, query: &Query) -> bool {
        let bytes = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let result = if bytes.is_empty() {
            Ok(ResetRequest {
                schema: ResetRequest::VERSION,
                ..ResetRequest::default()
            })
        } else {
            ResetRequest::decode(&bytes).map_err(|e| {
                self.rejected.reject(query.key_expr().as_str(), &e);
                e.to_string()
            })
        };
        let reply = result.and_then(|req| sim.reset(&req));
        let changed = reply.is_ok();
        self.stats.resets += u64::from(changed);
        match reply {
            Ok(r) => {
                tracing::info!(step = r.step, q = ?r.q, payload = ?r.payload, "reset");
                octotwin_core::session::reply(query, &r);
            }
            Err(reason) => {
                tracing::warn!("reset refused: {reason}");
                if let Err(e) = query.reply_err(reason).wait() {
                    tracing::warn!("replying to reset: {e}");
                }
            }
        }
        changed
    }

    fn info(&mut self, sim: &Sim, query: &Query) {
        self.finish_stats();
        let plant = sim.plant().config();
        let config = TwinInfo {
            node: self.config.clone(),
            period: self.config_period(sim),
            substep: plant.substep,
            friction: serde_json::json!(plant.friction),
            payload: sim.plant().payload,
            requested_payload: sim.requested_payload(),
            perturbation: serde_json::json!(sim.perturbation()),
            faults: serde_json::json!(sim.faults()),
            step: sim.step(),
            stats: self.stats.clone(),
        };
        octotwin_core::session::reply_info(
            query,
            Component::Twin,
            &self.keys,
            &self.robot,
            &config,
        );
    }

    fn finish_stats(&mut self) {
        self.stats.rejected = self.rejected.count();
        self.stats.dropped_commands = self.dropped.load(Ordering::Relaxed);
        let s = &mut self.stats;
        if let Some((started, period)) = self.started {
            s.realtime_factor = s.steps as f64 * period / started.elapsed().as_secs_f64();
        }
        (s.latency_p50_us, s.latency_p99_us, s.latency_max_us) = self.latencies.summary();
        (s.period_p50_us, s.period_p99_us, s.period_max_us) = self.periods.summary();
        let t = &self.stages;
        (
            s.ready_late_p50_us,
            s.ready_late_p99_us,
            s.ready_late_max_us,
        ) = t.ready_late.summary();
        (s.compute_p50_us, s.compute_p99_us, s.compute_max_us) = t.compute.summary();
        (s.publish_p50_us, s.publish_p99_us, s.publish_max_us) = t.publish.summary();
    }
}

/// Sleeps until `deadline`: the OS sleep for all but the last `spin`, then a spin, so the
/// period jitter stays below the scheduler's wake-up latency.
fn sleep_until(deadline: Instant, spin: Duration) {
    let now = Instant::now();
    if deadline > now + spin {
        std::thread::sleep(deadline - now - spin);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

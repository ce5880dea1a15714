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

use octotwin_core::codec::RejectCounter;
use octotwin_core::histogram::{LatencyHistogram, micros};
use octotwin_core::msg::{Clock, JointCommand, ResetRequest, TwinInfo, TwinNode, TwinStats};
use octotwin_core::realtime::{ThreadMark, ThreadSpan};
use octotwin_core::{Component, Keys, Message, Robot};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardUniform};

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
    /// Lockstep: the last state published, when, and whether right after a command (loop
    /// periods are measured only between two such states, not across idle gaps).
    pending: Vec<u8>,
    published_at: Instant,
    streaming: bool,
}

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
    let twin = Arc::new(Mutex::new(Twin {
        pending: Vec::new(),
        published_at: Instant::now(),
        streaming: false,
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
            let Twin { node, sim, .. } = &mut *guard;
            node.realtime(sim, &rx, publish);
        }
    }
    let mut guard = lock(&twin);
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
        if t.pending.is_empty() {
            t.pending = t.sim.state().encode(); // unless a command came first
        }
        publish(&t.pending);
        t.published_at = Instant::now();
    }
    loop {
        let wait = {
            let t = lock(twin);
            if t.node.done(&t.sim) {
                break;
            }
            let republish = t.node.config.republish;
            republish.saturating_sub(t.published_at.elapsed())
        };
        match rx.recv_timeout(wait) {
            Ok(Event::Command(cmd, arrived)) => lock(twin).on_command(&cmd, arrived, &publish),
            Ok(Event::Reset(query)) => lock(twin).on_reset(&query, &publish),
            Ok(Event::Info(query)) => {
                let mut t = lock(twin);
                let Twin { node, sim, .. } = &mut *t;
                node.info(sim, &query);
            }
            Err(RecvTimeoutError::Timeout) => lock(twin).republish_if_due(&publish),
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
}

impl Twin {
    /// Lockstep: command k for the current step k is applied, one period integrated and
    /// state k + 1 published; any other is stale and counted. Nothing after `max_steps`.
    fn on_command(&mut self, cmd: &JointCommand, arrived: Instant, publish: impl Fn(&[u8])) {
        if self.node.done(&self.sim) {
            return;
        }
        if cmd.step != self.sim.step() {
            self.node.stats.stale_commands += 1;
            return;
        }
        let since = arrived.saturating_duration_since(self.published_at);
        self.node.latencies.record(micros(since));
        self.sim.command(cmd);
        self.sim.advance();
        self.node.stats.steps += 1;
        self.pending = self.sim.state().encode();
        publish(&self.pending);
        let now = Instant::now();
        if self.streaming {
            self.node.periods.record(micros(now - self.published_at));
        }
        (self.published_at, self.streaming) = (now, true);
    }

    /// Lockstep: a reset query; a reset that changed the state publishes the new one.
    fn on_reset(&mut self, query: &Query, publish: impl Fn(&[u8])) {
        if self.node.reset(&mut self.sim, query) {
            self.pending = self.sim.state().encode();
            publish(&self.pending);
            (self.published_at, self.streaming) = (Instant::now(), false);
        }
    }

    /// Lockstep: republishes the pending state if no publication for `republish`.
    fn republish_if_due(&mut self, publish: impl Fn(&[u8])) {
        if self.published_at.elapsed() >= self.node.config.republish {
            self.node.stats.republished += 1;
            publish(&self.pending);
            (self.published_at, self.streaming) = (Instant::now(), false);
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
        }
    }

    fn done(&self, sim: &Sim) -> bool {
        self.config.max_steps.is_some_and(|n| self.stats.steps >= n) && sim.step() > 0
    }

    fn realtime(&mut self, sim: &mut Sim, rx: &Receiver<Event>, publish: impl Fn(&[u8])) {
        let period = Duration::from_secs_f64(self.config_period(sim));
        publish(&sim.state().encode());
        // Publication instants of the last two states: a command answers the state published
        // one tick ago (it arrived while the twin slept) and is applied from this tick on.
        let mut published = [(sim.step(), Instant::now()); 2];
        let mut last_command_step = sim.step();
        let mut deadline = Instant::now() + period;
        while !self.done(sim) {
            let fresh = self.take_events(sim, rx, &published, &mut last_command_step);
            match (sim.enabled(), fresh) {
                (false, _) => self.stats.idle_periods += 1,
                (true, true) => self.stats.fresh_commands += 1,
                (true, false) => self.stats.missed_commands += 1,
            }
            let age = sim.step().saturating_sub(last_command_step);
            if sim.enabled() && age > self.config.watchdog_periods {
                self.stats.watchdog_stops += 1;
                tracing::warn!(age_periods = age, "command watchdog expired");
                sim.protective_stop(StopCause::Watchdog);
            }
            let began = ThreadMark::now();
            sim.advance();
            self.stats.steps += 1;
            let state = sim.state().encode();
            let computed = ThreadMark::now();
            sleep_until(deadline, self.config.spin);
            let woke = ThreadMark::now();
            publish(&state);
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
            if now > deadline + period / 2 {
                self.stats.deadline_misses += 1;
                if now > deadline + 10 * period {
                    deadline = now; // far behind: resynchronise, do not burst
                }
            }
            deadline += period;
        }
    }

    /// Real time: takes everything that arrived during the period; returns whether a new
    /// command was applied. The newest command wins: one older than the last applied, or
    /// for a state not yet published, is not applied.
    fn take_events(
        &mut self,
        sim: &mut Sim,
        rx: &Receiver<Event>,
        published: &[(u64, Instant); 2],
        last_command_step: &mut u64,
    ) -> bool {
        let mut fresh = false;
        while let Ok(event) = rx.try_recv() {
            match event {
                Event::Command(cmd, arrived) => {
                    if cmd.step > sim.step() || cmd.step < *last_command_step {
                        self.stats.stale_commands += 1;
                        continue;
                    }
                    if let Some((_, at)) = published.iter().find(|(k, _)| *k == cmd.step) {
                        self.latencies
                            .record(micros(arrived.saturating_duration_since(*at)));
                    }
                    *last_command_step = (*last_command_step).max(cmd.step);
                    sim.command(&cmd);
                    fresh = true;
                }
                Event::Reset(query) => {
                    if self.reset(sim, &query) {
                        *last_command_step = sim.step();
                    }
                }
                Event::Info(query) => self.info(sim, &query),
            }
        }
        fresh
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

//! The twin on Zenoh: lockstep or real-time loop, `reset` and `info` queryables, liveliness.
//!
//! Everything that arrives (commands, queries) is decoded in Zenoh's callbacks and handed to
//! the loop thread through one channel, so the simulation state has a single owner and a
//! blocking receive wakes the loop as soon as a command lands.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, TryRecvError};
use std::time::{Duration, Instant};

use octotwin::codec::RejectCounter;
use octotwin::histogram::{LatencyHistogram, micros};
use octotwin::msg::{Clock, JointCommand, ResetRequest, TwinInfo, TwinNode, TwinStats};
use octotwin::realtime::{ThreadMark, ThreadSpan};
use octotwin::{Component, Keys, Message, Robot};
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

    let _commands = declare_command_subscriber(
        session,
        keys.command(),
        config,
        tx.clone(),
        rejected.clone(),
        dropped.clone(),
    )?;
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
    let publisher = declare_state_publisher(session, keys)?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Twin))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring liveliness token: {e}"))?;

    let mut node = Node::new(keys, robot, config, rejected, dropped);
    sim.set_realtime(config.clock == Clock::Realtime);
    tracing::info!(cell = keys.prefix(), clock = ?config.clock, "twin running");
    let publish = |bytes: &[u8]| {
        if let Err(e) = publisher.put(bytes).wait() {
            tracing::warn!("publishing state: {e}");
        }
    };
    match config.clock {
        Clock::Lockstep => node.lockstep(&mut sim, &rx, publish),
        Clock::Realtime => node.realtime(&mut sim, &rx, publish),
    }
    node.finish_stats();
    tracing::info!(stats = ?node.stats, "twin stopped");
    Ok(node.stats)
}

/// Declares the command subscriber on `key`: decodes each command in Zenoh's callback,
/// counts undecodable ones in `rejected`, drops the `drop_commands` fraction of the valid
/// ones (counted in `dropped`) and hands the rest to the loop with their arrival instant.
fn declare_command_subscriber(
    session: &Session,
    key: String,
    config: &TwinNode,
    tx: Sender<Event>,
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
                Ok(cmd) => {
                    let _ = tx.send(Event::Command(cmd, arrived));
                }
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
        .encoding(octotwin::msg::JointState::encoding())
        .express(true)
        .priority(Priority::RealTime)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring state publisher: {e}"))
}

struct Node<'a> {
    keys: &'a Keys,
    robot: &'a Robot,
    config: &'a TwinNode,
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

impl<'a> Node<'a> {
    /// A node with its counters at zero and its histograms empty.
    fn new(
        keys: &'a Keys,
        robot: &'a Robot,
        config: &'a TwinNode,
        rejected: Arc<RejectCounter>,
        dropped: Arc<AtomicU64>,
    ) -> Self {
        Node {
            keys,
            robot,
            config,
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

    fn lockstep(&mut self, sim: &mut Sim, rx: &Receiver<Event>, publish: impl Fn(&[u8])) {
        let mut pending = sim.state().encode();
        publish(&pending);
        let mut published_at = Instant::now();
        // Whether the last state was published right after a command (loop periods are
        // measured only between two such states, not across idle gaps).
        let mut streaming = false;
        while !self.done(sim) {
            // Counted from the last publication, so that stale commands or info queries
            // arriving more often than `republish` cannot hold the republication off; when
            // it is due, what is already queued (command k, perhaps) is taken first.
            let wait = self.config.republish.saturating_sub(published_at.elapsed());
            let event = match wait.is_zero() {
                true => rx.try_recv().map_err(|e| match e {
                    TryRecvError::Empty => RecvTimeoutError::Timeout,
                    TryRecvError::Disconnected => RecvTimeoutError::Disconnected,
                }),
                false => rx.recv_timeout(wait),
            };
            match event {
                Ok(Event::Command(cmd, arrived)) if cmd.step == sim.step() => {
                    self.latencies
                        .record(micros(arrived.saturating_duration_since(published_at)));
                    sim.command(&cmd);
                    sim.advance();
                    self.stats.steps += 1;
                    pending = sim.state().encode();
                    publish(&pending);
                    let now = Instant::now();
                    if streaming {
                        self.periods.record(micros(now - published_at));
                    }
                    (published_at, streaming) = (now, true);
                }
                Ok(Event::Command(..)) => self.stats.stale_commands += 1,
                Ok(Event::Reset(query)) => {
                    if self.reset(sim, &query) {
                        pending = sim.state().encode();
                        publish(&pending);
                        (published_at, streaming) = (Instant::now(), false);
                    }
                }
                Ok(Event::Info(query)) => self.info(sim, &query),
                Err(RecvTimeoutError::Timeout) => {
                    self.stats.republished += 1;
                    publish(&pending);
                    (published_at, streaming) = (Instant::now(), false);
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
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
                schema: octotwin::SCHEMA_VERSION,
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
                octotwin::session::reply(query, &r);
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
        octotwin::session::reply_info(query, Component::Twin, self.keys, self.robot, &config);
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

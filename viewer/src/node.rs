//! The viewer on Zenoh: subscribes to the whole cell, queues what arrives and logs it into
//! its sinks: the rerun bridge, the MCAP recorder, or both.
//!
//! Callbacks only copy bytes into a bounded queue, so a slow sink never stalls the robot's
//! loop; if the queue is ever full the message is dropped and counted, and the count is
//! logged (it has not happened at lockstep full speed on this machine: see docs/viewer.md).
//! When it stops (a signal, or the watched component gone) it undeclares its callbacks and
//! logs what they had queued before finishing the recordings.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::time::Duration;

use octotwin_core::codec::RejectCounter;
use octotwin_core::msg::{
    JointState, OptimizerStatus, Plan, RunRecord, Setpoint, SetpointBatch, ShadowAlarm,
    ShadowResidual, StateBatch,
};
use octotwin_core::{Component, Keys, Message, Robot};
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::bag::McapRecorder;
use crate::bridge::Bridge;

/// Capacity of the queue between Zenoh's callbacks and the logger.
const QUEUE: usize = 200_000;

enum Event {
    States(Vec<u8>),
    Setpoints(Vec<u8>),
    Plan(Vec<u8>),
    Record(Vec<u8>),
    Status(Vec<u8>),
    Residual(Vec<u8>),
    Alarm(Vec<u8>),
    Info(Query),
    Exit,
}

pub use octotwin_core::msg::ViewerStats;

/// How the viewer runs and what its info reports besides its counters.
pub struct Options {
    /// Set (by a signal handler) to stop and finish the recording.
    pub stop: Arc<AtomicBool>,
    /// Also stop when this component's liveliness token disappears.
    pub exit_with: Option<Component>,
    /// The served web viewer (`--serve-web`).
    pub web: Option<WebStatus>,
}

/// Where the viewer logs the cell: rerun (a file, a viewer or the served web viewer), an
/// MCAP file, or both.
pub struct Sinks {
    /// The rerun bridge.
    pub rerun: Option<Bridge>,
    /// The MCAP recorder (`--save-mcap`).
    pub mcap: Option<McapRecorder>,
    /// Control period of the twin, s (a setpoint's step to its state's time).
    pub period: f64,
}

impl Sinks {
    /// States logged once each (a republished one is not counted again): the rerun
    /// bridge's count, or the MCAP recorder's without one.
    fn logged_states(&self) -> u64 {
        match (&self.rerun, &self.mcap) {
            (Some(bridge), _) => bridge.logged_states,
            (None, Some(mcap)) => mcap.joint_states,
            (None, None) => 0,
        }
    }
}

/// The served web viewer, as the info reports it.
pub struct WebStatus {
    /// The page's address, reported as `web_viewer_url`.
    pub url: String,
    /// Data chunks dropped from the stream while browsers read slowly (`web_stream_dropped`).
    pub dropped: Arc<AtomicU64>,
}

/// Logs the cell's traffic into `sinks` until `options.stop` is set or, with `exit_with`,
/// until that component's liveliness token disappears. An MCAP write that fails (a full
/// disk) stops the viewer: the error, naming the file, is returned.
pub fn run(
    session: &Session,
    keys: &Keys,
    robot: &Robot,
    sinks: Sinks,
    options: Options,
) -> anyhow::Result<ViewerStats> {
    let Options {
        stop,
        exit_with,
        web,
    } = options;
    let (tx, rx) = mpsc::sync_channel(QUEUE);
    let dropped = Arc::new(AtomicU64::new(0));
    let subs = subscribe_cell(session, keys, &tx, &dropped)?;
    let info = serve_info(session, keys, &tx, &dropped)?;
    let exit = exit_with
        .map(|component| watch_exit(session, keys, component, &tx))
        .transpose()?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Viewer))
        .wait()
        .map_err(|e| anyhow::anyhow!("liveliness token: {e}"))?;
    drop(tx);
    tracing::info!(cell = keys.prefix(), "viewer logging");
    let mut logger = CellLogger {
        keys,
        robot,
        sinks,
        failed: None,
        web,
        dropped,
        rejected: RejectCounter::default(),
        reported_drops: 0,
    };
    logger.log_until_stopped(&rx, &stop);
    // What arrived before the stop is recorded: nothing more is queued once the callbacks
    // are gone, then the queue is logged to its end.
    drop((subs, info, exit));
    logger.drain(&rx);
    logger.finish()
}

/// Subscribes to the cell's topics; each callback queues its payload on `tx`, or counts it
/// in `dropped` if the queue is full.
fn subscribe_cell(
    session: &Session,
    keys: &Keys,
    tx: &SyncSender<Event>,
    dropped: &Arc<AtomicU64>,
) -> anyhow::Result<[Subscriber<()>; 7]> {
    let subscribe = |key: String, wrap: fn(Vec<u8>) -> Event| {
        let (tx, dropped): (SyncSender<Event>, _) = (tx.clone(), dropped.clone());
        session
            .declare_subscriber(key.clone())
            .callback(move |s| {
                if tx
                    .try_send(wrap(s.payload().to_bytes().into_owned()))
                    .is_err()
                {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
    };
    Ok([
        // The batches, not the single messages the loop closes on: one delivery in
        // PER_BATCH periods (octotwin_core::batch).
        subscribe(keys.twin_states(), Event::States)?,
        subscribe(keys.setpoints(), Event::Setpoints)?,
        subscribe(keys.active_plan(), Event::Plan)?,
        subscribe(keys.run_records(), Event::Record)?,
        subscribe(keys.optimizer_status(), Event::Status)?,
        subscribe(keys.shadow_residual(), Event::Residual)?,
        subscribe(keys.shadow_alarm(), Event::Alarm)?,
    ])
}

/// Declares the viewer's info queryable; queries are queued on `tx`, or counted in
/// `dropped` if the queue is full.
fn serve_info(
    session: &Session,
    keys: &Keys,
    tx: &SyncSender<Event>,
    dropped: &Arc<AtomicU64>,
) -> anyhow::Result<Queryable<()>> {
    let (tx, dropped) = (tx.clone(), dropped.clone());
    session
        .declare_queryable(keys.info(Component::Viewer))
        .callback(move |q| {
            if tx.try_send(Event::Info(q)).is_err() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("info queryable: {e}"))
}

/// Watches `component`'s liveliness token and queues [`Event::Exit`] on `tx` (blocking if
/// the queue is full) when it disappears.
fn watch_exit(
    session: &Session,
    keys: &Keys,
    component: Component,
    tx: &SyncSender<Event>,
) -> anyhow::Result<Subscriber<()>> {
    let tx = tx.clone();
    session
        .liveliness()
        .declare_subscriber(keys.alive(component))
        .callback(move |s| {
            if s.kind() == SampleKind::Delete {
                let _ = tx.send(Event::Exit);
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("liveliness subscriber: {e}"))
}

/// What the logging loop shares: the sinks it logs into and the counters it reports.
struct CellLogger<'a> {
    keys: &'a Keys,
    robot: &'a Robot,
    sinks: Sinks,
    /// The MCAP write that failed, which stopped the logging.
    failed: Option<anyhow::Error>,
    web: Option<WebStatus>,
    /// Messages and queries the callbacks dropped because the queue was full.
    dropped: Arc<AtomicU64>,
    rejected: RejectCounter,
    /// The `dropped` count last warned about.
    reported_drops: u64,
}

impl CellLogger<'_> {
    /// Logs the queued events until `stop` is set, the queue disconnects or an
    /// [`Event::Exit`] arrives, warning after each event if more messages were dropped.
    fn log_until_stopped(&mut self, rx: &Receiver<Event>, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            let event = match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(e) => e,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            };
            if self.handle(event).is_break() {
                break;
            }
            self.warn_new_drops();
        }
    }

    /// Logs what is left in the queue (the callbacks are undeclared), unless a write failed.
    fn drain(&mut self, rx: &Receiver<Event>) {
        while self.failed.is_none()
            && let Ok(event) = rx.try_recv()
        {
            if !matches!(event, Event::Exit) && self.handle(event).is_break() {
                break;
            }
        }
    }

    /// Decodes one event and logs it into the sinks (or answers the info query), warning
    /// if the rerun bridge fails; breaks on [`Event::Exit`] and on a failed MCAP write.
    fn handle(&mut self, event: Event) -> ControlFlow<()> {
        let (keys, rejected) = (self.keys, &self.rejected);
        let decoded = match event {
            Event::States(b) => {
                let batch = decode::<StateBatch>(&b, &keys.twin_states(), rejected);
                let states = batch.into_iter().flat_map(|b| b.states);
                return self.log_all(states.map(Decoded::State));
            }
            Event::Setpoints(b) => {
                let batch = decode::<SetpointBatch>(&b, &keys.setpoints(), rejected);
                let setpoints = batch.into_iter().flat_map(|b| b.setpoints);
                return self.log_all(setpoints.map(Decoded::Setpoint));
            }
            Event::Plan(b) => decode(&b, &keys.active_plan(), rejected)
                // Drawn only if this robot can reach it (the controller checks the same).
                .filter(|p: &Plan| plan_in_reach(p, keys, self.robot, rejected))
                .map(Decoded::Plan),
            Event::Record(b) => {
                decode(&b, &keys.run_records(), rejected).map(|r| Decoded::Record(Box::new(r)))
            }
            Event::Status(b) => decode(&b, &keys.optimizer_status(), rejected).map(Decoded::Status),
            Event::Residual(b) => {
                decode(&b, &keys.shadow_residual(), rejected).map(Decoded::Residual)
            }
            Event::Alarm(b) => decode(&b, &keys.shadow_alarm(), rejected).map(Decoded::Alarm),
            Event::Info(query) => {
                self.reply_info(&query);
                None
            }
            Event::Exit => return ControlFlow::Break(()),
        };
        self.log_all(decoded)
    }

    /// Logs each of `decoded` into the sinks; breaks on a failed MCAP write.
    fn log_all(&mut self, decoded: impl IntoIterator<Item = Decoded>) -> ControlFlow<()> {
        decoded.into_iter().try_for_each(|d| self.log(&d))
    }

    /// Logs one message into the sinks, warning if the rerun bridge fails; breaks on a
    /// failed MCAP write.
    fn log(&mut self, decoded: &Decoded) -> ControlFlow<()> {
        if let Some(Err(e)) = self.sinks.rerun.as_mut().map(|b| decoded.log_rerun(b)) {
            tracing::warn!("{e}");
        }
        let period = self.sinks.period;
        if let Some(Err(e)) = self
            .sinks
            .mcap
            .as_mut()
            .map(|m| decoded.log_mcap(m, period))
        {
            tracing::error!("{e:#}: recording stopped");
            self.failed = Some(e);
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    }

    /// Answers an info query with the counters so far.
    fn reply_info(&self, query: &Query) {
        let stats = ViewerStats {
            states: self.sinks.logged_states(),
            dropped: self.dropped.load(Ordering::Relaxed),
            rejected: self.rejected.count(),
        };
        info(query, self.keys, self.robot, stats, self.web.as_ref());
    }

    /// Warns if the callbacks dropped messages since the last warning.
    fn warn_new_drops(&mut self) {
        let now = self.dropped.load(Ordering::Relaxed);
        if now > self.reported_drops {
            tracing::warn!(dropped = now, "viewer queue full: messages dropped");
            self.reported_drops = now;
        }
    }

    /// Finishes the recordings and returns the final counters (drops read after the
    /// flush), or the MCAP write that failed.
    fn finish(self) -> anyhow::Result<ViewerStats> {
        if let Some(e) = self.failed {
            return Err(e);
        }
        let states = self.sinks.logged_states();
        if let Some(bridge) = self.sinks.rerun {
            bridge.finish()?;
        }
        if let Some(mcap) = self.sinks.mcap {
            mcap.finish()?;
        }
        Ok(ViewerStats {
            states,
            dropped: self.dropped.load(Ordering::Relaxed),
            rejected: self.rejected.count(),
        })
    }
}

/// A message of the cell, decoded and checked.
enum Decoded {
    State(JointState),
    Setpoint(Setpoint),
    Plan(Plan),
    Record(Box<RunRecord>),
    Status(OptimizerStatus),
    Residual(ShadowResidual),
    Alarm(ShadowAlarm),
}

impl Decoded {
    fn log_rerun(&self, bridge: &mut Bridge) -> anyhow::Result<()> {
        match self {
            Decoded::State(s) => bridge.state(s),
            Decoded::Setpoint(s) => bridge.setpoint(s),
            Decoded::Plan(p) => bridge.plan(p),
            Decoded::Record(r) => bridge.record(r),
            Decoded::Status(s) => bridge.optimizer(s),
            Decoded::Residual(r) => bridge.residual(r),
            Decoded::Alarm(a) => bridge.alarm(a),
        }
    }

    /// Residuals have no ROS type and no JSON form: not recorded to MCAP.
    fn log_mcap(&self, mcap: &mut McapRecorder, period: f64) -> anyhow::Result<()> {
        match self {
            Decoded::State(s) => mcap.state(s),
            Decoded::Setpoint(s) => mcap.setpoint(s, period),
            Decoded::Plan(p) => mcap.plan(p),
            Decoded::Record(r) => mcap.record(r),
            Decoded::Status(s) => mcap.optimizer(s),
            Decoded::Residual(_) => Ok(()),
            Decoded::Alarm(a) => mcap.alarm(a),
        }
    }
}

/// Whether `robot` can reach plan `p`; if not, counts it as rejected (warning, rate-limited
/// by the counter) under the active-plan key.
fn plan_in_reach(p: &Plan, keys: &Keys, robot: &Robot, rejected: &RejectCounter) -> bool {
    p.check_limits(robot)
        .map_err(|reason| {
            let e = octotwin_core::DecodeError::Invalid {
                kind: Plan::KIND,
                reason,
            };
            rejected.reject(&keys.active_plan(), &e)
        })
        .is_ok()
}

fn info(query: &Query, keys: &Keys, robot: &Robot, stats: ViewerStats, web: Option<&WebStatus>) {
    let config = octotwin_core::msg::ViewerInfo {
        stats,
        web_viewer_url: web.map(|w| w.url.clone()),
        web_stream_dropped: web.map(|w| w.dropped.load(Ordering::Relaxed)),
    };
    octotwin_core::session::reply_info(query, Component::Viewer, keys, robot, &config);
}

fn decode<T: Message>(bytes: &[u8], key: &str, rejected: &RejectCounter) -> Option<T> {
    T::decode(bytes).map_err(|e| rejected.reject(key, &e)).ok()
}

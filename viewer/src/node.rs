//! The viewer on Zenoh: subscribes to the whole cell, queues what arrives and logs it.
//!
//! Callbacks only copy bytes into a bounded queue, so a slow sink never stalls the robot's
//! loop; if the queue is ever full the message is dropped and counted, and the count is
//! logged (it has not happened at lockstep full speed on this machine: see docs/viewer.md).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender};
use std::time::Duration;

use octotwin::codec::RejectCounter;
use octotwin::msg::{
    JointState, OptimizerStatus, Plan, RunRecord, Setpoint, ShadowAlarm, ShadowResidual,
};
use octotwin::{Component, Keys, Message, Robot};
use zenoh::query::Query;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::bridge::Bridge;

/// Capacity of the queue between Zenoh's callbacks and the logger.
const QUEUE: usize = 200_000;

enum Event {
    State(Vec<u8>),
    Setpoint(Vec<u8>),
    Plan(Vec<u8>),
    Record(Vec<u8>),
    Status(Vec<u8>),
    Residual(Vec<u8>),
    Alarm(Vec<u8>),
    Info(Query),
    Exit,
}

/// Counters reported in `{p}/viewer/info` and when the viewer stops.
#[derive(Debug, Default, serde::Serialize)]
pub struct ViewerStats {
    /// States logged.
    pub states: u64,
    /// Messages (and info queries) dropped because the queue was full.
    pub dropped: u64,
    /// Payloads that did not decode or validate (a plan outside the robot's range included).
    pub rejected: u64,
}

/// How the viewer runs and what its info reports besides its counters.
pub struct Options {
    /// Set (by a signal handler) to stop and finish the recording.
    pub stop: Arc<AtomicBool>,
    /// Also stop when this component's liveliness token disappears.
    pub exit_with: Option<Component>,
    /// The served web viewer (`--serve-web`).
    pub web: Option<WebStatus>,
}

/// The served web viewer, as the info reports it.
pub struct WebStatus {
    /// The page's address, reported as `web_viewer_url`.
    pub url: String,
    /// Data chunks dropped from the stream while browsers read slowly (`web_stream_dropped`).
    pub dropped: Arc<AtomicU64>,
}

/// Logs the cell's traffic into `bridge` until `options.stop` is set or, with `exit_with`,
/// until that component's liveliness token disappears.
pub fn run(
    session: &Session,
    keys: &Keys,
    robot: &Robot,
    mut bridge: Bridge,
    options: Options,
) -> anyhow::Result<ViewerStats> {
    let Options {
        stop,
        exit_with,
        web,
    } = options;
    let (tx, rx) = mpsc::sync_channel(QUEUE);
    let dropped = Arc::new(AtomicU64::new(0));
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
    let _subs = [
        subscribe(keys.twin_state(), Event::State)?,
        subscribe(keys.setpoint(), Event::Setpoint)?,
        subscribe(keys.active_plan(), Event::Plan)?,
        subscribe(keys.run_records(), Event::Record)?,
        subscribe(keys.optimizer_status(), Event::Status)?,
        subscribe(keys.shadow_residual(), Event::Residual)?,
        subscribe(keys.shadow_alarm(), Event::Alarm)?,
    ];
    let _info = {
        let (tx, dropped) = (tx.clone(), dropped.clone());
        session
            .declare_queryable(keys.info(Component::Viewer))
            .callback(move |q| {
                if tx.try_send(Event::Info(q)).is_err() {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("info queryable: {e}"))?
    };
    let _exit = match exit_with {
        Some(component) => {
            let tx = tx.clone();
            Some(
                session
                    .liveliness()
                    .declare_subscriber(keys.alive(component))
                    .callback(move |s| {
                        if s.kind() == SampleKind::Delete {
                            let _ = tx.send(Event::Exit);
                        }
                    })
                    .wait()
                    .map_err(|e| anyhow::anyhow!("liveliness subscriber: {e}"))?,
            )
        }
        None => None,
    };
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Viewer))
        .wait()
        .map_err(|e| anyhow::anyhow!("liveliness token: {e}"))?;
    drop(tx);
    tracing::info!(cell = keys.prefix(), "viewer logging");
    let rejected = RejectCounter::default();
    let mut reported_drops = 0;
    while !stop.load(Ordering::Relaxed) {
        let event = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(e) => e,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let result = match event {
            Event::State(b) => {
                decode(&b, &keys.twin_state(), &rejected).map(|s: JointState| bridge.state(&s))
            }
            Event::Setpoint(b) => {
                decode(&b, &keys.setpoint(), &rejected).map(|s: Setpoint| bridge.setpoint(&s))
            }
            Event::Plan(b) => decode(&b, &keys.active_plan(), &rejected)
                .filter(|p: &Plan| {
                    // Drawn only if this robot can reach it (the controller checks the same).
                    p.check_limits(robot)
                        .map_err(|reason| {
                            let e = octotwin::DecodeError::Invalid {
                                kind: Plan::KIND,
                                reason,
                            };
                            rejected.reject(&keys.active_plan(), &e)
                        })
                        .is_ok()
                })
                .map(|p| bridge.plan(&p)),
            Event::Record(b) => {
                decode(&b, &keys.run_records(), &rejected).map(|r: RunRecord| bridge.record(&r))
            }
            Event::Status(b) => decode(&b, &keys.optimizer_status(), &rejected)
                .map(|s: OptimizerStatus| bridge.optimizer(&s)),
            Event::Residual(b) => decode(&b, &keys.shadow_residual(), &rejected)
                .map(|r: ShadowResidual| bridge.residual(&r)),
            Event::Alarm(b) => {
                decode(&b, &keys.shadow_alarm(), &rejected).map(|a: ShadowAlarm| bridge.alarm(&a))
            }
            Event::Info(query) => {
                let stats = ViewerStats {
                    states: bridge.logged_states,
                    dropped: dropped.load(Ordering::Relaxed),
                    rejected: rejected.count(),
                };
                info(&query, keys, robot, &stats, web.as_ref());
                None
            }
            Event::Exit => break,
        };
        if let Some(Err(e)) = result {
            tracing::warn!("{e}");
        }
        let now = dropped.load(Ordering::Relaxed);
        if now > reported_drops {
            tracing::warn!(dropped = now, "viewer queue full: messages dropped");
            reported_drops = now;
        }
    }
    let states = bridge.logged_states;
    bridge.finish()?;
    Ok(ViewerStats {
        states,
        dropped: dropped.load(Ordering::Relaxed),
        rejected: rejected.count(),
    })
}

fn info(query: &Query, keys: &Keys, robot: &Robot, stats: &ViewerStats, web: Option<&WebStatus>) {
    let config = serde_json::json!({
        "stats": stats,
        "web_viewer_url": web.map(|w| &w.url),
        "web_stream_dropped": web.map(|w| w.dropped.load(Ordering::Relaxed)),
    });
    octotwin::session::reply_info(query, Component::Viewer, keys, robot, config);
}

fn decode<T: Message>(bytes: &[u8], key: &str, rejected: &RejectCounter) -> Option<T> {
    T::decode(bytes).map_err(|e| rejected.reject(key, &e)).ok()
}

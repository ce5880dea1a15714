//! The shadow twin on Zenoh (`octotwin-twin --shadow`): subscribes to a cell's states,
//! commands and active plan, runs [`super::Shadow`] on them and publishes residuals
//! and alarms. It never publishes on a command, plan or reset key.
//!
//! The states may come from the plant twin or from a real robot's driver publishing the same
//! messages. A state is followed with the command that drove the period before it: in
//! lockstep the answer to the previous state, which the twin waited for; in real time
//! (`StateFlags::REALTIME`) the answer to the state before that, since a real-time twin
//! applies each command from the tick after it arrived. If that command has not arrived yet
//! (it travels a different route), the state waits for it up to [`COMMAND_WAIT`]; states
//! are followed in the order they arrived.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use octotwin_core::codec::RejectCounter;
use octotwin_core::msg::{JointCommand, JointState, Plan, ShadowInfo, StateFlags};
use octotwin_core::{Component, Keys, Message, Robot};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

use super::Shadow;

/// How long a state waits for the command of its period.
pub const COMMAND_WAIT: Duration = Duration::from_millis(20);

/// States kept waiting for their commands.
const PENDING_KEPT: usize = 32;

/// Commands kept for states that arrive late.
const COMMANDS_KEPT: usize = 64;

/// Capacity of the queue between Zenoh's callbacks and the shadow (2 s of traffic).
const QUEUE: usize = 6_000;

/// The step of the command that drove the period before `state` (see the module docs).
fn driving_step(state: &JointState) -> Option<u64> {
    let lag = if state.flags.contains(StateFlags::REALTIME) {
        2
    } else {
        1
    };
    state.step.checked_sub(lag)
}

enum Event {
    State(JointState),
    Command(JointCommand),
    Plan(Plan),
    Info(Query),
}

/// The command that drove the period before `state`. In real time a late command leaves
/// the previous one in force (up to the twin's default watchdog of 5 periods); in lockstep
/// it is exactly the answer to the previous state.
fn driving_command<'a>(
    state: &JointState,
    commands: &'a VecDeque<JointCommand>,
) -> Option<&'a JointCommand> {
    let want = driving_step(state)?;
    let oldest = if state.flags.contains(StateFlags::REALTIME) {
        want.saturating_sub(5)
    } else {
        want
    };
    commands
        .iter()
        .rev()
        .find(|c| (oldest..=want).contains(&c.step))
}

/// What the shadow listens to: the queue its callbacks fill, and their counters.
struct Inputs {
    rx: Receiver<Event>,
    rejected: Arc<RejectCounter>,
    dropped: Arc<AtomicU64>,
    _subscribers: Vec<Subscriber<()>>,
    _info: Queryable<()>,
}

/// Subscribes to the states, commands and active plan, and declares the info queryable.
fn listen(session: &Session, keys: &Keys) -> anyhow::Result<Inputs> {
    let (tx, rx) = mpsc::sync_channel(QUEUE);
    let rejected = Arc::new(RejectCounter::default());
    let dropped = Arc::new(AtomicU64::new(0));
    let subscribe = |key: String, wrap: fn(&[u8]) -> Result<Event, octotwin_core::DecodeError>| {
        let (tx, rejected, dropped) = (tx.clone(), rejected.clone(), dropped.clone());
        let name = key.clone();
        session
            .declare_subscriber(&key)
            .callback(move |sample| match wrap(&sample.payload().to_bytes()) {
                Ok(event) => {
                    if tx.try_send(event).is_err() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(e) => rejected.reject(&name, &e),
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring subscriber on {key}: {e}"))
    };
    let subscribers = vec![
        subscribe(keys.twin_state(), |b| {
            JointState::decode(b).map(Event::State)
        })?,
        subscribe(keys.command(), |b| {
            JointCommand::decode(b).map(Event::Command)
        })?,
        subscribe(keys.active_plan(), |b| Plan::decode(b).map(Event::Plan))?,
    ];
    let info = session
        .declare_queryable(keys.info(Component::Shadow))
        .callback(move |q| {
            let _ = tx.try_send(Event::Info(q));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring info queryable: {e}"))?;
    Ok(Inputs {
        rx,
        rejected,
        dropped,
        _subscribers: subscribers,
        _info: info,
    })
}

/// The loop's state: the shadow, the recent commands, the states waiting for theirs.
struct Follower<'a> {
    shadow: Shadow,
    commands: VecDeque<JointCommand>,
    /// States waiting for their command, oldest first, with their arrival.
    pending: VecDeque<(JointState, Instant)>,
    residuals: Publisher<'a>,
    session: &'a Session,
    keys: &'a Keys,
    robot: &'a Robot,
}

impl Follower<'_> {
    /// Follows, in order, every waiting state whose command came or whose wait is over.
    fn follow_ready(&mut self) {
        while let Some((state, since)) = self.pending.front() {
            let ready = driving_command(state, &self.commands).is_some()
                || since.elapsed() >= COMMAND_WAIT
                || self.pending.len() > PENDING_KEPT;
            if !ready {
                break;
            }
            if let Some((state, _)) = self.pending.pop_front() {
                self.follow(&state);
            }
        }
    }

    fn follow(&mut self, state: &JointState) {
        let out = self
            .shadow
            .step(state, driving_command(state, &self.commands));
        if let Some(r) = out.residual
            && let Err(e) = self.residuals.put(r.encode()).wait()
        {
            tracing::warn!("publishing residual: {e}");
        }
        for alarm in out.alarms {
            tracing::warn!(?alarm, "shadow alarm");
            octotwin_core::session::publish(self.session, &self.keys.shadow_alarm(), &alarm);
        }
    }

    fn handle(&mut self, event: Event, inputs: &Inputs) {
        match event {
            Event::State(state) => self.pending.push_back((state, Instant::now())),
            Event::Command(cmd) => {
                if self.commands.len() == COMMANDS_KEPT {
                    self.commands.pop_front();
                }
                self.commands.push_back(cmd);
            }
            // Only a plan this robot can run says what it carries (the controller checks
            // the same).
            Event::Plan(plan) => match plan.check_limits(self.robot) {
                Ok(()) => self.shadow.set_payload(plan.payload),
                Err(reason) => {
                    let e = octotwin_core::DecodeError::Invalid {
                        kind: Plan::KIND,
                        reason,
                    };
                    inputs.rejected.reject(&self.keys.active_plan(), &e);
                }
            },
            Event::Info(query) => {
                let config = ShadowInfo {
                    shadow: serde_json::json!(self.shadow.config()),
                    thresholds: serde_json::json!(self.shadow.thresholds()),
                    stats: self.shadow.stats().clone(),
                    rejected: inputs.rejected.count(),
                    dropped: inputs.dropped.load(Ordering::Relaxed),
                };
                let (keys, robot) = (self.keys, self.robot);
                octotwin_core::session::reply_info(&query, Component::Shadow, keys, robot, &config);
            }
        }
    }
}

/// Runs the shadow until the process is stopped (or the session closes).
pub fn run(session: &Session, keys: &Keys, robot: &Robot, shadow: Shadow) -> anyhow::Result<()> {
    let inputs = listen(session, keys)?;
    let residuals = session
        .declare_publisher(keys.shadow_residual())
        .encoding(octotwin_core::msg::ShadowResidual::encoding())
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring residual publisher: {e}"))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Shadow))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring liveliness token: {e}"))?;
    tracing::info!(cell = keys.prefix(), "shadow twin following");
    let mut follower = Follower {
        shadow,
        commands: VecDeque::with_capacity(COMMANDS_KEPT),
        pending: VecDeque::new(),
        residuals,
        session,
        keys,
        robot,
    };
    loop {
        follower.follow_ready();
        match inputs.rx.recv_timeout(COMMAND_WAIT) {
            Ok(event) => follower.handle(event, &inputs),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        }
    }
}

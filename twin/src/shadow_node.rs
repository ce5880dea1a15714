//! The shadow twin on Zenoh (`octotwin-twin --shadow`): subscribes to a cell's states,
//! commands and active plan, runs [`crate::shadow::Shadow`] on them and publishes residuals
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
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

use octotwin::codec::RejectCounter;
use octotwin::msg::{JointCommand, JointState, Plan, StateFlags};
use octotwin::{Component, Keys, Message, Robot};
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::{Session, Wait};

use crate::shadow::Shadow;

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

/// Runs the shadow until the process is stopped (or the session closes).
pub fn run(
    session: &Session,
    keys: &Keys,
    robot: &Robot,
    mut shadow: Shadow,
) -> anyhow::Result<()> {
    let (tx, rx) = mpsc::sync_channel(QUEUE);
    let rejected = Arc::new(RejectCounter::default());
    let dropped = Arc::new(AtomicU64::new(0));
    let subscribe = |key: String, wrap: fn(&[u8]) -> Result<Event, octotwin::DecodeError>| {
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
    let _states = subscribe(keys.twin_state(), |b| {
        JointState::decode(b).map(Event::State)
    })?;
    let _commands = subscribe(keys.command(), |b| {
        JointCommand::decode(b).map(Event::Command)
    })?;
    let _plans = subscribe(keys.active_plan(), |b| Plan::decode(b).map(Event::Plan))?;
    let _info = {
        let tx = tx.clone();
        session
            .declare_queryable(keys.info(Component::Shadow))
            .callback(move |q| {
                let _ = tx.try_send(Event::Info(q));
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring info queryable: {e}"))?
    };
    drop(tx);
    let residuals = session
        .declare_publisher(keys.shadow_residual())
        .encoding(octotwin::msg::ShadowResidual::encoding())
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring residual publisher: {e}"))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Shadow))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring liveliness token: {e}"))?;
    tracing::info!(cell = keys.prefix(), "shadow twin following");

    let mut commands: VecDeque<JointCommand> = VecDeque::with_capacity(COMMANDS_KEPT);
    let follow = |shadow: &mut Shadow, state: &JointState, commands: &VecDeque<JointCommand>| {
        let out = shadow.step(state, driving_command(state, commands));
        if let Some(r) = out.residual
            && let Err(e) = residuals.put(r.encode()).wait()
        {
            tracing::warn!("publishing residual: {e}");
        }
        for alarm in out.alarms {
            tracing::warn!(?alarm, "shadow alarm");
            octotwin::session::publish(session, &keys.shadow_alarm(), &alarm);
        }
    };
    // States waiting for their command, oldest first, with their arrival.
    let mut pending: VecDeque<(JointState, Instant)> = VecDeque::new();
    loop {
        // Follow, in order, every waiting state whose command came or whose wait is over.
        while let Some((state, since)) = pending.front() {
            let ready = driving_command(state, &commands).is_some()
                || since.elapsed() >= COMMAND_WAIT
                || pending.len() > PENDING_KEPT;
            if !ready {
                break;
            }
            if let Some((state, _)) = pending.pop_front() {
                follow(&mut shadow, &state, &commands);
            }
        }
        let event = match rx.recv_timeout(COMMAND_WAIT) {
            Ok(event) => event,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        match event {
            Event::State(state) => pending.push_back((state, Instant::now())),
            Event::Command(cmd) => {
                if commands.len() == COMMANDS_KEPT {
                    commands.pop_front();
                }
                commands.push_back(cmd);
            }
            // Only a plan this robot can run says what it carries (the controller checks
            // the same).
            Event::Plan(plan) => match plan.check_limits(robot) {
                Ok(()) => shadow.set_payload(plan.payload),
                Err(reason) => {
                    let e = octotwin::DecodeError::Invalid {
                        kind: Plan::KIND,
                        reason,
                    };
                    rejected.reject(&keys.active_plan(), &e);
                }
            },
            Event::Info(query) => {
                let config = serde_json::json!({
                    "shadow": shadow.config(),
                    "thresholds": shadow.thresholds(),
                    "stats": shadow.stats(),
                    "rejected": rejected.count(),
                    "dropped": dropped.load(Ordering::Relaxed),
                });
                octotwin::session::reply_info(&query, Component::Shadow, keys, robot, config);
            }
        }
    }
    Ok(())
}

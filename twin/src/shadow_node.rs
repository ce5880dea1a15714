//! The shadow twin on Zenoh (`octotwin-twin --shadow`): subscribes to a cell's states,
//! commands and active plan, runs [`crate::shadow::Shadow`] on them and publishes residuals
//! and alarms. It never publishes on a command, plan or reset key.
//!
//! The states may come from the plant twin or from a real robot's driver publishing the same
//! messages. A state is followed with the command of the period before it; if that command
//! has not arrived yet (it travels a different route), the state waits for it up to
//! [`COMMAND_WAIT`] or until the next state.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Duration;

use octotwin::codec::RejectCounter;
use octotwin::msg::{JointCommand, JointState, Plan};
use octotwin::{Component, Keys, Message, Robot};
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::{Session, Wait};

use crate::shadow::Shadow;

/// How long a state waits for the command of its period.
pub const COMMAND_WAIT: Duration = Duration::from_millis(5);

/// Commands kept for states that arrive late.
const COMMANDS_KEPT: usize = 64;

enum Event {
    State(JointState),
    Command(JointCommand),
    Plan(Plan),
    Info(Query),
}

/// Runs the shadow until the process is stopped (or the session closes).
pub fn run(
    session: &Session,
    keys: &Keys,
    robot: &Robot,
    mut shadow: Shadow,
) -> anyhow::Result<()> {
    let (tx, rx) = mpsc::channel();
    let rejected = Arc::new(RejectCounter::default());
    let subscribe = |key: String, wrap: fn(&[u8]) -> Result<Event, octotwin::DecodeError>| {
        let (tx, rejected) = (tx.clone(), rejected.clone());
        let name = key.clone();
        session
            .declare_subscriber(&key)
            .callback(move |sample| match wrap(&sample.payload().to_bytes()) {
                Ok(event) => {
                    let _ = tx.send(event);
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
                let _ = tx.send(Event::Info(q));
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
    let mut pending: Option<JointState> = None;
    let follow = |shadow: &mut Shadow, state: &JointState, commands: &VecDeque<JointCommand>| {
        // The command that drove period k−1 → k: the newest one for a state before k.
        let command = commands.iter().rev().find(|c| c.step < state.step);
        let out = shadow.step(
            state,
            command.filter(|c| c.step + 1 == state.step).or(command),
        );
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
    loop {
        let event = match rx.recv_timeout(COMMAND_WAIT) {
            Ok(event) => event,
            Err(RecvTimeoutError::Timeout) => {
                if let Some(state) = pending.take() {
                    follow(&mut shadow, &state, &commands);
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => break,
        };
        match event {
            Event::State(state) => {
                if let Some(earlier) = pending.take() {
                    follow(&mut shadow, &earlier, &commands);
                }
                if commands.iter().any(|c| c.step + 1 == state.step) {
                    follow(&mut shadow, &state, &commands);
                } else {
                    pending = Some(state);
                }
            }
            Event::Command(cmd) => {
                if commands.len() == COMMANDS_KEPT {
                    commands.pop_front();
                }
                let answers_pending = pending.as_ref().is_some_and(|s| cmd.step + 1 == s.step);
                commands.push_back(cmd);
                if answers_pending && let Some(state) = pending.take() {
                    follow(&mut shadow, &state, &commands);
                }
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
                });
                octotwin::session::reply_info(&query, Component::Shadow, keys, robot, config);
            }
        }
    }
    Ok(())
}

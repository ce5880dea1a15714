//! The shadow twin on a recorded bag (`octotwin-twin --shadow --replay FILE.mcap`): the
//! states and commands of an MCAP recording fed to [`Shadow`] in their order, as fast as it
//! computes, so its residuals and alarms come out as they would have live.
//!
//! From the bag: `/joint_states` gives each state (step = stamp / period, the current the
//! effort over the description's N·Kt); `/octotwin/setpoint` the commands (the efforts over
//! N·Kt are the current setpoints; a setpoint answers the state with its stamp). As the
//! cell is lockstep, state k follows the command of step k − 1, and its drives count as
//! enabled when that command is in the bag (a robot's drives off send no setpoints).
//! `/octotwin/active_plan` sets the payload the plans declare, from the state received after
//! it. Messages that do not decode, name other joints or lack values are counted and left
//! out, as is a state whose stamp does not follow the one before; a bag cut short is
//! replayed up to its last whole record.

use std::collections::HashMap;
use std::path::Path;

use octotwin_core::msg::{JointCommand, JointState, Plan, ShadowAlarm, StateFlags};
use octotwin_core::robot::joint_name;
use octotwin_core::{JOINTS, JointVec, Message, Robot};
use octotwin_rosmsg::bag::{TopicRead, read_topic, read_topic_with};
use octotwin_rosmsg::msgs;
use octotwin_rosmsg::topics;
use serde::Serialize;

use super::{Output, Shadow};

/// What a replay went through.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ReplayStats {
    /// States given to the shadow.
    pub states: u64,
    /// Commands found for them.
    pub commands: u64,
    /// Messages left out: undecodable, other joints, missing values, stamps out of order.
    pub bad_messages: u64,
    /// Why the bag ended early, if it did (a killed recorder, a damaged file).
    pub truncated: Option<String>,
    /// Alarms raised.
    pub alarms: u64,
    /// Time the bag spans, s.
    pub duration: f64,
}

/// The message's values in the description's joint order, or `None` if its joints are not
/// the robot's eight or a value is missing or not finite.
fn joints(m: &msgs::JointState, field: &[f64]) -> Option<JointVec> {
    if m.name.len() != JOINTS || field.len() != JOINTS {
        return None;
    }
    let mut v = [0.0; JOINTS];
    for (j, x) in v.iter_mut().enumerate() {
        let k = m.name.iter().position(|n| *n == joint_name(j))?;
        *x = field[k];
    }
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// The step of a stamp.
fn step_of(stamp: msgs::Time, period: f64) -> Option<u64> {
    let k = (stamp.as_secs() / period).round();
    (k >= 0.0 && k.is_finite()).then_some(k as u64)
}

/// Replays the bag at `path` into `shadow`; `on_output` sees each state's output (its
/// residual and alarms) as it comes.
pub fn replay(
    path: &Path,
    robot: &Robot,
    mut shadow: Shadow,
    period: f64,
    mut on_output: impl FnMut(&Output),
) -> anyhow::Result<ReplayStats> {
    let states = read_topic::<msgs::JointState>(path, topics::JOINT_STATES)?;
    let setpoints = read_topic::<msgs::JointState>(path, topics::SETPOINT).ok();
    let plans = read_topic_with(path, topics::ACTIVE_PLAN, |encoding, data| {
        (encoding == "json")
            .then(|| Plan::decode(data).ok())
            .flatten()
    })
    .ok();
    let mut stats = ReplayStats {
        truncated: states.truncated.clone(),
        bad_messages: states.undecodable as u64,
        ..ReplayStats::default()
    };
    let per_amp: JointVec = std::array::from_fn(|j| robot.drives[j].torque_per_amp());
    let commands = commands(setpoints, &per_amp, period, &mut stats);
    let mut plans = plans
        .map(|p| p.messages)
        .unwrap_or_default()
        .into_iter()
        .peekable();
    let mut last: Option<u64> = None;
    let (first, mut end) = (states.messages.first().map(|m| m.1.header.stamp), None);
    for (log_time, m) in &states.messages {
        while let Some((_, plan)) = plans.next_if(|(t, _)| t <= log_time) {
            if plan.check_limits(robot).is_ok() {
                shadow.set_payload(plan.payload);
            }
        }
        let Some(state) = state_of(m, &per_amp, period, &commands) else {
            stats.bad_messages += 1;
            continue;
        };
        if last.is_some_and(|l| state.step <= l) {
            stats.bad_messages += 1;
            continue;
        }
        last = Some(state.step);
        end = Some(m.header.stamp);
        let command = state.step.checked_sub(1).and_then(|k| commands.get(&k));
        stats.states += 1;
        stats.commands += u64::from(command.is_some());
        let out = shadow.step(&state, command);
        stats.alarms += out.alarms.len() as u64;
        on_output(&out);
    }
    stats.duration = first
        .zip(end)
        .map_or(0.0, |(a, b)| b.as_secs() - a.as_secs());
    Ok(stats)
}

/// The commands of the bag's setpoints, by the step they answer; bad ones counted.
fn commands(
    setpoints: Option<TopicRead<msgs::JointState>>,
    per_amp: &JointVec,
    period: f64,
    stats: &mut ReplayStats,
) -> HashMap<u64, JointCommand> {
    let Some(read) = setpoints else {
        return HashMap::new();
    };
    stats.bad_messages += read.undecodable as u64;
    let mut commands = HashMap::with_capacity(read.messages.len());
    for (_, sp) in &read.messages {
        let command = joints(sp, &sp.effort)
            .zip(step_of(sp.header.stamp, period))
            .map(|(torque, step)| JointCommand {
                schema: JointCommand::VERSION,
                step,
                current: std::array::from_fn(|j| torque[j] / per_amp[j]),
                enable: true,
            });
        match command {
            Some(c) => {
                commands.insert(c.step, c);
            }
            None => stats.bad_messages += 1,
        }
    }
    commands
}

/// The twin state of a recorded `/joint_states` message.
fn state_of(
    m: &msgs::JointState,
    per_amp: &JointVec,
    period: f64,
    commands: &HashMap<u64, JointCommand>,
) -> Option<JointState> {
    let step = step_of(m.header.stamp, period)?;
    let torque = joints(m, &m.effort)?;
    let mut flags = StateFlags::default();
    let enabled = step
        .checked_sub(1)
        .is_some_and(|k| commands.contains_key(&k));
    flags.set(StateFlags::ENABLED, enabled);
    Some(JointState {
        schema: JointState::VERSION,
        step,
        sim_time: step as f64 * period,
        q: joints(m, &m.position)?,
        qd: joints(m, &m.velocity)?,
        current: std::array::from_fn(|j| torque[j] / per_amp[j]),
        torque,
        flags,
    })
}

/// Prints an alarm as the live shadow publishes it: its JSON, one line.
pub fn print_alarm(alarm: &ShadowAlarm) {
    println!("{}", String::from_utf8_lossy(&alarm.encode()));
}

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_rosmsg::msgs::{Header, Time};

    fn message(k: u32) -> msgs::JointState {
        msgs::JointState {
            header: Header {
                stamp: Time {
                    sec: 0,
                    nanosec: k * 1_000_000,
                },
                frame_id: String::new(),
            },
            name: (0..JOINTS).map(joint_name).collect(),
            position: vec![0.1; JOINTS],
            velocity: vec![0.0; JOINTS],
            effort: vec![2.0; JOINTS],
        }
    }

    #[test]
    fn a_recorded_state_is_the_twin_state_with_its_step_current_and_drives() {
        let robot = Robot::reference();
        let per_amp: JointVec = std::array::from_fn(|j| robot.drives[j].torque_per_amp());
        let mut commands = HashMap::new();
        commands.insert(
            41,
            JointCommand {
                schema: JointCommand::VERSION,
                step: 41,
                current: [0.0; JOINTS],
                enable: true,
            },
        );
        let s = state_of(&message(42), &per_amp, 1e-3, &commands).unwrap();
        assert_eq!((s.step, s.sim_time), (42, 42.0 * 1e-3));
        assert!(s.flags.contains(StateFlags::ENABLED));
        assert!((s.current[3] * per_amp[3] - 2.0).abs() < 1e-12);
        let s = state_of(&message(43), &per_amp, 1e-3, &commands).unwrap();
        assert!(
            !s.flags.contains(StateFlags::ENABLED),
            "no command of step 42"
        );
        let mut short = message(5);
        short.effort.pop();
        assert!(state_of(&short, &per_amp, 1e-3, &commands).is_none());
        let mut renamed = message(5);
        renamed.name[0] = "elbow".into();
        assert!(state_of(&renamed, &per_amp, 1e-3, &commands).is_none());
    }

    #[test]
    fn a_bag_with_bad_messages_is_replayed_and_they_are_counted() {
        use octotwin_rosmsg::bag::{BagWriter, TopicQos};
        let dir = std::env::temp_dir().join(format!("octotwin-replay-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.mcap");
        let mut bag = BagWriter::create(&path).unwrap();
        let qos = TopicQos {
            depth: 10,
            transient_local: false,
        };
        let js = bag
            .ros_channel::<msgs::JointState>(topics::JOINT_STATES, qos)
            .unwrap();
        let sp = bag
            .ros_channel::<msgs::JointState>(topics::SETPOINT, qos)
            .unwrap();
        for k in 0..50 {
            bag.write_ros(js, u64::from(k), &message(k)).unwrap();
            bag.write_ros(sp, u64::from(k), &message(k)).unwrap();
        }
        let mut renamed = message(50);
        renamed.name[0] = "elbow".into();
        bag.write_ros(js, 50, &renamed).unwrap();
        bag.write_ros(js, 51, &message(20)).unwrap(); // back in time
        bag.write(js, 52, b"not cdr").unwrap();
        bag.finish().unwrap();
        let robot = Robot::reference();
        let shadow = Shadow::new(&robot, Default::default(), 1e-3).unwrap();
        let mut outputs = 0;
        let stats = replay(&path, &robot, shadow, 1e-3, |_| outputs += 1).unwrap();
        assert_eq!((stats.states, outputs), (50, 50));
        assert_eq!((stats.commands, stats.bad_messages), (49, 3));
        assert_eq!(stats.truncated, None);
        assert!((stats.duration - 0.049).abs() < 1e-9);
    }
}

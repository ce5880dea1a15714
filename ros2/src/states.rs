//! The twin's states on ROS 2's topics: each state becomes a `sensor_msgs/JointState` on
//! `joint_states` and `robot_joint_states` and a `tf2_msgs/TFMessage` on `tf`, published from
//! the Zenoh callback that received it.
//!
//! Why from the callback and not from the bridge's thread: the hop to a thread that sleeps
//! until a state comes cost more than converting and putting it (in one real-time run of
//! `octotwin bench --ros2`, release build, the 2-core host: 24 µs median and 79 µs p99 from a
//! state's arrival to the thread, of 39 µs and 104 µs to its `joint_states` put). The puts
//! never wait (congestion control Drop: a stalled ROS subscriber loses samples, the twin's
//! publisher is never held), and the bridge's thread takes the lock only for a moment: to
//! read the counters and the last joint angles, and to start or stop the forwarding of states
//! to a goal's feedback.
//!
//! The bridge reads two streams of the same states: the batches (`twin/states`) always, and
//! the single states (`twin/state`) while a goal runs, whose feedback pairs each setpoint with
//! the state of its period as they arrive (a batch of 16 lockstep periods comes after its
//! setpoints). [`StateTopics`] publishes each state once, whichever stream brings it first.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use octotwin_core::codec::RejectCounter;
use octotwin_core::histogram::{LatencyHistogram, Spread, micros};
use octotwin_core::{DecodeError, JointVec, Keys, Message, msg};
use zenoh::bytes::ZBytes;
use zenoh::pubsub::Subscriber;
use zenoh::{Session, Wait};

use crate::bridge::{Converter, Decimator};
use crate::entity::RosPublisher;
use crate::msgs::RosMessage;
use crate::node::Event;

/// The twin's two streams of states.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StateStream {
    /// One state per sample (`twin/state`).
    Single,
    /// Up to [`msg::MAX_BATCH`] states per sample (`twin/states`).
    Batches,
}

impl StateStream {
    fn key(self, keys: &Keys) -> String {
        match self {
            Self::Single => keys.twin_state(),
            Self::Batches => keys.twin_states(),
        }
    }

    fn decode(self, bytes: &[u8]) -> Result<Vec<msg::JointState>, DecodeError> {
        match self {
            Self::Single => msg::JointState::decode(bytes).map(|s| vec![s]),
            Self::Batches => msg::StateBatch::decode(bytes).map(|b| b.states),
        }
    }
}

/// Tells the states not published yet from the repeats, over both streams: each brings the
/// states in order and the batches lag the single states, so a state no later than the last
/// one published is a repeat — except the same step again on the same stream (an idle twin
/// republishes its last state, so that a late joiner sees the robot) and a step more than a
/// batch behind (a twin that restarted).
#[derive(Clone, Copy, Debug, Default)]
struct Repeats {
    /// The last state published: its step and the stream it came on.
    last: Option<(u64, StateStream)>,
}

impl Repeats {
    /// Whether the state of `step`, come on `stream`, is new (it then is the last one).
    fn is_new(&mut self, step: u64, stream: StateStream) -> bool {
        let lag = msg::MAX_BATCH as u64;
        let new = self.last.is_none_or(|(last, on)| {
            step > last || (step == last && stream == on) || step + lag < last
        });
        if new {
            self.last = Some((step, stream));
        }
        new
    }
}

/// What the bridge's states have published, for its info.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct StateCounts {
    /// Twin states received, decoded and new (each state once, whichever stream).
    pub states: u64,
    /// Samples put on `joint_states`.
    pub joint_states: u64,
    /// Samples put on `tf`.
    pub tf: u64,
    /// Samples put on `robot_joint_states`.
    pub robot_joint_states: u64,
}

/// The publishers of the twin's states and what they need, shared by the state callbacks
/// (behind a mutex) and the bridge's thread.
pub(crate) struct StateTopics {
    joint_states: RosPublisher,
    tf: RosPublisher,
    robot_joint_states: RosPublisher,
    converter: Converter,
    decimator: Decimator,
    /// Which states are new.
    seen: Repeats,
    /// Forward each new state to the bridge's thread (while a goal runs: its feedback).
    forward: bool,
    /// The joint angles of the last state.
    q_now: Option<JointVec>,
    /// State arrival → `joint_states` put, µs.
    latency: LatencyHistogram,
    counts: StateCounts,
}

impl StateTopics {
    /// The states' publishers, `joint_states` decimated by `decimator`.
    pub(crate) fn new(
        [joint_states, tf, robot_joint_states]: [RosPublisher; 3],
        converter: Converter,
        decimator: Decimator,
    ) -> StateTopics {
        StateTopics {
            joint_states,
            tf,
            robot_joint_states,
            converter,
            decimator,
            seen: Repeats::default(),
            forward: false,
            q_now: None,
            latency: LatencyHistogram::default(),
            counts: StateCounts::default(),
        }
    }

    /// The key expression of `joint_states`.
    pub(crate) fn joint_states_key(&self) -> &str {
        &self.joint_states.key
    }

    /// Forward new states to the bridge's thread, or stop.
    pub(crate) fn set_forward(&mut self, on: bool) {
        self.forward = on;
    }

    /// The joint angles of the last state, if one came.
    pub(crate) fn q_now(&self) -> Option<JointVec> {
        self.q_now
    }

    /// The counters and the latency's spread.
    pub(crate) fn counts(&self) -> (StateCounts, Spread) {
        (self.counts, self.latency.spread())
    }

    /// Publishes `state` if it is new: its joint state on `robot_joint_states` (ros2_control's
    /// topic hardware reads every state) and, if the rate lets it through, on `joint_states`
    /// with its transforms on `tf` (computed only then). Returns whether it was new; a time
    /// ROS cannot carry is a rejection.
    fn publish(
        &mut self,
        state: &msg::JointState,
        stream: StateStream,
        arrived: Instant,
        (rejected, key): (&RejectCounter, &str),
    ) -> bool {
        if !self.seen.is_new(state.step, stream) {
            return false;
        }
        self.counts.states += 1;
        self.q_now = Some(state.q);
        let Some(js) = self.converter.joint_state(state) else {
            let reason = format!("time {} s does not fit ROS's int32 seconds", state.sim_time);
            let kind = msg::JointState::KIND;
            rejected.reject(key, &DecodeError::Invalid { kind, reason });
            return true;
        };
        // One encoding for both topics; `joint_states` first (its latency is the one
        // measured), then ros2_control's topic hardware, which reads every state.
        let cdr = ZBytes::from(js.to_cdr());
        let admitted = self.decimator.admit(state.sim_time);
        if admitted && self.joint_states.put_cdr(cdr.clone()).is_some() {
            self.latency.record(micros(arrived.elapsed()));
            self.counts.joint_states += 1;
        }
        if self.robot_joint_states.put_cdr(cdr).is_some() {
            self.counts.robot_joint_states += 1;
        }
        // The time fitted the joint state's stamp: it fits the transforms' too.
        if admitted
            && let Some(tf) = self.converter.tf(state)
            && self.tf.put(&tf).is_some()
        {
            self.counts.tf += 1;
        }
        true
    }
}

/// The lock of the states' publishers, also if a callback panicked while holding it (what
/// it guards stays consistent: counters and the last state).
pub(crate) fn lock(topics: &Mutex<StateTopics>) -> MutexGuard<'_, StateTopics> {
    topics
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// What a state callback shares with the bridge.
#[derive(Clone)]
pub(crate) struct StateSink {
    /// The publishers.
    pub topics: Arc<Mutex<StateTopics>>,
    /// The bridge's queue, for the states forwarded to a goal's feedback.
    pub forward: SyncSender<Event>,
    /// Forwarded states the queue had no room for.
    pub dropped: [Arc<AtomicU64>; 2],
    /// Undecodable payloads and states whose time ROS cannot carry.
    pub rejected: Arc<RejectCounter>,
}

/// Subscribes to one of the twin's state streams: every new state is published on the ROS
/// topics from the callback, and forwarded to the bridge's thread while a goal runs (if the
/// queue is full, one more in both `dropped` counters: published, missing from the
/// feedback). The callback never waits: the twin's publishers block on congestion, so a
/// callback that waited would stall the twin.
pub(crate) fn subscribe_states(
    session: &Session,
    keys: &Keys,
    stream: StateStream,
    sink: &StateSink,
) -> anyhow::Result<Subscriber<()>> {
    let sink = sink.clone();
    let key = stream.key(keys);
    let declared = key.clone();
    session
        .declare_subscriber(&declared)
        .callback(move |s| {
            let arrived = Instant::now();
            let states = match stream.decode(&s.payload().to_bytes()) {
                Ok(states) => states,
                Err(e) => return sink.rejected.reject(&key, &e),
            };
            let mut topics = lock(&sink.topics);
            for state in states {
                let rejected = (&*sink.rejected, key.as_str());
                if topics.publish(&state, stream, arrived, rejected)
                    && topics.forward
                    && sink.forward.try_send(Event::State(state)).is_err()
                {
                    for d in &sink.dropped {
                        d.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to {declared}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::StateStream::{Batches, Single};
    use super::*;

    /// Admits the steps in order, each on its stream; returns those found new.
    fn new_ones(arrivals: &[(u64, StateStream)]) -> Vec<u64> {
        let mut seen = Repeats::default();
        arrivals
            .iter()
            .filter(|(step, stream)| seen.is_new(*step, *stream))
            .map(|(step, _)| *step)
            .collect()
    }

    #[test]
    fn batches_alone_pass_in_order_with_an_idle_republication() {
        let a = [
            (1, Batches),
            (2, Batches),
            (3, Batches),
            (3, Batches),
            (4, Batches),
        ];
        assert_eq!(new_ones(&a), [1, 2, 3, 3, 4]);
    }

    #[test]
    fn a_goal_s_single_states_and_their_lagging_batch_publish_each_state_once() {
        // Batches up to 2, then a goal: singles 3..=5 arrive before the batch 3..=5, a
        // republication of 5 comes on both streams, then the goal ends: batches again.
        let a = [
            (1, Batches),
            (2, Batches),
            (3, Single),
            (4, Single),
            (3, Batches),
            (5, Single),
            (4, Batches),
            (5, Batches),
            (5, Single),
            (5, Batches),
            (6, Batches),
        ];
        assert_eq!(new_ones(&a), [1, 2, 3, 4, 5, 5, 6]);
    }

    #[test]
    fn a_batch_ahead_of_the_single_states_wins_and_they_are_repeats() {
        let a = [
            (7, Batches),
            (8, Batches),
            (7, Single),
            (8, Single),
            (9, Single),
        ];
        assert_eq!(new_ones(&a), [7, 8, 9]);
    }

    #[test]
    fn a_restarted_twin_s_states_are_new_only_more_than_a_batch_behind() {
        let far = msg::MAX_BATCH as u64 + 100;
        let near = msg::MAX_BATCH as u64 - 1;
        assert_eq!(new_ones(&[(far, Batches), (0, Batches)]), [far, 0]);
        assert_eq!(new_ones(&[(near, Batches), (0, Batches)]), [near]);
    }
}

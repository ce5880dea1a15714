//! The twin's states on ROS 2's topics: each state becomes a `sensor_msgs/JointState` on
//! `joint_states` and `robot_joint_states` and a `tf2_msgs/TFMessage` on `tf`, published from
//! the Zenoh callback that received it.
//!
//! Why from the callback and not from the bridge's thread: the hop to a thread that sleeps
//! until a state comes cost more than converting and putting it (in one real-time run of
//! `octotwin bench --ros2`, release build, the 2-core host: 24 µs median and 79 µs p99 from a
//! state's arrival to the thread, of 39 µs and 104 µs to its `joint_states` put). The puts
//! drop on congestion: Zenoh waits at most `wait_before_drop` (1 ms by default) before the
//! first drop on a congested link and then drops at once while it stays congested, so a
//! stalled ROS subscriber loses samples and delays the callback — hence the twin's next
//! publications to the bridge — by at most that now and then, never holds it. The bridge's
//! thread takes the lock only for a moment, to read the counters and the last joint angles.
//!
//! The ROS topics are published from the twin's state batches (`twin/states`) alone, which
//! hold every state the twin publishes, in order, republications included: so each goes out
//! once, in order, by construction. While a goal runs the bridge also subscribes to the single
//! states (`twin/state`), but only to forward them to its thread for the goal's feedback,
//! which pairs each setpoint with the state of its period as they arrive (a batch of 16
//! lockstep periods comes after its setpoints). Publishing from whichever stream came first
//! was tried and dropped: no rule on steps alone tells an idle twin's republication from the
//! other stream's copy of it in every interleaving (a model check of random interleavings
//! found states published twice or lost, and a test here saw a republication twice).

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

/// What the bridge's states have published, for its info.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct StateCounts {
    /// Twin states received in batches and decoded.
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
            q_now: None,
            latency: LatencyHistogram::default(),
            counts: StateCounts::default(),
        }
    }

    /// The key expression of `joint_states`.
    pub(crate) fn joint_states_key(&self) -> &str {
        &self.joint_states.key
    }

    /// The joint angles of the last state, if one came.
    pub(crate) fn q_now(&self) -> Option<JointVec> {
        self.q_now
    }

    /// The counters and the latency's spread.
    pub(crate) fn counts(&self) -> (StateCounts, Spread) {
        (self.counts, self.latency.spread())
    }

    /// Publishes `state`: its joint state on `robot_joint_states` (ros2_control's topic
    /// hardware reads every state) and, if the rate lets it through, on `joint_states` with
    /// its transforms on `tf` (computed only then). A time ROS cannot carry is a rejection.
    fn publish(
        &mut self,
        state: &msg::JointState,
        arrived: Instant,
        (rejected, key): (&RejectCounter, &str),
    ) {
        self.counts.states += 1;
        self.q_now = Some(state.q);
        let Some(js) = self.converter.joint_state(state) else {
            let reason = format!("time {} s does not fit ROS's int32 seconds", state.sim_time);
            let kind = msg::JointState::KIND;
            return rejected.reject(key, &DecodeError::Invalid { kind, reason });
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
    /// The bridge's queue, for the single states forwarded to a goal's feedback.
    pub forward: SyncSender<Event>,
    /// Forwarded states the queue had no room for.
    pub dropped: [Arc<AtomicU64>; 2],
    /// Undecodable payloads and states whose time ROS cannot carry.
    pub rejected: Arc<RejectCounter>,
}

/// Subscribes to one of the twin's state streams: the states of the batches are published
/// on the ROS topics from the callback; the single states (subscribed to while a goal runs)
/// are forwarded to the bridge's thread for the goal's feedback (if the queue is full, one
/// more in both `dropped` counters). The callback never waits for the bridge's thread (the
/// twin's publishers block on congestion, so a callback that waited would stall the twin);
/// its puts wait at most Zenoh's `wait_before_drop` on a congested link (module docs).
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
            if stream == StateStream::Single {
                for state in states {
                    if sink.forward.try_send(Event::State(state)).is_err() {
                        sink.dropped.iter().for_each(|d| {
                            d.fetch_add(1, Ordering::Relaxed);
                        });
                    }
                }
                return;
            }
            let mut topics = lock(&sink.topics);
            for state in &states {
                topics.publish(state, arrived, (&sink.rejected, &key));
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to {declared}: {e}"))
}

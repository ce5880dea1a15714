//! The bridge on Zenoh: one ROS 2 node, as rmw_zenoh declares one, whose publishers carry
//! the twin's states.
//!
//! The twin's states are converted and published from the Zenoh callbacks that receive them
//! (module `states`); every other callback only queues what arrives (a trajectory, a
//! command, an info query) for the bridge's own thread; if the queue is ever full the message
//! is dropped and counted. `/robot_description` is transient local: it is put once at start and kept
//! for late joiners the way a zenoh-ext advanced publisher with a cache keeps it (rmw_zenoh's
//! publishers are advanced publishers): a queryable and a liveliness token on
//! `<key>/@adv/pub/<zid>/<eid>/_`, which an advanced subscriber with history queries when it
//! starts and whenever such a token appears.
//!
//! The shadow twin's alarms go out on `octotwin/alarms` as their octotwin JSON in a
//! `std_msgs/String`.
//!
//! `octotwin/joint_trajectory` takes `trajectory_msgs/JointTrajectory`: each becomes a plan
//! ([`crate::trajectory`]) sent to the controller from a thread of its own, one run at a time;
//! what is refused — by the bridge (bad CDR, no attachment, bad content, a run in progress)
//! or by the controller (with its reason) — is counted in the info, and moves nothing. The
//! `FollowJointTrajectory` action ([`crate::action_server`]) runs its goals the same way; a
//! cancel asks the controller to stop the goal's run.
//!
//! `robot_joint_states` and `robot_joint_commands` are the topic pair of ros2_control's
//! topic hardware ([`crate::stream`]): every state out, streamed position commands in, each
//! put to the controller as a setpoint of a streaming run.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::anyhow;
use octotwin_core::client::{CellClient, SubmitError, block_on, fresh_run_id};
use octotwin_core::codec::RejectCounter;
use octotwin_core::histogram::Spread;
use octotwin_core::msg::RunRecord;
use octotwin_core::{Component, DecodeError, Keys, Message, Robot, msg};
use serde::{Deserialize, Serialize};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

use crate::action::{GoalIdRequest, GoalInfo, SendGoalRequest, error_code};
use crate::action_server;
use crate::action_server::{ActionServer, Service};
use crate::bridge::{Converter, Decimator};
use crate::entity::{RosPublisher, subscribe_ros};
use crate::msgs::{JointState, JointTrajectory, RosMessage, StringMsg, TfMessage, Time};
use crate::rmw::{
    Attachment, DEFAULT_QOS, Durability, EntityKind, NodeId, Qos, Token, TopicInfo, qualify,
};
use crate::states::{StateSink, StateStream, StateTopics, lock, subscribe_states};
use crate::stream::CommandStream;

/// Capacity of the queue between Zenoh's callbacks and the bridge's thread.
const QUEUE: usize = 4096;

/// How the bridge names itself on ROS 2 and what it publishes.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Ros2Config {
    /// `ROS_DOMAIN_ID`: the first chunk of every key.
    pub domain: u32,
    /// The node's namespace; its topics are relative to it.
    pub namespace: String,
    /// The node's name.
    pub node: String,
    /// Publish at most this many states per second of the twin's time (all without).
    pub rate_hz: Option<f64>,
}

/// The bridge's `info`: its configuration and counters. Kept in this crate until the wire
/// types in `octotwin_core::msg` take it in.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Ros2Info {
    /// The configuration (absent in `Default`).
    pub config: Option<Ros2Config>,
    /// Twin states received (in the twin's state batches) and decoded.
    pub states: u64,
    /// `sensor_msgs/JointState` samples published on `joint_states`.
    pub joint_states: u64,
    /// `tf2_msgs/TFMessage` samples published on `tf`.
    pub tf: u64,
    /// Late joiners answered with the robot description.
    pub description_replies: u64,
    /// Messages and queries dropped because the queue to the bridge's thread was full
    /// (states forwarded to a goal's feedback among them).
    pub dropped: u64,
    /// Single states of a goal's run not forwarded to its feedback because the queue was
    /// full (also in `dropped`; they are published from the batches all the same). The
    /// states the twin published are in `states`, or in a payload counted once among
    /// `rejected` (a batch that does not decode is one).
    pub states_dropped: u64,
    /// Input refused by the bridge: undecodable twin state payloads (a batch counts once) or
    /// states whose time ROS cannot carry; trajectories without rmw_zenoh's attachment, of malformed CDR, of bad content,
    /// or sent while a run is in progress.
    pub rejected: u64,
    /// Trajectories received on `octotwin/joint_trajectory`.
    pub trajectories: u64,
    /// Plans the controller refused (or could not be reached for).
    pub refused: u64,
    /// The reason of the last refusal, by the bridge or the controller.
    pub last_refusal: Option<String>,
    /// Runs that ended with a record.
    pub runs: u64,
    /// The last of them: run id, outcome and its reason.
    pub last_run: Option<(u64, msg::RunOutcome, Option<String>)>,
    /// FollowJointTrajectory goals received.
    pub goals: u64,
    /// Cancel requests.
    pub cancels: u64,
    /// Cancel requests refused: an unknown or ended goal, or a run the controller did not
    /// stop.
    pub cancels_refused: u64,
    /// `sensor_msgs/JointState` samples published on `robot_joint_states`.
    pub robot_joint_states: u64,
    /// Commands received on `robot_joint_commands` (the refused ones among `rejected`).
    pub commands: u64,
    /// Setpoints put to the controller from them.
    pub setpoints: u64,
    /// Streaming runs opened by them.
    pub streams: u64,
    /// A twin state's arrival at the bridge to its `joint_states` sample put, µs (decoding,
    /// converting, encoding and the put, in the callback; for a batch, the states before it
    /// in the batch too: in lockstep up to 16 states' work, in real time one).
    pub latency: Spread,
    /// Shadow-twin alarms republished on `octotwin/alarms`.
    pub alarms: u64,
}

/// What the bridge's thread gets from the callbacks.
pub(crate) enum Event {
    /// A single twin state of a goal's run, for its feedback (published from the batches).
    State(msg::JointState),
    Info(Query),
    /// A trajectory's payload, or why its sample was refused.
    Trajectory(Result<Vec<u8>, String>),
    /// The controller's answer to the plan of run `.0`.
    PlanAnswer(u64, Result<(), SubmitError>),
    /// A run record of the cell.
    Record(Vec<u8>),
    /// A shadow-twin alarm.
    Alarm(Vec<u8>),
    /// A query to one of the action's services.
    Action(Service, Query),
    /// A command's payload on `robot_joint_commands`, or why its sample was refused.
    Command(Result<Vec<u8>, String>),
    /// The controller's answer to the stop of run `.0`, asked by a cancel request.
    Stopped(u64, Query, Attachment, Result<u64, SubmitError>),
    /// A controller setpoint (subscribed to while a goal runs, for its feedback).
    Setpoint(Vec<u8>),
}

/// The transient-local `robot_description`: its publisher and what answers late joiners.
struct Description {
    _publisher: RosPublisher,
    _cache: Queryable<()>,
    _detection: LivelinessToken,
}

impl Description {
    /// Declares the publisher (entity `eid`), puts `urdf` once, and keeps it for late joiners.
    fn declare(
        session: &Session,
        node: &NodeId,
        eid: u64,
        urdf: &str,
        replies: Arc<AtomicU64>,
    ) -> anyhow::Result<Description> {
        let qos = Qos {
            durability: Durability::TransientLocal,
            depth: 1,
            ..DEFAULT_QOS
        };
        let topic = TopicInfo::of::<StringMsg>(&qualify(&node.namespace, "robot_description"), qos);
        let mut publisher = RosPublisher::declare(session, node, eid, topic)?;
        let msg = StringMsg { data: urdf.into() };
        let attachment = publisher
            .put(&msg)
            .ok_or_else(|| anyhow!("the robot description could not be put"))?;
        // zenoh-ext's advanced publisher: `<key>/@adv/pub/<zid>/<eid>/_` (`_`: no metadata).
        let cache_key = format!("{}/@adv/pub/{}/{eid}/_", publisher.key, node.zid);
        let (key, payload) = (publisher.key.clone(), msg.to_cdr());
        let cache = session
            .declare_queryable(cache_key.clone())
            .complete(true)
            .callback(move |query| {
                // The cached sample as it was put: on the data key, with its attachment.
                let sent = query
                    .reply(key.clone(), payload.clone())
                    .attachment(attachment.encode().to_vec())
                    .wait();
                match sent {
                    Ok(()) => {
                        replies.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => tracing::warn!("answering a late joiner of {key}: {e}"),
                }
            })
            .wait()
            .map_err(|e| anyhow!("queryable {cache_key}: {e}"))?;
        let detection = session
            .liveliness()
            .declare_token(cache_key.clone())
            .wait()
            .map_err(|e| anyhow!("liveliness token {cache_key}: {e}"))?;
        Ok(Description {
            _publisher: publisher,
            _cache: cache,
            _detection: detection,
        })
    }
}

/// The bridge's node: its token and its publishers.
struct Node {
    _token: LivelinessToken,
    /// `joint_states`, `tf` and `robot_joint_states`, published by the state callbacks.
    states: Arc<Mutex<StateTopics>>,
    _description: Description,
    _trajectory: (Subscriber<()>, LivelinessToken),
    action: ActionServer,
    alarms: RosPublisher,
    _commands: (Subscriber<()>, LivelinessToken),
}

impl Node {
    /// Declares the node `node` with its publishers (entity ids 1, 2, 3 after the node's 0),
    /// its trajectory subscription (4), the action (5–9), which queue on `tx`, the alarms'
    /// publisher (10), and ros2_control's topic pair: the state publisher (11) and the
    /// command subscription (12), which queues on `tx`.
    fn declare(
        session: &Session,
        node: &NodeId,
        urdf: &str,
        replies: Arc<AtomicU64>,
        tx: &SyncSender<Event>,
        (converter, decimator): (Converter, Decimator),
    ) -> anyhow::Result<Node> {
        let token = Token {
            node: node.clone(),
            eid: node.nid,
            kind: EntityKind::Node,
            topic: None,
        };
        let token = session
            .liveliness()
            .declare_token(token.to_string())
            .wait()
            .map_err(|e| anyhow!("node token: {e}"))?;
        let qos = |depth| Qos {
            depth,
            ..DEFAULT_QOS
        };
        let ns = &node.namespace;
        let js = TopicInfo::of::<JointState>(&qualify(ns, "joint_states"), qos(10));
        let tf = TopicInfo::of::<TfMessage>(&qualify(ns, "tf"), qos(100));
        let alarms = TopicInfo::of::<StringMsg>(&qualify(ns, "octotwin/alarms"), qos(10));
        let joint_states = RosPublisher::declare(session, node, 1, js)?;
        let tf = RosPublisher::declare(session, node, 2, tf)?;
        let description = Description::declare(session, node, 3, urdf, replies)?;
        let trajectory = subscribe_trajectories(session, node, 4, tx)?;
        let action = ActionServer::declare(session, node, 5, {
            let tx = tx.clone();
            // A full queue drops the query: the client's call times out.
            move |service, query| drop(tx.try_send(Event::Action(service, query)))
        })?;
        let alarms = RosPublisher::declare(session, node, 10, alarms)?;
        let robot_joint_states =
            RosPublisher::declare(session, node, 11, crate::stream::states_topic(node))?;
        let publishers = [joint_states, tf, robot_joint_states];
        Ok(Node {
            _token: token,
            states: Arc::new(Mutex::new(StateTopics::new(
                publishers, converter, decimator,
            ))),
            _description: description,
            _trajectory: trajectory,
            action,
            alarms,
            _commands: crate::stream::subscribe_commands(session, node, 12, {
                let tx = tx.clone();
                // A full queue drops the command: the stream's next one replaces it.
                move |payload| drop(tx.try_send(Event::Command(payload)))
            })?,
        })
    }
}

/// What [`run`] needs besides the session.
pub struct Options {
    /// Names and rate.
    pub config: Ros2Config,
    /// The URDF text published on `robot_description` (the one `robot` was read from).
    pub urdf: String,
    /// Set (by a signal handler) to stop.
    pub stop: Arc<AtomicBool>,
    /// The nice value the calling thread (the bridge's own: trajectories, the action,
    /// commands) runs at from the start (0: unchanged). See [`yield_cpu`].
    pub nice: i32,
}

/// Lowers the calling thread's CPU priority to `nice` (Linux: the value is per thread, and
/// threads it starts inherit it; Zenoh's own threads, started with the session, keep
/// theirs).
///
/// Why: on a host short of CPU a thread of the same priority that wakes preempts the twin's
/// or the controller's, and every such preemption lands on the loop's round trip. The
/// states are published from Zenoh's callbacks, which keep their priority; the bridge's
/// thread wakes for the rest, and for every state of a goal's run (its feedback). At a lower
/// priority it takes the CPU the cell leaves; when that is too little its queue fills and
/// events are dropped (counted), but no callback waits for it. A refusal is logged.
pub fn yield_cpu(nice: i32) {
    if nice == 0 {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        // SAFETY: a plain syscall on the calling thread (who 0: on Linux the calling
        // thread, not the whole process); it reads no memory of ours.
        let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
        if rc != 0 {
            tracing::warn!("nice {nice}: {}", std::io::Error::last_os_error());
        }
    }
    #[cfg(not(target_os = "linux"))]
    tracing::warn!("nice {nice}: only on Linux");
}

/// Runs the bridge until `options.stop` is set; returns its final counters.
pub fn run(
    session: &Session,
    keys: &Keys,
    robot: &Robot,
    options: Options,
) -> anyhow::Result<Ros2Info> {
    let Options {
        config,
        urdf,
        stop,
        nice,
    } = options;
    let converter = Converter::new(robot.clone(), &urdf)?;
    let node_id = NodeId {
        domain: config.domain,
        zid: session.zid().to_string(),
        nid: 0,
        enclave: "/".into(),
        namespace: config.namespace.clone(),
        name: config.node.clone(),
    };
    let replies = Arc::new(AtomicU64::new(0));
    let (tx, rx) = mpsc::sync_channel(QUEUE);
    let publishing = (converter, Decimator::new(config.rate_hz));
    let mut node = Node::declare(session, &node_id, &urdf, replies.clone(), &tx, publishing)?;
    let dropped = Arc::new(AtomicU64::new(0));
    let states_dropped = Arc::new(AtomicU64::new(0));
    let sink = StateSink {
        topics: node.states.clone(),
        forward: tx.clone(),
        dropped: [dropped.clone(), states_dropped.clone()],
        rejected: Arc::new(RejectCounter::default()),
    };
    let _subs = [
        subscribe_states(session, keys, StateStream::Batches, &sink)?,
        subscribe(session, keys.run_records(), &tx, &dropped, Event::Record)?,
        subscribe(session, keys.shadow_alarm(), &tx, &dropped, Event::Alarm)?,
    ];
    let _info = serve_info(session, keys, &tx, &dropped)?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Component::Ros2))
        .wait()
        .map_err(|e| anyhow!("liveliness token: {e}"))?;
    tracing::info!(
        cell = keys.prefix(),
        node = node_id.name,
        domain = node_id.domain,
        joint_states = lock(&node.states).joint_states_key(),
        "ROS 2 bridge up"
    );
    let mut bridge = Bridge {
        keys,
        robot,
        session: session.clone(),
        events: tx,
        dropped: dropped.clone(),
        sink,
        running: None,
        setpoints: None,
        single_states: None,
        stream: CommandStream::default(),
        info: Ros2Info {
            config: Some(config),
            ..Ros2Info::default()
        },
    };
    yield_cpu(nice);
    let counters = Counters {
        dropped,
        states_dropped,
        replies,
    };
    bridge.serve(&rx, &stop, &mut node, &counters);
    Ok(bridge.info_now(&counters))
}

/// The subscription to `octotwin/joint_trajectory` (entity `eid` of `node`) with its token:
/// payloads with rmw_zenoh's attachment are queued on `tx`, others are queued as refused
/// (rmw_zenoh itself drops samples without one).
fn subscribe_trajectories(
    session: &Session,
    node: &NodeId,
    eid: u64,
    tx: &SyncSender<Event>,
) -> anyhow::Result<(Subscriber<()>, LivelinessToken)> {
    let topic = TopicInfo::of::<JointTrajectory>(
        &qualify(&node.namespace, "octotwin/joint_trajectory"),
        Qos {
            depth: 10,
            ..DEFAULT_QOS
        },
    );
    let tx = tx.clone();
    // A full queue drops the trajectory: nothing moves, the sender sees no run.
    subscribe_ros(session, node, eid, topic, move |event| {
        let _ = tx.try_send(Event::Trajectory(event));
    })
}

/// Queues every payload on `key` on `tx` as `wrap` makes it an event (counted in `dropped`
/// if the queue is full).
fn subscribe(
    session: &Session,
    key: String,
    tx: &SyncSender<Event>,
    dropped: &Arc<AtomicU64>,
    wrap: fn(Vec<u8>) -> Event,
) -> anyhow::Result<Subscriber<()>> {
    let (tx, dropped) = (tx.clone(), dropped.clone());
    session
        .declare_subscriber(key.clone())
        .callback(move |s| {
            let bytes = s.payload().to_bytes().into_owned();
            if tx.try_send(wrap(bytes)).is_err() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))
}

/// Queues the bridge's info queries on `tx`.
fn serve_info(
    session: &Session,
    keys: &Keys,
    tx: &SyncSender<Event>,
    dropped: &Arc<AtomicU64>,
) -> anyhow::Result<Queryable<()>> {
    let (tx, dropped) = (tx.clone(), dropped.clone());
    session
        .declare_queryable(keys.info(Component::Ros2))
        .callback(move |q| {
            if tx.try_send(Event::Info(q)).is_err() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| anyhow!("info queryable: {e}"))
}

/// The counters the callbacks keep.
struct Counters {
    dropped: Arc<AtomicU64>,
    states_dropped: Arc<AtomicU64>,
    replies: Arc<AtomicU64>,
}

/// The bridge's thread: trajectories, the action, commands, alarms and info, and the counters.
struct Bridge<'a> {
    keys: &'a Keys,
    robot: &'a Robot,
    /// For the threads that submit plans.
    session: Session,
    /// Where those threads report the end of their run.
    events: SyncSender<Event>,
    /// Events the queue had no room for.
    dropped: Arc<AtomicU64>,
    /// What the state callbacks share: the publishers, the counters of rejections.
    sink: StateSink,
    /// The run of a trajectory in progress (from sending its plan to its record).
    running: Option<u64>,
    /// The subscription to the controller's setpoints while a goal's run is in progress:
    /// its feedback's desired points (otherwise the controller publishes them to nobody
    /// more, which costs the lockstep loop nothing).
    setpoints: Option<Subscriber<()>>,
    /// The subscription to the twin's single states while a goal's run is in progress: its
    /// feedback pairs each due setpoint with the state of its period as they arrive, which
    /// the batches (one every 16 periods in lockstep; the ROS topics come from them) come
    /// too late for.
    single_states: Option<Subscriber<()>>,
    /// The streaming run of ros2_control's commands.
    stream: CommandStream,
    info: Ros2Info,
}

impl Bridge<'_> {
    fn serve(
        &mut self,
        rx: &Receiver<Event>,
        stop: &AtomicBool,
        node: &mut Node,
        counters: &Counters,
    ) {
        while !stop.load(Ordering::Relaxed) {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(Event::State(state)) => self.state(&state, node),
                Ok(Event::Info(query)) => {
                    let info = self.info_now(counters);
                    octotwin_core::session::reply_info(
                        &query,
                        Component::Ros2,
                        self.keys,
                        self.robot,
                        &info,
                    );
                }
                Ok(Event::Trajectory(payload)) => self.trajectory(payload),
                Ok(Event::PlanAnswer(run_id, answer)) => self.plan_answer(run_id, answer, node),
                Ok(Event::Record(bytes)) => self.record(&bytes, node),
                Ok(Event::Alarm(bytes)) => self.alarm(&bytes, node),
                Ok(Event::Action(service, query)) => self.action(service, query, node),
                Ok(Event::Command(payload)) => self.command(payload),
                Ok(Event::Stopped(run_id, query, attachment, answer)) => {
                    self.stopped(run_id, &query, &attachment, answer, node);
                }
                Ok(Event::Setpoint(bytes)) => self.setpoint(&bytes, node),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
    }

    /// A twin state of a goal's run: its feedback's.
    fn state(&mut self, state: &msg::JointState, node: &mut Node) {
        if let Some(stamp) = Time::from_secs(state.sim_time) {
            node.action.state(self.running, stamp, state);
        }
    }

    /// Turns a trajectory into a plan and submits it from a thread of its own, or refuses it.
    fn trajectory(&mut self, payload: Result<Vec<u8>, String>) {
        self.info.trajectories += 1;
        let plan = payload.and_then(|bytes| {
            let traj =
                JointTrajectory::from_cdr(&bytes).map_err(|e| format!("malformed CDR: {e}"))?;
            if self.running.is_some() {
                return Err("a run is in progress: send the trajectory when it has ended".into());
            }
            let q_now = lock(&self.sink.topics)
                .q_now()
                .ok_or("no twin state yet: the start is unknown")?;
            crate::trajectory::to_plan(&traj, &q_now, fresh_run_id())
        });
        match plan {
            Ok(plan) => self.submit(plan),
            Err(reason) => self.refuse("JointTrajectory", "octotwin/joint_trajectory", reason),
        }
    }

    /// Counts and logs input the bridge refuses, keeping the reason for the info.
    fn refuse(&mut self, kind: &'static str, key: &str, reason: String) {
        let err = DecodeError::Invalid {
            kind,
            reason: reason.clone(),
        };
        self.sink.rejected.reject(key, &err);
        self.info.last_refusal = Some(reason);
    }

    /// Sends `plan` to the controller from a thread of its own; the run is in progress from
    /// now until its record (or the controller's refusal).
    fn submit(&mut self, plan: msg::Plan) {
        self.running = Some(plan.run_id);
        let (session, keys) = (self.session.clone(), self.keys.clone());
        let events = self.events.clone();
        // The answer comes within the client's query timeout; the record, however long the
        // run takes (a lockstep run on a loaded host has no wall-clock bound), on `Record`.
        std::thread::spawn(move || {
            let client = CellClient {
                session: &session,
                keys: &keys,
            };
            let answer = block_on(client.send(&plan))
                .unwrap_or_else(|e| Err(SubmitError::Unavailable(e.to_string())));
            let _ = events.send(Event::PlanAnswer(plan.run_id, answer));
        });
    }

    /// Subscribes to the controller's setpoints and the twin's single states (forwarded to
    /// this thread) for the goal about to run: its feedback is made of them, so without the
    /// subscriptions the goal runs without feedback.
    fn follow_setpoints(&mut self) {
        let single = StateStream::Single;
        match subscribe_states(&self.session, self.keys, single, &self.sink) {
            Ok(sub) => self.single_states = Some(sub),
            Err(e) => tracing::warn!("the goal runs without feedback: {e}"),
        }
        let key = self.keys.setpoint();
        match subscribe(
            &self.session,
            key,
            &self.events,
            &self.dropped,
            Event::Setpoint,
        ) {
            Ok(sub) => self.setpoints = Some(sub),
            Err(e) => tracing::warn!("the goal runs without feedback: {e}"),
        }
    }

    /// The run in progress has ended: no run, no setpoints, no single states.
    fn run_over(&mut self) {
        self.running = None;
        self.setpoints = None;
        self.single_states = None;
    }

    /// A controller setpoint, for the running goal's feedback.
    fn setpoint(&mut self, bytes: &[u8], node: &mut Node) {
        match msg::Setpoint::decode(bytes) {
            Ok(setpoint) => node.action.setpoint(&setpoint),
            Err(e) => self.sink.rejected.reject(&self.keys.setpoint(), &e),
        }
    }

    /// Counts the controller's refusal of a trajectory's plan (an acceptance waits for the
    /// record).
    fn plan_answer(&mut self, run_id: u64, answer: Result<(), SubmitError>, node: &mut Node) {
        if let Err(e) = answer {
            tracing::warn!(run_id, "trajectory not run: {e}");
            self.info.refused += 1;
            self.info.last_refusal = Some(e.to_string());
            if self.running == Some(run_id) {
                self.run_over();
            }
            let code = error_code::INVALID_GOAL;
            node.action.run_ended(run_id, false, code, e.to_string());
        }
    }

    /// The end of the trajectory's run, if this is its record (other runs' records are not
    /// the bridge's business).
    fn record(&mut self, bytes: &[u8], node: &mut Node) {
        let Ok(record) = RunRecord::decode(bytes) else {
            return;
        };
        if self.stream.run_id() == Some(record.run_id) {
            self.stream.ended(record.run_id);
            self.info.last_run = Some((record.run_id, record.outcome, record.reason.clone()));
        }
        if self.running == Some(record.run_id) {
            self.run_over();
            self.info.runs += 1;
            let completed = record.outcome == msg::RunOutcome::Completed;
            let reason = run_failure(&record);
            let code = error_code::PATH_TOLERANCE_VIOLATED;
            node.action
                .run_ended(record.run_id, completed, code, reason);
            self.info.last_run = Some((record.run_id, record.outcome, record.reason));
        }
    }

    /// Republishes a shadow-twin alarm as its JSON (octotwin's wire format of `ShadowAlarm`)
    /// in a `std_msgs/String`.
    fn alarm(&mut self, bytes: &[u8], node: &mut Node) {
        match msg::ShadowAlarm::decode(bytes) {
            Ok(alarm) => {
                let text = String::from_utf8_lossy(&alarm.encode()).into_owned();
                if node.alarms.put(&StringMsg { data: text }).is_some() {
                    self.info.alarms += 1;
                }
            }
            Err(e) => {
                self.sink.rejected.reject(&self.keys.shadow_alarm(), &e);
                self.info.last_refusal = Some(e.to_string());
            }
        }
    }

    /// A query to the action: a goal, a result request or a cancel request.
    fn action(&mut self, service: Service, query: Query, node: &mut Node) {
        let key = query.key_expr().to_string();
        let refused = |bridge: &mut Self, query: &Query, reason: String| {
            if let Err(e) = query.reply_err(reason.clone().into_bytes()).wait() {
                tracing::warn!("replying on {}: {e}", query.key_expr());
            }
            bridge.refuse("FollowJointTrajectory", &key, reason);
        };
        match service {
            Service::SendGoal => match action_server::request::<SendGoalRequest>(&query) {
                Ok((attachment, request)) => {
                    self.info.goals += 1;
                    let plan = self.goal_plan(&request);
                    let joints = joints_of(&request.goal.trajectory.joint_names);
                    let run = plan.as_ref().map(|p| p.run_id).map_err(Clone::clone);
                    node.action
                        .accept(&query, &attachment, request.goal_id, joints, run);
                    match plan {
                        Ok(plan) => {
                            self.follow_setpoints();
                            self.submit(plan);
                        }
                        Err((_, reason)) => self.refuse("FollowJointTrajectory", &key, reason),
                    }
                }
                Err(reason) => refused(self, &query, reason),
            },
            Service::GetResult => match action_server::request::<GoalIdRequest>(&query) {
                Ok((attachment, r)) => node.action.get_result(query, attachment, r.goal_id),
                Err(reason) => refused(self, &query, reason),
            },
            Service::CancelGoal => match action_server::request::<GoalInfo>(&query) {
                Ok((attachment, goal)) => self.cancel(query, attachment, &goal, node),
                Err(reason) => refused(self, &query, reason),
            },
        }
    }

    /// A cancel request: the goal's run stopped by the controller, asked from a thread of
    /// its own (the answer comes back as [`Event::Stopped`]), or the request refused.
    fn cancel(&mut self, query: Query, attachment: Attachment, goal: &GoalInfo, node: &mut Node) {
        self.info.cancels += 1;
        let run_id = match node.action.cancel_request(goal) {
            Ok(run_id) => run_id,
            Err(code) => {
                self.info.cancels_refused += 1;
                return action_server::cancel_refused(&query, &attachment, code);
            }
        };
        let (session, keys, events) =
            (self.session.clone(), self.keys.clone(), self.events.clone());
        std::thread::spawn(move || {
            let client = CellClient {
                session: &session,
                keys: &keys,
            };
            let by = "a ROS 2 FollowJointTrajectory cancel";
            let answer = block_on(client.stop(Some(run_id), by))
                .unwrap_or_else(|e| Err(SubmitError::Unavailable(e.to_string())));
            let _ = events.send(Event::Stopped(run_id, query, attachment, answer));
        });
    }

    /// The controller's answer to the stop a cancel asked for.
    fn stopped(
        &mut self,
        run_id: u64,
        query: &Query,
        attachment: &Attachment,
        answer: Result<u64, SubmitError>,
        node: &mut Node,
    ) {
        if let Err(e) = &answer {
            tracing::warn!(run_id, "cancel not carried out: {e}");
            self.info.cancels_refused += 1;
            self.info.last_refusal = Some(e.to_string());
        }
        node.action
            .cancel_answer(query, attachment, run_id, answer.is_ok());
    }

    /// A command of ros2_control's topic hardware: a setpoint put to the controller, or
    /// refused (counted, with its reason).
    fn command(&mut self, payload: Result<Vec<u8>, String>) {
        self.info.commands += 1;
        let setpoint = payload.and_then(|bytes| {
            let cmd = crate::stream::decode_command(&bytes)?;
            if self.running.is_some() {
                return Err("a trajectory's run is in progress: commands wait for its end".into());
            }
            let q_now = lock(&self.sink.topics)
                .q_now()
                .ok_or("no twin state yet: the start is unknown")?;
            self.stream.setpoint(&cmd, &q_now, self.robot)
        });
        let setpoint = match setpoint {
            Ok(sp) => sp,
            Err(reason) => return self.refuse("JointState", crate::stream::COMMANDS_TOPIC, reason),
        };
        if setpoint.seq == 1 {
            self.info.streams += 1;
        }
        let put = self
            .session
            .put(self.keys.controller_stream(), setpoint.encode())
            .encoding(msg::StreamSetpoint::encoding())
            .express(true)
            .wait();
        match put {
            Ok(()) => self.info.setpoints += 1,
            Err(e) => tracing::warn!("putting a setpoint: {e}"),
        }
    }

    /// The plan of a goal, or its error code and reason.
    fn goal_plan(&self, request: &SendGoalRequest) -> Result<msg::Plan, (i32, String)> {
        let trajectory = &request.goal.trajectory;
        crate::trajectory::joint_indices(&trajectory.joint_names)
            .map_err(|r| (error_code::INVALID_JOINTS, r))?;
        let invalid = |r| (error_code::INVALID_GOAL, r);
        if self.running.is_some() {
            return Err(invalid(
                "a run is in progress: send the goal when it has ended".into(),
            ));
        }
        let q_now = lock(&self.sink.topics)
            .q_now()
            .ok_or_else(|| invalid("no twin state yet".into()))?;
        crate::trajectory::to_plan(trajectory, &q_now, fresh_run_id()).map_err(invalid)
    }

    fn info_now(&self, counters: &Counters) -> Ros2Info {
        let (published, latency) = lock(&self.sink.topics).counts();
        Ros2Info {
            dropped: counters.dropped.load(Ordering::Relaxed),
            states_dropped: counters.states_dropped.load(Ordering::Relaxed),
            rejected: self.sink.rejected.count(),
            description_replies: counters.replies.load(Ordering::Relaxed),
            states: published.states,
            joint_states: published.joint_states,
            tf: published.tf,
            robot_joint_states: published.robot_joint_states,
            latency,
            ..self.info.clone()
        }
    }
}

/// The goal's joints by index and name (the known ones; unknown names end the goal first).
fn joints_of(names: &[String]) -> Vec<(usize, String)> {
    names
        .iter()
        .filter_map(|n| {
            let j =
                (0..octotwin_core::JOINTS).find(|j| octotwin_core::robot::joint_name(*j) == *n)?;
            Some((j, n.clone()))
        })
        .collect()
}

/// Why a run did not complete, in words: the trip (joint, limit, value, level, time) or the
/// record's reason.
fn run_failure(record: &RunRecord) -> String {
    match (&record.trip, &record.reason) {
        (Some(t), _) => format!(
            "tripped at {:.3} s: joint {} {:?} {:.4} beyond its trip level {:.4}",
            t.time,
            octotwin_core::robot::joint_name(t.joint),
            t.kind,
            t.value,
            t.level
        ),
        (None, Some(reason)) => reason.clone(),
        (None, None) => format!("{:?}", record.outcome),
    }
}

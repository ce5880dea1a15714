//! The `FollowJointTrajectory` action server on Zenoh: its three service queryables, its
//! feedback and status publishers with their tokens, and the goals it knows.
//!
//! Every goal that decodes is accepted and then ends with a result carrying a ROS error
//! code: INVALID_JOINTS for names the robot does not have, INVALID_GOAL with the reason for
//! any other goal the bridge or the controller refuses (a run in progress among them),
//! PATH_TOLERANCE_VIOLATED with the record's reason for a run that tripped or stopped,
//! SUCCESSFUL for a completed run. `get_result` is answered when the result is known (the
//! query is held until then). A cancel of the running goal (or, with a zero goal id, of
//! whichever goal runs) asks the controller to stop its run: the goal is CANCELING from then,
//! the CancelGoal answer lists it once the controller stopped the run (ERROR_GOAL_TERMINATED
//! if the run had already ended), and its result, when the aborted run's record comes, is
//! CANCELED with the record's reason (`cancelled by …`) and SUCCESSFUL, as
//! joint_trajectory_controller's. A cancel of an unknown goal is ERROR_UNKNOWN_GOAL_ID, of an
//! ended one ERROR_GOAL_TERMINATED. Feedback comes with every [`FEEDBACK_EVERY`]th setpoint
//! of the goal's run: the state of the setpoint's period (actual), the setpoint (desired) and
//! desired − actual (error).

use std::collections::VecDeque;

use anyhow::anyhow;
use octotwin_core::JointVec;
use octotwin_core::msg::{JointState, Setpoint};
use zenoh::liveliness::LivelinessToken;
use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

use crate::action::{
    self, CANCEL_GOAL, CancelGoalResponse, FeedbackMessage, FjtResult, GET_RESULT,
    GetResultResponse, GoalId, GoalInfo, GoalStatus, GoalStatusArray, SEND_GOAL, SendGoalResponse,
    ServiceType, error_code, status,
};
use crate::entity::RosPublisher;
use crate::msgs::{Cdr, Header, JointTrajectoryPoint, Time};
use crate::rmw::{
    Attachment, DEFAULT_QOS, EntityKind, NodeId, Qos, Token, TopicInfo, now_ns, qualify,
};

/// Goals kept for `get_result` after they ended.
const KEPT_GOALS: usize = 32;

/// Feedback is published for every this many setpoints of a goal's run.
pub const FEEDBACK_EVERY: u64 = 10;

/// The running goal's latest states, kept for the setpoints of their periods (the
/// controller makes the setpoint of a period from its state, so it comes after it, and in
/// lockstep the twin's next state may come before it).
const KEPT_STATES: usize = 8;

/// A state of the running goal: step, stamp, angles and velocities.
type StateOf = (u64, Time, JointVec, JointVec);

/// Which service a query came to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Service {
    /// `send_goal`.
    SendGoal,
    /// `get_result`.
    GetResult,
    /// `cancel_goal`.
    CancelGoal,
}

/// A goal the server knows.
struct Goal {
    info: GoalInfo,
    status: i8,
    /// The run of its plan, once sent.
    run_id: Option<u64>,
    /// Its joints, by index and name (for feedback).
    joints: Vec<(usize, String)>,
    result: Option<FjtResult>,
    /// `get_result` queries waiting for the result, with their attachments.
    waiting: Vec<(Query, Attachment)>,
}

/// The declared entities of the action and the goals.
pub struct ActionServer {
    _services: Vec<(Queryable<()>, LivelinessToken)>,
    feedback: RosPublisher,
    status: RosPublisher,
    goals: Vec<Goal>,
    /// Setpoints of the running goal's run so far, and the count at which its next
    /// feedback is due (it stays due until the state of a setpoint's step is at hand).
    setpoints_seen: u64,
    feedback_due: u64,
    states: VecDeque<StateOf>,
}

/// Replies to a service request with `payload`, echoing the request's sequence number and
/// client GID as rmw_zenoh's services do.
pub fn reply(query: &Query, request: &Attachment, payload: Vec<u8>) {
    let attachment = Attachment {
        source_timestamp: now_ns(),
        ..*request
    };
    let sent = query
        .reply(query.key_expr().clone(), payload)
        .attachment(attachment.encode().to_vec())
        .wait();
    if let Err(e) = sent {
        tracing::warn!("replying on {}: {e}", query.key_expr());
    }
}

/// The wall-clock time as a ROS stamp (zero if the clock is unusable).
fn wall_stamp() -> Time {
    Time::from_secs(now_ns() as f64 * 1e-9).unwrap_or_default()
}

impl ActionServer {
    /// Declares the action `octotwin/follow_joint_trajectory` of `node` (entity ids from
    /// `first_eid`); queries are handed to `queue` with the service they came to.
    pub fn declare(
        session: &Session,
        node: &NodeId,
        first_eid: u64,
        queue: impl Fn(Service, Query) + Clone + Send + Sync + 'static,
    ) -> anyhow::Result<ActionServer> {
        let base = qualify(&node.namespace, "octotwin/follow_joint_trajectory/_action");
        let services = [
            (Service::SendGoal, "send_goal", SEND_GOAL),
            (Service::GetResult, "get_result", GET_RESULT),
            (Service::CancelGoal, "cancel_goal", CANCEL_GOAL),
        ];
        let mut declared = Vec::new();
        for (k, (which, name, ty)) in services.into_iter().enumerate() {
            let queue = queue.clone();
            let topic = service_topic(&format!("{base}/{name}"), &ty);
            let eid = first_eid + k as u64;
            declared.push(declare_service(session, node, eid, topic, move |q| {
                queue(which, q)
            })?);
        }
        let qos = |depth| Qos {
            depth,
            ..DEFAULT_QOS
        };
        let feedback = TopicInfo::of::<FeedbackMessage>(&format!("{base}/feedback"), qos(10));
        let status = TopicInfo::of::<GoalStatusArray>(&format!("{base}/status"), qos(1));
        Ok(ActionServer {
            _services: declared,
            feedback: RosPublisher::declare(session, node, first_eid + 3, feedback)?,
            status: RosPublisher::declare(session, node, first_eid + 4, status)?,
            goals: Vec::new(),
            setpoints_seen: 0,
            feedback_due: 1,
            states: VecDeque::with_capacity(KEPT_STATES),
        })
    }

    /// Accepts a goal (its plan is sent by the caller if `run_id` is given); a goal that
    /// cannot run is given its result at once: `refusal` = (code, reason).
    pub fn accept(
        &mut self,
        query: &Query,
        request: &Attachment,
        goal_id: GoalId,
        joints: Vec<(usize, String)>,
        plan: Result<u64, (i32, String)>,
    ) {
        let info = GoalInfo {
            goal_id,
            stamp: wall_stamp(),
        };
        let response = SendGoalResponse {
            accepted: true,
            stamp: info.stamp,
        };
        reply(query, request, action::to_cdr(&response));
        if self.goals.len() >= KEPT_GOALS {
            self.goals.remove(0);
        }
        self.goals.push(Goal {
            info,
            status: status::EXECUTING,
            run_id: plan.as_ref().ok().copied(),
            joints,
            result: None,
            waiting: Vec::new(),
        });
        match plan {
            Ok(_) => {
                // Feedback counts the new run's setpoints from its first.
                (self.setpoints_seen, self.feedback_due) = (0, 1);
                self.states.clear();
                self.publish_status();
            }
            Err((code, reason)) => self.finish_last(status::ABORTED, code, reason),
        }
    }

    /// Ends the goal of run `run_id`, if there is one: `completed` gives SUCCESSFUL, a goal
    /// being cancelled CANCELED (SUCCESSFUL, with `reason`), any other `code` with `reason`.
    pub fn run_ended(&mut self, run_id: u64, completed: bool, code: i32, reason: String) {
        self.states.clear();
        let Some(i) = self.goals.iter().position(|g| g.run_id == Some(run_id)) else {
            return;
        };
        let (state, code, reason) = if completed {
            (status::SUCCEEDED, error_code::SUCCESSFUL, String::new())
        } else if self.goals[i].status == status::CANCELING {
            (status::CANCELED, error_code::SUCCESSFUL, reason)
        } else {
            (status::ABORTED, code, reason)
        };
        self.finish(i, state, code, reason);
    }

    fn finish_last(&mut self, state: i8, code: i32, reason: String) {
        let i = self.goals.len() - 1;
        self.finish(i, state, code, reason);
    }

    /// Ends goal `i`: its status first (as rcl_action publishes it), then its result to
    /// every waiting `get_result`.
    fn finish(&mut self, i: usize, state: i8, code: i32, reason: String) {
        self.goals[i].status = state;
        self.publish_status();
        let goal = &mut self.goals[i];
        let result = FjtResult {
            error_code: code,
            error_string: reason,
        };
        for (query, attachment) in goal.waiting.drain(..) {
            let response = GetResultResponse {
                status: state,
                result: result.clone(),
            };
            reply(&query, &attachment, action::to_cdr(&response));
        }
        goal.result = Some(result);
    }

    /// Answers `get_result` now if the goal's result is known (or the goal is not), else
    /// holds the query until it is.
    pub fn get_result(&mut self, query: Query, request: Attachment, goal_id: GoalId) {
        let Some(goal) = self.goals.iter_mut().find(|g| g.info.goal_id == goal_id) else {
            let unknown = GetResultResponse {
                status: status::UNKNOWN,
                result: FjtResult::default(),
            };
            return reply(&query, &request, action::to_cdr(&unknown));
        };
        match &goal.result {
            Some(result) => {
                let response = GetResultResponse {
                    status: goal.status,
                    result: result.clone(),
                };
                reply(&query, &request, action::to_cdr(&response));
            }
            None => goal.waiting.push((query, request)),
        }
    }

    /// A cancel request for the goal `info` names (a zero id: the running one): its run,
    /// whose stop the caller asks the controller for, the goal CANCELING meanwhile; or the
    /// CancelGoal return code that refuses it.
    pub fn cancel_request(&mut self, info: &GoalInfo) -> Result<u64, i8> {
        let goal = if info.goal_id == GoalId::default() {
            self.goals.iter_mut().rev().find(|g| g.result.is_none())
        } else {
            self.goals
                .iter_mut()
                .find(|g| g.info.goal_id == info.goal_id)
        };
        let goal = goal.ok_or(action::CANCEL_UNKNOWN_GOAL)?;
        match (goal.run_id, goal.status) {
            _ if goal.result.is_some() => Err(action::CANCEL_TERMINATED),
            (Some(run_id), status::EXECUTING) => {
                goal.status = status::CANCELING;
                self.publish_status();
                Ok(run_id)
            }
            _ => Err(action::CANCEL_REJECTED),
        }
    }

    /// Answers a cancel request of the goal of run `run_id` once the controller answered
    /// its stop: the goal canceling when `stopped`; otherwise (the run had ended, or never
    /// started) ERROR_GOAL_TERMINATED, and a goal still without a result executes again.
    pub fn cancel_answer(
        &mut self,
        query: &Query,
        request: &Attachment,
        run_id: u64,
        stopped: bool,
    ) {
        let Some(i) = self.goals.iter().position(|g| g.run_id == Some(run_id)) else {
            return cancel_refused(query, request, action::CANCEL_UNKNOWN_GOAL);
        };
        if !stopped {
            if self.goals[i].status == status::CANCELING {
                self.goals[i].status = status::EXECUTING;
                self.publish_status();
            }
            return cancel_refused(query, request, action::CANCEL_TERMINATED);
        }
        let response = CancelGoalResponse {
            return_code: action::CANCEL_NONE,
            goals_canceling: vec![self.goals[i].info],
        };
        reply(query, request, action::to_cdr(&response));
    }

    /// Takes a twin state while run `run_id` is in progress (kept if it is a goal's).
    pub fn state(&mut self, run_id: Option<u64>, stamp: Time, state: &JointState) {
        if run_id.is_some_and(|r| self.goal_of(r).is_some()) {
            if self.states.len() == KEPT_STATES {
                self.states.pop_front();
            }
            self.states
                .push_back((state.step, stamp, state.q, state.qd));
        }
    }

    /// Takes a controller setpoint of a running goal's run: the feedback of the state of its
    /// period, with the setpoint as the desired point, once every [`FEEDBACK_EVERY`]
    /// setpoints (a due feedback whose state is not at hand waits for the next setpoint).
    pub fn setpoint(&mut self, setpoint: &Setpoint) {
        if self
            .goal_of(setpoint.run_id)
            .is_none_or(|g| g.result.is_some())
        {
            return;
        }
        self.setpoints_seen += 1;
        if self.setpoints_seen < self.feedback_due {
            return;
        }
        if let Some(state) = self.states.iter().find(|s| s.0 == setpoint.step) {
            self.publish_feedback(setpoint, *state);
            self.feedback_due = self.setpoints_seen + FEEDBACK_EVERY;
        }
    }

    /// Publishes the feedback of `state` for the joints of `desired`'s goal.
    fn publish_feedback(&mut self, desired: &Setpoint, state: StateOf) {
        let Some(goal) = self.goal_of(desired.run_id) else {
            return;
        };
        let (_, stamp, q, qd) = state;
        let pick = |v: &JointVec| goal.joints.iter().map(|(j, _)| v[*j]).collect();
        let minus = |a: &JointVec, b: &JointVec| std::array::from_fn(|j| a[j] - b[j]);
        let time_from_start = Time::from_secs(desired.time).unwrap_or_default();
        let message = FeedbackMessage {
            goal_id: goal.info.goal_id,
            header: Header {
                stamp,
                frame_id: String::new(),
            },
            joint_names: goal.joints.iter().map(|(_, n)| n.clone()).collect(),
            desired: JointTrajectoryPoint {
                positions: pick(&desired.q),
                velocities: pick(&desired.qd),
                accelerations: pick(&desired.qdd),
                effort: vec![],
                time_from_start,
            },
            actual: JointTrajectoryPoint {
                positions: pick(&q),
                velocities: pick(&qd),
                ..JointTrajectoryPoint::default()
            },
            error: JointTrajectoryPoint {
                positions: pick(&minus(&desired.q, &q)),
                velocities: pick(&minus(&desired.qd, &qd)),
                time_from_start,
                ..JointTrajectoryPoint::default()
            },
        };
        self.feedback.put(&message);
    }

    /// The goal whose plan is run `run_id`.
    fn goal_of(&self, run_id: u64) -> Option<&Goal> {
        self.goals.iter().find(|g| g.run_id == Some(run_id))
    }

    fn publish_status(&mut self) {
        let status_list = self
            .goals
            .iter()
            .map(|g| GoalStatus {
                goal_info: g.info,
                status: g.status,
            })
            .collect();
        self.status.put(&GoalStatusArray { status_list });
    }
}

/// Refuses a cancel request with CancelGoal's return `code`, listing no goal.
pub fn cancel_refused(query: &Query, request: &Attachment, code: i8) {
    let response = CancelGoalResponse {
        return_code: code,
        goals_canceling: Vec::new(),
    };
    reply(query, request, action::to_cdr(&response));
}

/// The key and token data of a service: its request/response type stands for it.
fn service_topic(name: &str, ty: &ServiceType) -> TopicInfo {
    TopicInfo {
        name: name.into(),
        type_name: ty.name.into(),
        type_hash: ty.hash.into(),
        // rmw's services default: reliable, volatile, depth 10.
        qos: Qos {
            depth: 10,
            ..DEFAULT_QOS
        },
    }
}

/// A service server: a complete queryable on the service's key and its `SS` token.
fn declare_service(
    session: &Session,
    node: &NodeId,
    eid: u64,
    topic: TopicInfo,
    callback: impl Fn(Query) + Send + Sync + 'static,
) -> anyhow::Result<(Queryable<()>, LivelinessToken)> {
    let key = topic.key_expr(node.domain);
    let token = Token {
        node: node.clone(),
        eid,
        kind: EntityKind::Service,
        topic: Some(topic),
    };
    let queryable = session
        .declare_queryable(key.clone())
        .complete(true)
        .callback(callback)
        .wait()
        .map_err(|e| anyhow!("queryable {key}: {e}"))?;
    let live = session
        .liveliness()
        .declare_token(token.to_string())
        .wait()
        .map_err(|e| anyhow!("liveliness token {token}: {e}"))?;
    Ok((queryable, live))
}

/// The attachment and request of a service query, or why it is refused.
pub fn request<T: Cdr>(query: &Query) -> Result<(Attachment, T), String> {
    let attachment = query
        .attachment()
        .ok_or("no attachment (rmw_zenoh drops such requests)")
        .map_err(String::from)
        .and_then(|a| Attachment::decode(&a.to_bytes()).map_err(|e| e.0))?;
    let payload = query.payload().ok_or("no request payload")?;
    let request =
        action::from_cdr(&payload.to_bytes()).map_err(|e| format!("malformed CDR: {e}"))?;
    Ok((attachment, request))
}

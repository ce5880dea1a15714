//! Submitting plans to a cell's controller and waiting for their run records: the client
//! side shared by the launcher and the optimiser.
//!
//! Each wait is a future — a Zenoh reply, a record, a liveliness token — bounded by tokio's
//! timer and run to completion on the calling thread ([`block_on`]): the deadlines compose
//! (one timeout over a loop of queries) instead of being counted down by hand. None of this
//! is on the 1 kHz path, which runs in Zenoh's callbacks.

use std::future::Future;
use std::time::Duration;

use anyhow::{Context, bail};
use zenoh::Session;

use crate::keys::{Component, Keys};
use crate::msg::{ComponentInfo, Plan, PlanReply, RunRecord, StopReply, StopRequest};
use crate::{DecodeError, Message};

/// A handle on one cell: its session and keys.
pub struct CellClient<'a> {
    /// The Zenoh session.
    pub session: &'a Session,
    /// The cell's keys.
    pub keys: &'a Keys,
}

/// Why a plan produced no record.
#[derive(Debug, thiserror::Error)]
pub enum SubmitError {
    /// The controller refused the plan (the robot did not move).
    #[error("plan refused: {0}")]
    Refused(String),
    /// The controller is busy with another run: send the plan again later.
    #[error("controller busy: {0}")]
    Busy(String),
    /// A component is missing or silent.
    #[error("{0}")]
    Unavailable(String),
}

impl CellClient<'_> {
    /// `component`'s info reply, its `config` read as `T` (the component's typed info, e.g.
    /// [`crate::msg::TwinInfo`]); waits up to 30 s for the answer (a component answers in
    /// turn after the messages queued before the query).
    pub fn info<T: serde::de::DeserializeOwned>(&self, component: Component) -> anyhow::Result<T> {
        block_on(async {
            let replies = self
                .session
                .get(self.keys.info(component))
                .timeout(Duration::from_secs(30))
                .await
                .map_err(|e| anyhow::anyhow!("info query: {e}"))?;
            let reply = replies
                .recv_async()
                .await
                .map_err(|_| anyhow::anyhow!("no {} answers info", component.name()))?;
            let sample = reply
                .into_result()
                .map_err(|e| anyhow::anyhow!("{} info error: {e:?}", component.name()))?;
            Ok(ComponentInfo::decode(&sample.payload().to_bytes())?.config_as()?)
        })?
    }

    /// Waits until `component`'s liveliness token is seen, up to `timeout` (the blocking
    /// form of [`CellClient::alive`]).
    pub fn wait_for(&self, component: Component, timeout: Duration) -> Result<(), SubmitError> {
        block_on(self.alive(component, timeout))
            .map_err(|e| SubmitError::Unavailable(e.to_string()))?
    }

    /// Resolves when `component`'s liveliness token is seen, or after `timeout` with an error.
    pub async fn alive(&self, component: Component, timeout: Duration) -> Result<(), SubmitError> {
        let key = self.keys.alive(component);
        let seen = async {
            loop {
                let replies = self
                    .session
                    .liveliness()
                    .get(&key)
                    .timeout(Duration::from_millis(500))
                    .await;
                if let Ok(replies) = replies
                    && replies.recv_async().await.is_ok()
                {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        };
        tokio::time::timeout(timeout, seen).await.map_err(|_| {
            SubmitError::Unavailable(format!(
                "no {} in cell {} after {:.0} s (is it running, and on the same network?)",
                component.name(),
                self.keys.prefix(),
                timeout.as_secs_f64()
            ))
        })
    }

    /// Sends `plan` to the controller and waits for its record (the blocking form of
    /// [`CellClient::submit`]).
    pub fn run(&self, plan: &Plan) -> Result<RunRecord, SubmitError> {
        block_on(self.submit(plan)).map_err(|e| SubmitError::Unavailable(e.to_string()))?
    }

    /// Sends `plan` to the controller and resolves with its record. Lockstep runs take less
    /// wall time than p_tot; the wait allows for a real-time run plus margin.
    pub async fn submit(&self, plan: &Plan) -> Result<RunRecord, SubmitError> {
        let key = self.keys.run_record(plan.run_id);
        // Declared before the plan is sent: the record cannot come before it.
        let records = self
            .session
            .declare_subscriber(&key)
            .await
            .map_err(|e| SubmitError::Unavailable(format!("subscribing to {key}: {e}")))?;
        self.send(plan).await?;
        let wait = Duration::from_secs_f64(30.0 + 3.0 * plan.duration());
        let record = async {
            while let Ok(sample) = records.recv_async().await {
                match RunRecord::decode(&sample.payload().to_bytes()) {
                    Ok(record) if record.run_id == plan.run_id && matches_plan(&record, plan) => {
                        return Some(record);
                    }
                    Ok(record) => tracing::warn!(
                        run = record.run_id,
                        "ignoring a record that does not fit its plan"
                    ),
                    Err(e) => log_bad_record(&e),
                }
            }
            None // the session closed
        };
        match tokio::time::timeout(wait, record).await {
            Ok(Some(record)) => Ok(record),
            _ => Err(SubmitError::Unavailable(format!(
                "no record for run {} within {:.0} s",
                plan.run_id,
                wait.as_secs_f64()
            ))),
        }
    }

    /// Sends `plan` to the controller and resolves with its answer: `Ok` when it accepted the
    /// plan (its record follows on the run's record key, see [`Keys::run_record`]).
    pub async fn send(&self, plan: &Plan) -> Result<(), SubmitError> {
        let replies = self
            .session
            .get(self.keys.plan())
            .payload(plan.encode())
            .encoding(Plan::encoding())
            .timeout(Duration::from_secs(10))
            .await
            .map_err(|e| SubmitError::Unavailable(format!("sending the plan: {e}")))?;
        let reply = replies
            .recv_async()
            .await
            .map_err(|_| SubmitError::Unavailable("no controller answered the plan".into()))?;
        let answer = match reply.result() {
            Ok(s) => PlanReply::decode(&s.payload().to_bytes()),
            Err(e) => PlanReply::decode(&e.payload().to_bytes()),
        };
        match answer {
            Ok(r) if r.accepted => {}
            Ok(r) if r.retry => return Err(SubmitError::Busy(r.reason.unwrap_or_default())),
            Ok(r) => return Err(SubmitError::Refused(r.reason.unwrap_or_default())),
            Err(e) => {
                return Err(SubmitError::Unavailable(format!(
                    "unreadable plan reply: {e}"
                )));
            }
        }
        Ok(())
    }

    /// Asks the controller to stop the run in progress (run `run_id` only, if given; `by`
    /// names who asks, for the record's reason) and resolves with its answer: `Ok` with the
    /// run stopped (its record, aborted, follows), `Err(Refused)` when there was none to
    /// stop or another run is in progress.
    pub async fn stop(&self, run_id: Option<u64>, by: &str) -> Result<u64, SubmitError> {
        let request = StopRequest {
            schema: StopRequest::VERSION,
            run_id,
            by: by.into(),
        };
        let replies = self
            .session
            .get(self.keys.controller_stop())
            .payload(request.encode())
            .encoding(StopRequest::encoding())
            .timeout(Duration::from_secs(10))
            .await
            .map_err(|e| SubmitError::Unavailable(format!("sending the stop request: {e}")))?;
        let reply = replies
            .recv_async()
            .await
            .map_err(|_| SubmitError::Unavailable("no controller answered the stop".into()))?;
        let answer = match reply.result() {
            Ok(s) => StopReply::decode(&s.payload().to_bytes()),
            Err(e) => StopReply::decode(&e.payload().to_bytes()),
        };
        match answer {
            Ok(r) if r.stopped => Ok(r.run_id),
            Ok(r) => Err(SubmitError::Refused(r.reason.unwrap_or_default())),
            Err(e) => Err(SubmitError::Unavailable(format!(
                "unreadable stop reply: {e}"
            ))),
        }
    }
}

/// Runs `future` to completion on a tokio runtime of the calling thread (a current-thread
/// runtime with timers and child-process reaping; Zenoh's futures run on Zenoh's own runtime
/// and only wake this one). Not for use inside an async context: there, await the future.
pub fn block_on<F: Future>(future: F) -> std::io::Result<F::Output> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    Ok(runtime.block_on(future))
}

/// Whether a record has one entry per transition and segment of `plan` (what the
/// optimiser indexes) and finite ratios.
fn matches_plan(record: &RunRecord, plan: &Plan) -> bool {
    let n = plan.via.len();
    record.transitions.len() == n
        && record.segments.len() + 1 == n
        && record.worst_current_ratio.is_finite()
        && record.worst_velocity_ratio.is_finite()
        && record.achieved_p_tot.is_finite()
}

fn log_bad_record(e: &DecodeError) {
    tracing::warn!("ignoring an unreadable run record: {e}");
}

/// Reads a plan from a JSON file (the format of `{p}/plan`).
pub fn read_plan(path: &std::path::Path) -> anyhow::Result<Plan> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    match Plan::decode(&bytes) {
        Ok(p) => Ok(p),
        Err(e) => bail!("{}: {e}", path.display()),
    }
}

/// A run id from the wall clock (milliseconds since 1970), unique enough across restarts.
pub fn fresh_run_id() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_millis() as u64)
}

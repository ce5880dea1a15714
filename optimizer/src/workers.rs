//! Plan evaluations spread over hosts: `octotwin-optimizer worker` runs plans on embedded
//! cells for the optimisers of its cell ([`serve`]), and an optimiser hands its evaluations
//! — one plan on each of its plants — to every live worker of the cell ([`Workers`],
//! [`OnWorkers`]).
//!
//! Every evaluation, on a worker or in this process, runs on a fresh embedded cell of its
//! plant ([`evaluate`]), so its record depends on the plan and the plant alone: whichever
//! worker answers, in whatever order, the records are those of the in-process evaluation.
//! Workers are found by their liveliness tokens (`alive/worker/{id}`); each gets at most
//! `in_flight` evaluations at a time. An evaluation that gets no answer (the worker died, its
//! host went away, the timeout ran out) goes back to the front of the queue and is asked of
//! another worker; each job's result is kept once, so none is lost or counted twice. While no
//! worker is up, the evaluations run here, one per core.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::anyhow;
use octotwin_core::client::block_on;
use octotwin_core::msg::{EvalReply, EvalRequest, OptimizerStatus, Plan, RunRecord};
use octotwin_core::session::{publish, reply, reply_err};
use octotwin_core::{Keys, Message, Robot};
use octotwin_twin::perturb::Perturbation;
use tokio::task::JoinSet;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::embedded::EmbeddedCell;
use crate::runner::{PlanRunner, cores, worst_case};

/// Evaluations a worker is sent at once by default: one running, one waiting, so that it
/// never idles for a network round trip between two.
pub const IN_FLIGHT: usize = 2;

/// How long an evaluation may take before it is asked of another worker, by default.
pub const EVAL_TIMEOUT: Duration = Duration::from_secs(120);

/// How long a worker that failed to answer gets nothing more (its token may outlive it).
const REST: Duration = Duration::from_secs(1);

/// Runs `request` on a fresh embedded cell of its plant: the record, or why nothing ran.
pub fn evaluate(robot: &Robot, request: &EvalRequest) -> EvalReply {
    let answer = |record, refused| EvalReply {
        schema: EvalReply::VERSION,
        job: request.job,
        record,
        refused,
    };
    let cell = Perturbation::from_json(request.plant.clone())
        .and_then(|plant| EmbeddedCell::with_defaults(robot, &plant));
    match cell.map(|mut cell| cell.run(&request.plan)) {
        Ok(Ok(record)) => answer(Some(record), None),
        Ok(Err(why)) => answer(None, Some(why)),
        Err(e) => answer(None, Some(format!("{e:#}"))),
    }
}

/// Serves evaluations as worker `id` of `keys`' cell, on `threads` threads, until the
/// session closes: a queryable on `worker/{id}/eval` and the token `alive/worker/{id}`. A
/// request that does not decode gets an error reply with the reason, and is counted.
pub fn serve(
    session: &Session,
    keys: &Keys,
    robot: &Robot,
    id: &str,
    threads: usize,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        octotwin_core::keys::valid_chunk(id),
        "worker id `{id}` must be a key chunk without / * $ ? # or spaces"
    );
    let queryable = session
        .declare_queryable(keys.worker_eval(id))
        .wait()
        .map_err(|e| anyhow!("declaring the evaluation queryable: {e}"))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.worker_alive(id))
        .wait()
        .map_err(|e| anyhow!("liveliness token: {e}"))?;
    tracing::info!(
        worker = id,
        threads,
        "serving evaluations on {}",
        keys.worker_eval(id)
    );
    let rejected = AtomicU64::new(0);
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| {
                while let Ok(query) = queryable.recv() {
                    answer(robot, &query, &rejected);
                }
            });
        }
    });
    Ok(())
}

/// Answers one evaluation query.
fn answer(robot: &Robot, query: &zenoh::query::Query, rejected: &AtomicU64) {
    let bytes = query.payload().map(|p| p.to_bytes().into_owned());
    match EvalRequest::decode(&bytes.unwrap_or_default()) {
        Ok(request) => {
            tracing::info!(run = request.plan.run_id, job = request.job, "evaluating");
            reply(query, &evaluate(robot, &request));
        }
        Err(e) => {
            let count = rejected.fetch_add(1, Ordering::Relaxed) + 1;
            tracing::warn!(rejected = count, "evaluation request refused: {e}");
            let refusal = EvalReply {
                schema: EvalReply::VERSION,
                job: 0,
                record: None,
                refused: Some(format!("the request does not read: {e}")),
            };
            reply_err(query, &refusal);
        }
    }
}

/// What the optimiser knows of the cell's workers.
#[derive(Default)]
struct Book {
    /// Workers whose token is up.
    live: BTreeSet<String>,
    /// Evaluations in flight per worker.
    busy: HashMap<String, usize>,
    /// Workers that failed to answer, and until when they get nothing.
    resting: HashMap<String, Instant>,
}

impl Book {
    /// The live worker with the fewest evaluations in flight below `bound`, not resting;
    /// counted as one more in flight.
    fn pick(&mut self, bound: usize, now: Instant) -> Option<String> {
        let worker = self
            .live
            .iter()
            .filter(|w| self.resting.get(*w).is_none_or(|until| *until <= now))
            .map(|w| (self.busy.get(w).copied().unwrap_or(0), w))
            .filter(|(busy, _)| *busy < bound)
            .min()?
            .1
            .clone();
        *self.busy.entry(worker.clone()).or_default() += 1;
        Some(worker)
    }

    /// An evaluation on `worker` ended; `failed`: without an answer.
    fn done(&mut self, worker: &str, failed: bool, now: Instant) {
        if let Some(busy) = self.busy.get_mut(worker) {
            *busy = busy.saturating_sub(1);
        }
        if failed {
            self.resting.insert(worker.to_string(), now + REST);
        }
    }
}

/// Where the evaluations of a batch ran.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tally {
    /// Evaluations answered, per worker id.
    pub remote: BTreeMap<String, usize>,
    /// Evaluations run in this process (no worker up).
    pub local: usize,
    /// Evaluations asked again after a worker gave no answer.
    pub retried: usize,
}

/// The live workers of one cell, as their tokens come and go, and the evaluations in flight
/// on each (shared by every batch of this process, so the bound holds across them).
pub struct Workers {
    session: Session,
    keys: Keys,
    book: Arc<Mutex<Book>>,
    in_flight: usize,
    timeout: Duration,
    _tokens: zenoh::pubsub::Subscriber<()>,
}

impl Workers {
    /// Watches the workers of `keys`' cell on `session`; each gets up to `in_flight`
    /// evaluations at once, each answered within `timeout` or asked of another worker.
    pub fn new(
        session: &Session,
        keys: &Keys,
        in_flight: usize,
        timeout: Duration,
    ) -> anyhow::Result<Workers> {
        let book = Arc::new(Mutex::new(Book::default()));
        let (seen, of) = (book.clone(), keys.clone());
        let tokens = session
            .liveliness()
            .declare_subscriber(keys.workers_alive())
            .history(true)
            .callback(move |sample| {
                let Some(id) = of.worker_of_token(sample.key_expr().as_str()) else {
                    return;
                };
                let mut book = seen.lock().unwrap_or_else(PoisonError::into_inner);
                match sample.kind() {
                    SampleKind::Put => book.live.insert(id.to_string()),
                    SampleKind::Delete => book.live.remove(id),
                };
            })
            .wait()
            .map_err(|e| anyhow!("watching the workers' tokens: {e}"))?;
        Ok(Workers {
            session: session.clone(),
            keys: keys.clone(),
            book,
            in_flight: in_flight.max(1),
            timeout,
            _tokens: tokens,
        })
    }

    fn book(&self) -> std::sync::MutexGuard<'_, Book> {
        self.book.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The ids of the workers whose token is up.
    pub fn live(&self) -> Vec<String> {
        self.book().live.iter().cloned().collect()
    }

    /// Waits up to `timeout` until at least `n` workers are up; whether they are.
    pub fn wait_for(&self, n: usize, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        while self.book().live.len() < n {
            if Instant::now() >= end {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        true
    }

    /// Runs `plan` on each of `plants` (JSON of the twin's perturbations), on the workers
    /// or, while none is up, here; the records in plant order, and where they ran added to
    /// `tally`. A plan refused on one plant is an error, as in process.
    pub fn run_each(
        &self,
        robot: &Robot,
        plan: &Plan,
        plants: &[serde_json::Value],
        tally: &mut Tally,
    ) -> anyhow::Result<Vec<RunRecord>> {
        block_on(self.spread(robot, plan, plants, tally))?
    }

    async fn spread(
        &self,
        robot: &Robot,
        plan: &Plan,
        plants: &[serde_json::Value],
        tally: &mut Tally,
    ) -> anyhow::Result<Vec<RunRecord>> {
        let request = |job: usize| EvalRequest {
            schema: EvalRequest::VERSION,
            job: job as u64,
            plan: plan.clone(),
            plant: plants[job].clone(),
        };
        let mut records: Vec<Option<RunRecord>> = vec![None; plants.len()];
        let mut queue: VecDeque<usize> = (0..plants.len()).collect();
        let mut asked = JoinSet::new();
        while records.iter().any(Option::is_none) {
            while let Some(&job) = queue.front() {
                let Some(worker) = self.book().pick(self.in_flight, Instant::now()) else {
                    break;
                };
                queue.pop_front();
                let (session, timeout) = (self.session.clone(), self.timeout);
                let (key, bytes) = (self.keys.worker_eval(&worker), request(job).encode());
                asked.spawn(async move { (job, worker, ask(&session, key, bytes, timeout).await) });
            }
            if asked.is_empty() {
                let batch: Vec<EvalRequest> = queue
                    .drain(..queue.len().min(cores()))
                    .map(request)
                    .collect();
                for reply in in_process(robot, &batch) {
                    tally.local += 1;
                    keep(&mut records, plan, reply)?;
                }
                continue;
            }
            tokio::select! {
                Some(done) = asked.join_next() => {
                    let (job, worker, answer) = done?;
                    let failed = match answer {
                        Ok(reply) if reply.job == job as u64 => {
                            *tally.remote.entry(worker.clone()).or_default() += 1;
                            keep(&mut records, plan, reply)?;
                            false
                        }
                        Ok(reply) => {
                            tracing::warn!(worker, job, "answer for job {} instead", reply.job);
                            true
                        }
                        Err(why) => {
                            tracing::warn!(worker, job, "no evaluation ({why}): asking again");
                            true
                        }
                    };
                    if failed {
                        tally.retried += 1;
                        queue.push_front(job);
                    }
                    self.book().done(&worker, failed, Instant::now());
                }
                _ = tokio::time::sleep(Duration::from_millis(100)) => {}
            }
        }
        Ok(records.into_iter().flatten().collect())
    }
}

/// Keeps a reply's record in its job's place (the first one only), or fails with the
/// refusal, named as in process.
fn keep(records: &mut [Option<RunRecord>], plan: &Plan, reply: EvalReply) -> anyhow::Result<()> {
    match (reply.record, reply.refused) {
        (Some(record), _) => {
            if let Some(slot) = records.get_mut(reply.job as usize) {
                slot.get_or_insert(record);
            }
            Ok(())
        }
        (None, why) => Err(anyhow!(
            "plan {} refused: {}",
            plan.run_id,
            why.unwrap_or_default()
        )),
    }
}

/// Evaluates `batch` here, one request per thread.
fn in_process(robot: &Robot, batch: &[EvalRequest]) -> Vec<EvalReply> {
    std::thread::scope(|scope| {
        let threads: Vec<_> = batch
            .iter()
            .map(|request| scope.spawn(move || evaluate(robot, request)))
            .collect();
        threads
            .into_iter()
            .map(|t| t.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    })
}

/// Asks worker key `key` for one evaluation: its reply, or why there is none.
async fn ask(
    session: &Session,
    key: String,
    bytes: Vec<u8>,
    timeout: Duration,
) -> Result<EvalReply, String> {
    let replies = session
        .get(&key)
        .payload(bytes)
        .encoding(EvalRequest::encoding())
        .timeout(timeout)
        .await
        .map_err(|e| format!("query: {e}"))?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| "no answer".to_string())?;
    let bytes = match reply.result() {
        Ok(sample) => sample.payload().to_bytes().into_owned(),
        Err(error) => error.payload().to_bytes().into_owned(),
    };
    EvalReply::decode(&bytes).map_err(|e| format!("the answer does not read: {e}"))
}

/// The optimiser's cell for plans that must hold on several plants, evaluated on the
/// workers of a cell: the tuner sees the plants' [`worst_case`], as with
/// [`crate::runner::Embedded`], and the records are the same.
pub struct OnWorkers<'w> {
    workers: &'w Workers,
    robot: Robot,
    plants: Vec<serde_json::Value>,
    /// Where the evaluations ran so far.
    pub tally: Tally,
}

impl<'w> OnWorkers<'w> {
    /// The plants `plants` of `robot`'s description, evaluated on `workers`.
    pub fn new(
        workers: &'w Workers,
        robot: &Robot,
        plants: &[Perturbation],
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(!plants.is_empty(), "no plant to run on");
        Ok(OnWorkers {
            workers,
            robot: robot.clone(),
            plants: plants
                .iter()
                .map(serde_json::to_value)
                .collect::<Result<_, _>>()?,
            tally: Tally::default(),
        })
    }

    /// Runs `plan` on every plant; the records in plant order.
    pub fn run_each(&mut self, plan: &Plan) -> anyhow::Result<Vec<RunRecord>> {
        self.workers
            .run_each(&self.robot, plan, &self.plants, &mut self.tally)
    }
}

impl PlanRunner for OnWorkers<'_> {
    fn run(&mut self, plan: &Plan, _aborted: &mut u32) -> anyhow::Result<RunRecord> {
        let records = self.run_each(plan)?;
        worst_case(&records).ok_or_else(|| anyhow!("no plant to run on"))
    }

    fn publish(&self, status: &OptimizerStatus) {
        let key = self.workers.keys.optimizer_status();
        publish(&self.workers.session, &key, status);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_book_fills_the_least_busy_worker_up_to_the_bound_and_rests_failures() {
        let now = Instant::now();
        let mut book = Book::default();
        assert_eq!(book.pick(2, now), None);
        book.live.extend(["a".to_string(), "b".to_string()]);
        let picks: Vec<_> = (0..5).map(|_| book.pick(2, now)).collect();
        let some = |s: &str| Some(s.to_string());
        assert_eq!(picks, [some("a"), some("b"), some("a"), some("b"), None]);
        book.done("a", true, now);
        // "a" has room again but rests after its failure; "b" is full.
        assert_eq!(book.pick(2, now), None);
        assert_eq!(book.pick(2, now + REST), some("a"));
        book.done("b", false, now);
        assert_eq!(book.pick(2, now), some("b"));
    }

    #[test]
    fn an_evaluation_is_the_embedded_run_and_a_bad_plant_is_refused() {
        let robot = Robot::reference();
        let mut plan =
            octotwin_core::tasks::build(&robot, octotwin_core::tasks::TaskKind::PegInHole, 2)
                .unwrap()
                .plan;
        plan.run_id = 5;
        let request = |plant| EvalRequest {
            schema: EvalRequest::VERSION,
            job: 1,
            plan: plan.clone(),
            plant,
        };
        let reply = evaluate(&robot, &request(serde_json::json!({})));
        let mut cell = EmbeddedCell::with_defaults(&robot, &Perturbation::default()).unwrap();
        assert_eq!(reply.record, Some(cell.run(&plan).unwrap()));
        assert_eq!(reply.job, 1);
        let reply = evaluate(&robot, &request(serde_json::json!({"mass_scal": [1.0]})));
        let why = reply.refused.unwrap();
        assert!(reply.record.is_none() && why.contains("mass_scal"), "{why}");
        let reply = evaluate(
            &robot,
            &request(serde_json::json!({"kt_scale": vec![0.0; 8]})),
        );
        assert!(reply.refused.unwrap().contains("kt_scale"));
    }
}

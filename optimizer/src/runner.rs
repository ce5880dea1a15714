//! Where the optimiser's plans run: a distributed cell over Zenoh (the default, and the only
//! one for a real robot), or cells embedded in this process — the twin's simulation and the
//! controller called directly ([`crate::embedded`]) — on one plant, or on K
//! perturbed plants for a plan that must hold on a robot that is not exactly the model.

use std::time::Duration;

use crate::embedded::EmbeddedCell;
use octotwin_core::client::{CellClient, SubmitError, block_on};
use octotwin_core::msg::{OptimizerStatus, Plan, RunOutcome, RunRecord};
use octotwin_core::{Component, JOINTS, Robot};
use octotwin_twin::perturb::{Perturbation, Spreads};

/// Something that runs a plan to the record the tuner observes: a cell over Zenoh, cells
/// embedded in this process, or evaluation workers.
pub trait PlanRunner {
    /// Runs `plan`; a run aborted for want of a cell and retried counts in `aborted`.
    fn run(&mut self, plan: &Plan, aborted: &mut u32) -> anyhow::Result<RunRecord>;
    /// Publishes the optimiser's progress where there is a network (embedded: nowhere).
    fn publish(&self, _status: &OptimizerStatus) {}
    /// The plants the plans run on where the optimiser drew them itself (`--robust`), for
    /// timings that must hold on each of them; empty otherwise.
    fn plants(&self) -> Vec<Perturbation> {
        Vec::new()
    }
}

/// A twin and a controller over Zenoh, waited for up to `wait` when absent.
pub struct Distributed<'a> {
    /// The cell's client.
    pub client: &'a CellClient<'a>,
    /// How long to wait for an absent twin or controller.
    pub wait: Duration,
}

impl PlanRunner for Distributed<'_> {
    fn run(&mut self, plan: &Plan, aborted: &mut u32) -> anyhow::Result<RunRecord> {
        block_on(run_with_retries(self.client, plan, self.wait, aborted))?
    }

    fn publish(&self, status: &OptimizerStatus) {
        let key = self.client.keys.optimizer_status();
        octotwin_core::session::publish(self.client.session, &key, status);
    }
}

/// Runs a plan; an aborted run (twin or controller gone) is not data: wait for both to be
/// back and run the same plan again.
async fn run_with_retries(
    client: &CellClient<'_>,
    plan: &Plan,
    wait: Duration,
    aborted: &mut u32,
) -> anyhow::Result<RunRecord> {
    let mut failures = 0;
    while failures < 10 {
        client.alive(Component::Twin, wait).await?;
        client.alive(Component::Controller, wait).await?;
        match client.submit(plan).await {
            Ok(record) if record.outcome != RunOutcome::Aborted => return Ok(record),
            Ok(record) => {
                *aborted += 1;
                failures += 1;
                tracing::warn!(run = plan.run_id, reason = ?record.reason, "run aborted: retrying");
            }
            Err(SubmitError::Refused(reason)) => {
                anyhow::bail!("the controller refused plan {}: {reason}", plan.run_id)
            }
            Err(SubmitError::Busy(why)) => {
                // E.g. the run this optimiser sent before it was restarted is still going:
                // not a failure, wait as long as it takes.
                tracing::info!(run = plan.run_id, "{why}: waiting");
                tokio::time::sleep(Duration::from_secs(1)).await;
                continue;
            }
            Err(SubmitError::Unavailable(why)) => {
                *aborted += 1;
                failures += 1;
                tracing::warn!(run = plan.run_id, "no record ({why}): retrying");
            }
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    anyhow::bail!("run {} failed ten times", plan.run_id)
}

/// Threads for embedded cells: one per core.
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Embedded cells, one per plant: a plan runs on every one (on up to `threads` threads) and
/// the tuner sees their worst case ([`worst_case`]), so an accepted plan is within every
/// limit on every plant, with room for the plants not among them.
pub struct Embedded {
    cells: Vec<EmbeddedCell>,
    threads: usize,
    /// Whether the plants are the optimiser's own draws ([`Embedded::drawn`]), which its
    /// timings may plan for, rather than a plant standing for an unknown robot.
    drawn: bool,
}

impl Embedded {
    /// Cells of `robot`'s description on the plants `perturbations` (the identity: the
    /// nominal plant), on up to `threads` threads.
    pub fn new(
        robot: &Robot,
        perturbations: &[Perturbation],
        threads: usize,
    ) -> anyhow::Result<Embedded> {
        anyhow::ensure!(!perturbations.is_empty(), "no plant to run on");
        let cells = perturbations
            .iter()
            .map(|p| EmbeddedCell::with_defaults(robot, p))
            .collect::<anyhow::Result<_>>()?;
        Ok(Embedded {
            cells,
            threads: threads.max(1),
            drawn: false,
        })
    }

    /// The nominal plant alone: the robot exactly as described.
    pub fn nominal(robot: &Robot) -> anyhow::Result<Embedded> {
        Embedded::new(robot, &[Perturbation::default()], 1)
    }

    /// `k` plants drawn with `spread`, seeds `first_seed` … `first_seed + k − 1`.
    pub fn drawn(
        robot: &Robot,
        spread: Spread,
        (k, first_seed): (u64, u64),
        threads: usize,
    ) -> anyhow::Result<Self> {
        let mut cells = Embedded::new(robot, &draw(spread, (k, first_seed))?, threads)?;
        cells.drawn = true;
        Ok(cells)
    }

    /// Runs `plan` on every plant; the records in plant order.
    pub fn run_each(&mut self, plan: &Plan) -> anyhow::Result<Vec<RunRecord>> {
        let per_thread = self.cells.len().div_ceil(self.threads);
        let results: Vec<Result<RunRecord, String>> = std::thread::scope(|scope| {
            let workers: Vec<_> = self
                .cells
                .chunks_mut(per_thread)
                .map(|chunk| {
                    scope.spawn(move || chunk.iter_mut().map(|c| c.run(plan)).collect::<Vec<_>>())
                })
                .collect();
            workers
                .into_iter()
                .flat_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect()
        });
        results
            .into_iter()
            .map(|r| r.map_err(|why| anyhow::anyhow!("plan {} refused: {why}", plan.run_id)))
            .collect()
    }
}

impl PlanRunner for Embedded {
    fn run(&mut self, plan: &Plan, _aborted: &mut u32) -> anyhow::Result<RunRecord> {
        let records = self.run_each(plan)?;
        worst_case(&records).ok_or_else(|| anyhow::anyhow!("no plant to run on"))
    }

    /// The drawn plants of `--robust`; none for a plant that stands for an unknown robot
    /// (`compare --embedded --perturb`), which a timing must not know.
    fn plants(&self) -> Vec<Perturbation> {
        match self.drawn {
            true => self
                .cells
                .iter()
                .map(|c| c.perturbation().clone())
                .collect(),
            false => Vec::new(),
        }
    }
}

/// `k` plants drawn with `spread`, seeds `first_seed` … `first_seed + k − 1`.
pub fn draw(spread: Spread, (k, first_seed): (u64, u64)) -> anyhow::Result<Vec<Perturbation>> {
    (first_seed..first_seed + k)
        .map(|seed| Perturbation::draw(spread.spreads(seed)))
        .collect()
}

/// How far the robust optimiser's plants differ from the description.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Spread {
    /// A robot as built against its data sheet ([`Spreads::as_built`]).
    AsBuilt,
    /// A robot whose model was identified ([`Spreads::identified`]).
    Identified,
}

impl Spread {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Spread::AsBuilt => "as-built",
            Spread::Identified => "identified",
        }
    }

    /// The spreads of this kind, drawn with `seed`.
    pub fn spreads(self, seed: u64) -> Spreads {
        match self {
            Spread::AsBuilt => Spreads::as_built(seed),
            Spread::Identified => Spreads::identified(seed),
        }
    }
}

/// How many standard deviations above the plants' mean a robust plan's peaks are taken at.
///
/// The K plants are a sample of the robots the plan must hold on. The largest of K peaks
/// is exceeded by a fresh plant with probability 1/(K + 1) (6 % for K = 16), so a plan at
/// the edge of the K would exceed a limit on about one robot in seventeen. The mean of the
/// K peaks plus three of their standard deviations is, for a peak spread about normally,
/// exceeded by 0.13 % of plants; [`worst_case`] takes the larger of it and the largest peak.
pub const ROBUST_SIGMAS: f64 = 3.0;

/// One record as bad as the plants' runs of one plan (`records`) everywhere the tuner and
/// the acceptance look: the record of the worst run (one that did not complete, else the one
/// nearest a limit), with every peak — the limit ratios, each transition's peak currents,
/// each segment's peak velocities and TCP speeds, the peak currents, the tracking and path
/// errors, the settling time — replaced by its [`upper`] bound over the runs. A
/// transition's current samples stay the worst run's. `None` without records.
pub fn worst_case(records: &[RunRecord]) -> Option<RunRecord> {
    let nearness = |r: &RunRecord| r.worst_current_ratio.max(r.worst_velocity_ratio);
    let worst = records.iter().find(|r| !r.usable()).or_else(|| {
        records
            .iter()
            .max_by(|a, b| nearness(a).total_cmp(&nearness(b)))
    })?;
    let mut out = worst.clone();
    let all = |f: &dyn Fn(&RunRecord) -> f64| upper(records.iter().map(f));
    out.worst_current_ratio = all(&|r| r.worst_current_ratio);
    out.worst_velocity_ratio = all(&|r| r.worst_velocity_ratio);
    out.achieved_p_tot = all(&|r| r.achieved_p_tot);
    for j in 0..JOINTS {
        out.peak_current[j] = all(&|r| r.peak_current[j]);
        out.max_error[j] = all(&|r| r.max_error[j]);
        for (i, t) in out.transitions.iter_mut().enumerate() {
            t.peak_current[j] = all(&|r| r.transitions.get(i).map_or(0.0, |t| t.peak_current[j]));
        }
        for (i, s) in out.segments.iter_mut().enumerate() {
            s.peak_velocity[j] = all(&|r| r.segments.get(i).map_or(0.0, |s| s.peak_velocity[j]));
        }
    }
    for a in 0..2 {
        for (i, s) in out.segments.iter_mut().enumerate() {
            s.peak_tcp_speed[a] = all(&|r| r.segments.get(i).map_or(0.0, |s| s.peak_tcp_speed[a]));
        }
        if let Some(e) = &mut out.tcp_path_error {
            e[a] = all(&|r| r.tcp_path_error.map_or(0.0, |e| e[a]));
        }
    }
    Some(out)
}

/// The larger of the largest value and mean + [`ROBUST_SIGMAS`] sample standard deviations
/// (one value: itself).
pub fn upper(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let n = values.clone().count() as f64;
    let largest = values.clone().fold(f64::NEG_INFINITY, f64::max);
    if n < 2.0 {
        return largest;
    }
    let mean = values.clone().sum::<f64>() / n;
    let variance = values.map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    largest.max(mean + ROBUST_SIGMAS * variance.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::methods::tests::record_of;
    use octotwin_core::msg::{LimitKind, TransitionStats, Trip};

    fn plan() -> Plan {
        let mut plan = octotwin_core::tasks::build(
            &Robot::reference(),
            octotwin_core::tasks::TaskKind::BShape,
            2,
        )
        .unwrap()
        .plan;
        plan.run_id = 1;
        plan
    }

    /// A completed record whose every peak is `x` (transition 0, joint 3 carries `x + 1`).
    fn record(plan: &Plan, x: f64) -> RunRecord {
        let stats = TransitionStats {
            peak_current: [x; JOINTS],
            peak_acceleration: [0.0; JOINTS],
            samples: Vec::new(),
        };
        let mut r = record_of(plan, vec![stats; plan.transition_times.len()]);
        r.transitions[0].peak_current[3] = x + 1.0;
        r.worst_current_ratio = x;
        r.worst_velocity_ratio = x / 2.0;
        r.peak_current = [x; JOINTS];
        r.achieved_p_tot = 2.0 + x;
        r
    }

    #[test]
    fn upper_is_the_largest_or_three_sigmas_above_the_mean() {
        assert_eq!(upper([0.7].into_iter()), 0.7);
        // 0, 0, 0, 1: mean 0.25, sample σ 0.5, so mean + 3σ = 1.75 > 1.
        assert!((upper([0.0, 0.0, 0.0, 1.0].into_iter()) - 1.75).abs() < 1e-12);
        // Equal values: no spread, the value itself.
        assert_eq!(upper([0.5; 16].into_iter()), 0.5);
        // 16 values, one far out: the largest wins over mean + 3σ.
        let mut v = vec![0.0; 15];
        v.push(10.0);
        let n: f64 = 16.0;
        let mean: f64 = 10.0 / n;
        let sigma = ((15.0 * mean * mean + (10.0 - mean).powi(2)) / (n - 1.0)).sqrt();
        assert!(mean + 3.0 * sigma < 10.0);
        assert_eq!(upper(v.into_iter()), 10.0);
    }

    #[test]
    fn worst_case_bounds_every_peak_the_tuner_reads() {
        let plan = plan();
        let records: Vec<_> = [0.5, 0.7, 0.6].iter().map(|&x| record(&plan, x)).collect();
        let w = worst_case(&records).unwrap();
        // mean 0.6, sample σ 0.1: bound 0.9 on every peak.
        let bound = 0.6 + 3.0 * 0.1;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(w.worst_current_ratio, bound));
        assert!(close(w.worst_velocity_ratio, bound / 2.0));
        assert!(close(w.achieved_p_tot, 2.0 + bound));
        assert!(close(w.transitions[0].peak_current[3], 1.0 + bound));
        assert!(
            w.transitions
                .iter()
                .all(|t| close(t.peak_current[0], bound))
        );
        assert!(w.peak_current.iter().all(|&p| close(p, bound)));
        assert!(w.segments.iter().all(|s| close(s.peak_velocity[0], 0.5)));
        // The base is the run nearest a limit.
        assert_eq!(w.run_id, records[1].run_id);
        assert!(w.usable() && w.within_limits());
    }

    #[test]
    fn one_run_that_tripped_makes_the_worst_case_a_trip() {
        let plan = plan();
        let mut records: Vec<_> = [0.5, 0.6].iter().map(|&x| record(&plan, x)).collect();
        records[0].outcome = RunOutcome::Tripped;
        records[0].trip = Some(Trip {
            time: 0.1,
            joint: 2,
            kind: LimitKind::Current,
            value: 8.0,
            level: 7.2,
        });
        let w = worst_case(&records).unwrap();
        assert_eq!(w.outcome, RunOutcome::Tripped);
        assert_eq!(w.trip, records[0].trip);
        assert!(!w.within_limits());
        assert!(worst_case(&[]).is_none());
    }

    #[test]
    fn one_plant_is_its_own_worst_case() {
        let plan = plan();
        let r = record(&plan, 0.8);
        assert_eq!(worst_case(std::slice::from_ref(&r)), Some(r));
    }
}

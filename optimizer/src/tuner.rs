//! The iterative search: which plan to run next given the runs so far, with the safety rules
//! (a run over a limit is never accepted, the next plan backs off and the step shrinks) and
//! the paper's stopping rule (stop when neither p_tot nor accuracy improves).
//!
//! [`Tuner::observe`] is a pure function of the records it is fed, so a journal of records
//! replays to exactly the same state (that is how `--resume` works).

use octotwin_core::cartesian::Floors;
use octotwin_core::msg::{Plan, RunOutcome, RunRecord, TimeBound};
use octotwin_core::tuning;
use octotwin_core::{JOINTS, Robot};
use octotwin_twin::perturb::Perturbation;
use serde::{Deserialize, Serialize};

use crate::methods::{self, Limits, with_transitions};
use crate::retime::{self, GRID_POINTS};

/// Which update rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The paper's (2.13)–(2.16), β dropped.
    Paper,
    /// Square root of the gravity/friction-compensated current ratio.
    Sqrt,
    /// Least-squares fits of D = α·q̈ + β per transition and joint, then (2.12b) solved.
    Model,
    /// Black-box Nelder–Mead on the log transition times (the paper's foil).
    Search,
    /// The time-optimal timing of the start's path on the description's model, planned for
    /// what the controller and drives add to its current ([`crate::retime`]), then its
    /// per-joint current factors corrected from the measured peaks.
    Topp,
}

impl Method {
    /// Every method, in table order.
    pub const ALL: [Method; 5] = [
        Method::Paper,
        Method::Sqrt,
        Method::Model,
        Method::Search,
        Method::Topp,
    ];

    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Paper => "paper",
            Method::Sqrt => "sqrt",
            Method::Model => "model",
            Method::Search => "search",
            Method::Topp => "topp",
        }
    }

    /// Default step size s.
    pub fn default_step(self) -> f64 {
        match self {
            Method::Paper => 0.5,
            Method::Sqrt => 0.7,
            Method::Model => 0.8,
            Method::Search | Method::Topp => 1.0,
        }
    }
}

/// Options of a search.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// Update rule.
    pub method: Method,
    /// Step size s (0 < s ≤ 1).
    pub step: f64,
    /// Safety margin: plans aim at (1 − margin) of the current and velocity limits.
    pub margin: f64,
    /// Most runs to use.
    pub max_runs: u32,
    /// Stop after this many accepted runs in a row that improve neither p_tot nor accuracy.
    pub patience: u32,
    /// Relative change that counts as an improvement.
    pub tolerance: f64,
    /// Stop once an accepted run is within this gap of its time-optimal bound (the record's
    /// p_tot / bound − 1); none: never stop on the bound.
    pub gap_tolerance: Option<f64>,
}

impl Settings {
    /// The defaults of [`octotwin_core::tuning`] for `method`, with its default step.
    pub fn new(method: Method) -> Settings {
        Settings {
            method,
            step: method.default_step(),
            margin: tuning::MARGIN,
            max_runs: tuning::MAX_RUNS,
            patience: tuning::PATIENCE,
            tolerance: tuning::TOLERANCE,
            gap_tolerance: None,
        }
    }
}

/// One iteration as the summary table shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Iteration {
    /// 1-based run count.
    pub run: u32,
    /// p_tot of the plan, s.
    pub p_tot: f64,
    /// Worst |current| / D_limit.
    pub current_ratio: f64,
    /// Worst |q̇| / S_limit.
    pub velocity_ratio: f64,
    /// Largest tracking error, rad.
    pub max_error: f64,
    /// The record's time-optimal bound and gap.
    #[serde(default)]
    pub bound: Option<TimeBound>,
    /// Tripped by the limit monitor.
    pub tripped: bool,
    /// Within every limit (eligible as best).
    pub accepted: bool,
    /// Step size after this iteration.
    pub step: f64,
}

/// What to do after a run.
#[derive(Clone, Debug, PartialEq)]
pub enum Next {
    /// Run this plan.
    Run(Box<Plan>),
    /// Stop: converged, out of runs, or the step vanished.
    Done(&'static str),
}

/// Step sizes below this end the search.
const MIN_STEP: f64 = 1e-3;

/// The search state.
pub struct Tuner {
    settings: Settings,
    limits: Limits,
    start: Plan,
    step: f64,
    best: Option<(Plan, RunRecord)>,
    /// Lowest tracking error of any accepted run, rad.
    best_error: f64,
    base: Option<(Plan, RunRecord)>,
    stall: u32,
    history: Vec<Iteration>,
    simplex: Option<NelderMead>,
    /// The description, for the time-optimal timings of [`Method::Topp`].
    robot: Robot,
    /// The per-joint current factors of the next time-optimal timing.
    topp_limits: octotwin_topp::Limits,
    /// The current factors each time-optimal timing ran with, by run (first run: index 0).
    topp_scales: Vec<octotwin_core::JointVec>,
    /// Plants the time-optimal timings must hold on beside the description.
    topp_plants: Vec<octotwin_topp::Plant>,
}

pub(crate) fn max_error(record: &RunRecord) -> f64 {
    record.max_error.iter().fold(0.0, |a, b| a.max(*b))
}

impl Tuner {
    /// A search from the safe plan `start` for `robot`'s current and velocity limits.
    pub fn new(start: Plan, robot: &Robot, settings: Settings) -> Tuner {
        let keep = 1.0 - settings.margin;
        let limits = Limits {
            current: robot.current_limits().map(|l| l * keep),
            velocity: robot.velocity_limits().map(|l| l * keep),
            floors: Floors::of(robot, &start, settings.margin),
        };
        let simplex = (settings.method == Method::Search).then(|| {
            NelderMead::new(
                start.transition_times.iter().map(|t| t.ln()).collect(),
                0.35,
            )
        });
        let settings_margin = settings.margin;
        Tuner {
            step: settings.step,
            settings,
            limits,
            start,
            best: None,
            best_error: f64::INFINITY,
            base: None,
            stall: 0,
            history: Vec::new(),
            simplex,
            topp_limits: retime::first_run_limits(robot, settings_margin),
            topp_scales: Vec::new(),
            topp_plants: Vec::new(),
            robot: robot.clone(),
        }
    }

    /// The same search with its time-optimal timings ([`Method::Topp`]) planned to hold on
    /// every plant of `plants` (the cell's, when it knows them: `--robust`) as well as on the
    /// description, so that even the first run is within the limits on each of them.
    pub fn on_plants(mut self, plants: &[Perturbation]) -> Tuner {
        self.topp_plants = plants
            .iter()
            .filter(|p| !p.is_identity())
            .map(|p| octotwin_topp::Plant {
                robot: p.apply(&self.robot),
                extra_payload: p.payload,
            })
            .collect();
        if !self.topp_plants.is_empty() {
            self.topp_limits = retime::robust_first_run_limits(&self.robot, self.settings.margin);
        }
        self
    }

    /// The time-optimal timing of the start's path with the current factors in use; the
    /// start itself if its path has none (the reason logged).
    fn timed(&self, run: u32) -> Plan {
        let mut plan = match octotwin_topp::timed_plan_on(
            &self.robot,
            &self.topp_plants,
            &self.start,
            &self.topp_limits,
            GRID_POINTS,
        ) {
            Ok((plan, _)) => plan,
            Err(e) => {
                tracing::warn!("no time-optimal timing of {}: {e}", self.start.label);
                self.start.clone()
            }
        };
        plan.run_id = self.start.run_id + u64::from(run) - 1;
        plan
    }

    /// After run `run` of a time-optimal timing: the next timing with the current factors
    /// corrected from the base run's peaks with the step — the run itself when it was
    /// accepted, else the best accepted run, the step halved (as the update rules back off),
    /// and with no accepted run yet this run with the whole correction — or done when they
    /// no longer move.
    fn next_timing(&mut self, record: &RunRecord, accepted: bool, run: u32) -> Next {
        let ran = self.topp_limits.current_scale;
        self.topp_scales.push(ran);
        let base = match (&self.base, accepted) {
            (_, true) => Some((ran, record.peak_current)),
            (Some((plan, base)), false) => plan
                .run_id
                .checked_sub(self.start.run_id)
                .and_then(|k| self.topp_scales.get(k as usize))
                .map(|scale| (*scale, base.peak_current)),
            (None, false) => None,
        };
        // No accepted run yet: the whole correction from this one's peaks.
        let (scale, peak, step) = match base {
            Some((scale, peak)) => (scale, peak, self.step),
            None => (ran, record.peak_current, 1.0),
        };
        let next = retime::corrected_scale(&scale, &peak, &self.robot, step);
        let moved = (0..JOINTS).any(|j| (next[j] / ran[j] - 1.0).abs() > self.settings.tolerance);
        self.topp_limits.current_scale = next;
        match (moved, accepted) {
            (true, _) => Next::Run(Box::new(self.timed(run + 1))),
            (false, true) => Next::Done("converged: the current factors no longer move"),
            (false, false) => {
                Next::Done("stalled: over a limit the current correction does not change")
            }
        }
    }

    /// The first plan to run.
    pub fn first(&mut self) -> Plan {
        match &mut self.simplex {
            Some(nm) => {
                let x = nm.ask();
                self.plan_at(&x, 1)
            }
            None if self.settings.method == Method::Topp => self.timed(1),
            None => self.start.clone(),
        }
    }

    fn plan_at(&self, log_t: &[f64], run: u32) -> Plan {
        let t = log_t.iter().map(|x| x.exp()).collect();
        let mut plan = with_transitions(&self.start, t, &self.limits);
        plan.run_id = self.start.run_id + u64::from(run) - 1;
        plan
    }

    /// The best accepted run so far.
    pub fn best(&self) -> Option<&(Plan, RunRecord)> {
        self.best.as_ref()
    }

    /// The iterations so far.
    pub fn history(&self) -> &[Iteration] {
        &self.history
    }

    /// Whether `record`'s gap to its time-optimal bound is within the gap tolerance.
    fn near_bound(&self, record: &RunRecord) -> bool {
        record
            .bound
            .zip(self.settings.gap_tolerance)
            .is_some_and(|(b, tol)| b.gap <= tol)
    }

    /// Takes the record of the last plan and decides the next one.
    pub fn observe(&mut self, plan: &Plan, record: &RunRecord) -> Next {
        let accepted = record.within_limits();
        let run = self.history.len() as u32 + 1;
        if accepted {
            let improved_time = self.best.as_ref().is_none_or(|(b, _)| {
                plan.duration() < b.duration() * (1.0 - self.settings.tolerance)
            });
            // Accuracy improves only on the lowest tracking error of any accepted run.
            let improved_accuracy =
                max_error(record) < self.best_error * (1.0 - self.settings.tolerance);
            self.best_error = self.best_error.min(max_error(record));
            // The best is the fastest accepted plan; the tolerance only decides what counts
            // as progress for the stopping rule.
            if self
                .best
                .as_ref()
                .is_none_or(|(b, _)| plan.duration() < b.duration())
            {
                self.best = Some((plan.clone(), record.clone()));
            }
            self.stall = if improved_time || improved_accuracy {
                0
            } else {
                self.stall + 1
            };
            self.base = Some((plan.clone(), record.clone()));
        } else if self.simplex.is_none() {
            // Over a limit: never accepted. Back off to the last good run with half the step.
            self.step *= 0.5;
            self.base = self.best.clone();
        }
        self.history.push(Iteration {
            run,
            p_tot: plan.duration(),
            current_ratio: record.worst_current_ratio,
            velocity_ratio: record.worst_velocity_ratio,
            max_error: max_error(record),
            bound: record.bound,
            tripped: record.outcome == RunOutcome::Tripped,
            accepted,
            step: self.step,
        });
        if run >= self.settings.max_runs {
            return Next::Done("run budget used");
        }
        if accepted && self.near_bound(record) {
            return Next::Done("converged: within the gap tolerance of the time-optimal bound");
        }
        if self.settings.method == Method::Topp {
            return self.next_timing(record, accepted, run);
        }
        // The paper's stopping rule; the black-box search stops on its simplex instead
        // (most of its evaluations improve nothing by design).
        if self.simplex.is_none() && self.stall >= self.settings.patience {
            return Next::Done("converged: neither p_tot nor accuracy improves");
        }
        if self.step < MIN_STEP {
            return Next::Done("step size vanished");
        }
        let mut next = match &mut self.simplex {
            Some(nm) => {
                nm.tell(search_cost(plan, record));
                if nm.size() < 1e-3 {
                    return Next::Done("simplex collapsed");
                }
                let x = nm.ask();
                return Next::Run(Box::new(self.plan_at(&x, run + 1)));
            }
            None => match &self.base {
                Some((p, r)) => self.update(p, r),
                // Even the safe start failed: slow everything down by half again.
                None => {
                    let slower = plan.transition_times.iter().map(|t| t * 1.5).collect();
                    with_transitions(plan, slower, &self.limits)
                }
            },
        };
        next.run_id = self.start.run_id + u64::from(run);
        Next::Run(Box::new(next))
    }

    fn update(&self, plan: &Plan, record: &RunRecord) -> Plan {
        let (l, s) = (&self.limits, self.step);
        match self.settings.method {
            Method::Paper => methods::paper(plan, record, l, s),
            Method::Sqrt => methods::sqrt(plan, record, l, s),
            Method::Model => methods::model(plan, record, l, s),
            Method::Search => unreachable!("the search method proposes through its simplex"),
            Method::Topp => unreachable!("the time-optimal timing is corrected in next_timing"),
        }
    }
}

/// Objective of the black-box search: p_tot, penalised beyond the limits and for trips.
fn search_cost(plan: &Plan, record: &RunRecord) -> f64 {
    let over = (record.worst_current_ratio.max(record.worst_velocity_ratio) - 1.0).max(0.0);
    let trip = if record.usable() { 0.0 } else { 1.0 };
    plan.p_tot() * (1.0 + 5.0 * over + trip)
}

/// Nelder–Mead as an ask/tell state machine (one function value per run).
/// Standard coefficients: reflection 1, expansion 2, contraction ½, shrink ½.
struct NelderMead {
    simplex: Vec<(Vec<f64>, f64)>,
    queue: Vec<Vec<f64>>,
    phase: Phase,
    pending: Option<Vec<f64>>,
}

#[derive(Clone, Debug)]
enum Phase {
    /// Evaluating queued vertices (the initial simplex, or after a shrink).
    Fill,
    Reflect,
    Expand {
        reflected: (Vec<f64>, f64),
    },
    Contract {
        reflected: (Vec<f64>, f64),
    },
}

impl NelderMead {
    fn new(x0: Vec<f64>, spread: f64) -> NelderMead {
        let mut queue = vec![x0.clone()];
        for i in 0..x0.len() {
            let mut x = x0.clone();
            x[i] -= spread; // shorter transitions: towards faster plans
            queue.push(x);
        }
        queue.reverse();
        NelderMead {
            simplex: Vec::new(),
            queue,
            phase: Phase::Fill,
            pending: None,
        }
    }

    fn size(&self) -> f64 {
        let Some((best, _)) = self.simplex.first() else {
            return f64::INFINITY;
        };
        if self.simplex.len() < best.len() + 1 {
            return f64::INFINITY;
        }
        self.simplex
            .iter()
            .flat_map(|(x, _)| x.iter().zip(best).map(|(a, b)| (a - b).abs()))
            .fold(0.0, f64::max)
    }

    fn centroid(&self) -> Vec<f64> {
        let n = self.simplex.len() - 1;
        let dim = self.simplex[0].0.len();
        (0..dim)
            .map(|d| self.simplex[..n].iter().map(|(x, _)| x[d]).sum::<f64>() / n as f64)
            .collect()
    }

    fn along(&self, coef: f64) -> Vec<f64> {
        let c = self.centroid();
        let worst = &self.simplex[self.simplex.len() - 1].0;
        c.iter()
            .zip(worst)
            .map(|(c, w)| c + coef * (c - w))
            .collect()
    }

    fn sort(&mut self) {
        self.simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    }

    fn ask(&mut self) -> Vec<f64> {
        let x = match self.phase {
            Phase::Fill => self.queue.pop().unwrap_or_else(|| self.along(1.0)),
            Phase::Reflect => self.along(1.0),
            Phase::Expand { .. } => self.along(2.0),
            Phase::Contract { ref reflected } => {
                let worst = self.simplex[self.simplex.len() - 1].1;
                self.along(if reflected.1 < worst { 0.5 } else { -0.5 })
            }
        };
        self.pending = Some(x.clone());
        x
    }

    fn tell(&mut self, f: f64) {
        let Some(x) = self.pending.take() else { return };
        let last = self.simplex.len().saturating_sub(1);
        self.phase = match std::mem::replace(&mut self.phase, Phase::Reflect) {
            Phase::Fill => {
                self.simplex.push((x, f));
                if self.queue.is_empty() {
                    self.sort();
                    Phase::Reflect
                } else {
                    Phase::Fill
                }
            }
            Phase::Reflect => {
                let (best, second_worst) = (self.simplex[0].1, self.simplex[last - 1].1);
                if f < best {
                    Phase::Expand { reflected: (x, f) }
                } else if f < second_worst {
                    self.simplex[last] = (x, f);
                    self.sort();
                    Phase::Reflect
                } else {
                    Phase::Contract { reflected: (x, f) }
                }
            }
            Phase::Expand { reflected } => {
                self.simplex[last] = if f < reflected.1 { (x, f) } else { reflected };
                self.sort();
                Phase::Reflect
            }
            Phase::Contract { reflected } => {
                let bound = reflected.1.min(self.simplex[last].1);
                if f < bound {
                    self.simplex[last] = (x, f);
                    self.sort();
                    Phase::Reflect
                } else {
                    // Shrink every vertex towards the best; re-evaluate them.
                    let best = self.simplex[0].clone();
                    let others: Vec<Vec<f64>> = self.simplex[1..]
                        .iter()
                        .map(|(v, _)| {
                            v.iter()
                                .zip(&best.0)
                                .map(|(a, b)| b + 0.5 * (a - b))
                                .collect()
                        })
                        .collect();
                    self.simplex = vec![best];
                    self.queue = others.into_iter().rev().collect();
                    Phase::Fill
                }
            }
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::methods::tests::record_of;
    use octotwin_core::msg::TransitionStats;
    use octotwin_core::tasks::{self, TaskKind};
    use proptest::prelude::*;

    fn settings(method: Method, max_runs: u32) -> Settings {
        Settings {
            max_runs,
            ..Settings::new(method)
        }
    }

    fn start(kind: TaskKind) -> Plan {
        tasks::build(&Robot::reference(), kind, 2)
            .expect("task")
            .plan
    }

    /// A completed record of `plan` with every peak current at `ratio` of the usable limit.
    fn record_at(tuner: &Tuner, plan: &Plan, ratio: f64, worst: f64) -> RunRecord {
        let stats = TransitionStats {
            peak_current: tuner.limits.current.map(|l| ratio * l),
            peak_acceleration: [0.0; octotwin_core::JOINTS],
            samples: Vec::new(),
        };
        let mut record = record_of(plan, vec![stats; plan.via.len()]);
        record.worst_current_ratio = worst;
        record
    }

    fn run(next: Next) -> Plan {
        match next {
            Next::Run(plan) => *plan,
            Next::Done(why) => panic!("stopped: {why}"),
        }
    }

    #[test]
    fn accepted_runs_become_the_best_and_a_run_over_a_limit_backs_off_with_half_the_step() {
        let robot = Robot::reference();
        let mut tuner = Tuner::new(
            start(TaskKind::PegInHole),
            &robot,
            settings(Method::Paper, 10),
        );
        let first = tuner.first();
        assert_eq!(first, tuner.start);
        let good = record_at(&tuner, &first, 0.5, 0.5);
        let second = run(tuner.observe(&first, &good));
        assert!(second.p_tot() < first.p_tot());
        assert_eq!(tuner.best().map(|b| &b.0), Some(&first));
        // The second run is over the current limit: not accepted, the step halves and the
        // next plan is the paper rule applied to the best run with that step.
        let over = record_at(&tuner, &second, 1.2, 1.1);
        let third = run(tuner.observe(&second, &over));
        let it = &tuner.history()[1];
        assert!(!it.accepted && it.step == 0.25, "{it:?}");
        assert_eq!(tuner.best().map(|b| &b.0), Some(&first));
        let mut expected = methods::paper(&first, &good, &tuner.limits, 0.25);
        expected.run_id = third.run_id;
        assert_eq!(third, expected);
        // A tripped run is never accepted either.
        let mut tripped = record_at(&tuner, &third, 0.5, 0.5);
        tripped.outcome = RunOutcome::Tripped;
        let _ = tuner.observe(&third, &tripped);
        assert!(!tuner.history()[2].accepted && tuner.history()[2].tripped);
    }

    #[test]
    fn stops_once_an_accepted_run_is_within_the_gap_tolerance_of_its_bound() {
        let robot = Robot::reference();
        let plan = start(TaskKind::PegInHole);
        let settings = Settings {
            gap_tolerance: Some(0.2),
            ..settings(Method::Paper, 10)
        };
        let mut tuner = Tuner::new(plan.clone(), &robot, settings);
        let mut record = record_at(&tuner, &plan, 0.5, 0.5);
        let bound = |gap| Some(TimeBound { seconds: 1.0, gap });
        record.bound = bound(0.3);
        let next = run(tuner.observe(&plan, &record));
        assert_eq!(tuner.history()[0].bound, record.bound);
        // Within the tolerance but over a limit: not a result, go on.
        let mut over = record_at(&tuner, &next, 1.2, 1.1);
        over.bound = bound(0.1);
        let next = run(tuner.observe(&next, &over));
        let mut near = record_at(&tuner, &next, 0.5, 0.5);
        near.bound = bound(0.2);
        assert!(matches!(
            tuner.observe(&next, &near),
            Next::Done("converged: within the gap tolerance of the time-optimal bound")
        ));
    }

    #[test]
    fn stops_after_patience_runs_that_improve_nothing_or_at_the_budget() {
        let robot = Robot::reference();
        let plan = start(TaskKind::PegInHole);
        let mut tuner = Tuner::new(plan.clone(), &robot, settings(Method::Sqrt, 10));
        let record = record_at(&tuner, &plan, 0.5, 0.5);
        // The same plan and record again and again: the first is progress, then two runs
        // without improvement end the search (patience 2).
        assert!(matches!(tuner.observe(&plan, &record), Next::Run(_)));
        assert!(matches!(tuner.observe(&plan, &record), Next::Run(_)));
        assert!(matches!(
            tuner.observe(&plan, &record),
            Next::Done("converged: neither p_tot nor accuracy improves")
        ));
        let mut tuner = Tuner::new(plan.clone(), &robot, settings(Method::Sqrt, 2));
        let _ = tuner.observe(&plan, &record);
        let mut better = record.clone();
        better.max_error = [1e-6; octotwin_core::JOINTS];
        assert!(matches!(
            tuner.observe(&plan, &better),
            Next::Done("run budget used")
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// Whatever the records say, no method proposes a plan that breaks the task's
        /// constraints, the plan checks or the robot's limits.
        #[test]
        fn no_method_proposes_a_plan_that_breaks_a_constraint(
            ratios in proptest::collection::vec((0.02f64..3.0, 0.2f64..1.4, any::<bool>()), 4),
            peg in any::<bool>(),
        ) {
            let robot = Robot::reference();
            let kind = if peg { TaskKind::PegInHole } else { TaskKind::BShape };
            let start = start(kind);
            for method in Method::ALL {
                let mut tuner = Tuner::new(start.clone(), &robot, settings(method, 10));
                let mut plan = tuner.first();
                for &(ratio, worst, trip) in &ratios {
                    let mut record = record_at(&tuner, &plan, ratio, worst);
                    if trip {
                        record.outcome = RunOutcome::Tripped;
                    }
                    match tuner.observe(&plan, &record) {
                        Next::Run(next) => plan = *next,
                        Next::Done(_) => break,
                    }
                    prop_assert_eq!(octotwin_core::Message::validate(&plan), Ok(()));
                    prop_assert_eq!(plan.check_limits(&robot), Ok(()));
                    prop_assert_eq!(&plan.constraints, &start.constraints);
                }
            }
        }
    }

    #[test]
    fn nelder_mead_minimises_a_quadratic_by_ask_and_tell() {
        let f = |x: &[f64]| (x[0] - 1.0).powi(2) + 3.0 * (x[1] + 0.5).powi(2) + 0.5 * x[0] * x[1];
        let mut nm = NelderMead::new(vec![3.0, 2.0], 0.5);
        for _ in 0..200 {
            let x = nm.ask();
            nm.tell(f(&x));
        }
        let (x, _) = &nm.simplex[0];
        // Minimum of the quadratic: ∇f = 0 → x₁ = −3.5/5.875, x₀ = 1 − x₁/4 (by hand).
        assert!(
            (x[0] - 1.1489).abs() < 1e-2 && (x[1] + 0.5957).abs() < 1e-2,
            "{x:?}"
        );
    }
}

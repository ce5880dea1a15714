//! The optimisation loop over Zenoh: send a plan, wait for its record, journal it, publish
//! progress, decide the next plan; until the tuner stops.

use std::path::Path;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use octotwin_core::msg::{OptimizerStatus, Plan, RunRecord};
use octotwin_core::{Message, Robot};

use crate::runner::PlanRunner;

use crate::journal::{Journal, Line};
use crate::tuner::{Iteration, Next, Settings, Tuner};

/// How an optimisation ended.
pub struct Outcome {
    /// Settings used.
    pub settings: Settings,
    /// p_tot of the safe start, s.
    pub start_p_tot: f64,
    /// Every iteration.
    pub history: Vec<Iteration>,
    /// Best accepted plan and its record.
    pub best: Option<(Plan, RunRecord)>,
    /// Why it stopped.
    pub reason: String,
    /// Runs aborted (twin or controller gone) and retried; not counted as data.
    pub aborted: u32,
    /// Wall time of the loop.
    pub wall: Duration,
    /// Simulated time of all runs, s.
    pub simulated: f64,
}

/// Options of the loop itself.
pub struct LoopOptions<'a> {
    /// Journal file; with `resume`, continue from it.
    pub journal: Option<&'a Path>,
    /// Continue from the journal instead of starting over.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
}

/// Runs the search from `start` (ignored when resuming) until the tuner stops.
pub fn optimize(
    cell: &mut dyn PlanRunner,
    robot: &Robot,
    start: Plan,
    settings: Settings,
    options: &LoopOptions,
) -> anyhow::Result<Outcome> {
    let began = Instant::now();
    let Opening {
        mut journal,
        settings,
        start,
        done,
    } = open_journal(options, settings, start)?;
    let mut tuner = Tuner::new(start.clone(), robot, settings.clone()).on_plants(&cell.plants());
    let mut plan = tuner.first();
    let mut stopped = replay(&mut tuner, &mut plan, &done)?;
    let bar = options
        .progress
        .then(|| progress_bar(&settings, &start, done.len()));
    let mut aborted = 0;
    let mut simulated: f64 = done.iter().map(|(_, r)| r.achieved_p_tot).sum();
    while stopped.is_none() {
        let record = cell.run(&plan, &mut aborted)?;
        simulated += record.achieved_p_tot;
        let run = tuner.history().len() as u32 + 1;
        if let Some(j) = &mut journal {
            j.append(&Line::Iteration {
                run,
                plan: plan.clone(),
                record: record.clone(),
            })?;
        }
        let next = tuner.observe(&plan, &record);
        let converged = matches!(next, Next::Done(_));
        report_iteration(&*cell, &settings, &tuner, &plan, converged, bar.as_ref());
        match next {
            Next::Run(p) => plan = *p,
            Next::Done(why) => stopped = Some(why.to_string()),
        }
    }
    if let Some(bar) = bar {
        bar.finish();
    }
    Ok(Outcome {
        start_p_tot: start.p_tot(),
        history: tuner.history().to_vec(),
        best: tuner.best().cloned(),
        reason: stopped.unwrap_or_default(),
        aborted,
        wall: began.elapsed(),
        simulated,
        settings,
    })
}

/// What a search begins from, as `open_journal` found it.
struct Opening {
    /// The journal to append the iterations to, if any.
    journal: Option<Journal>,
    /// Settings of the search.
    settings: Settings,
    /// The safe starting plan.
    start: Plan,
    /// Iterations already done (read back from the journal), to replay.
    done: Vec<(Plan, RunRecord)>,
}

/// Opens the journal and picks what the search starts from: with `resume` and an existing
/// journal, its settings, start and iterations done (the given `settings` and `start` are
/// ignored); otherwise a new journal (when a path is given) and no iterations done.
fn open_journal(options: &LoopOptions, settings: Settings, start: Plan) -> anyhow::Result<Opening> {
    let (journal, settings, start, done) = match (options.journal, options.resume) {
        (Some(path), true) if path.exists() => {
            let r = Journal::resume(path)?;
            tracing::info!(
                "resuming from {} after {} iterations",
                path.display(),
                r.done.len()
            );
            (Some(r.journal), r.settings, r.start, r.done)
        }
        (Some(path), _) => (
            Some(Journal::create(path, &settings, &start)?),
            settings,
            start,
            Vec::new(),
        ),
        (None, _) => (None, settings, start, Vec::new()),
    };
    Ok(Opening {
        journal,
        settings,
        start,
        done,
    })
}

/// Feeds the journalled iterations `done` to the fresh `tuner`, advancing `plan` to the next
/// one to run; returns why the search stopped if it already had. Fails unless the journal is
/// exactly what this tuner would have done.
fn replay(
    tuner: &mut Tuner,
    plan: &mut Plan,
    done: &[(Plan, RunRecord)],
) -> anyhow::Result<Option<String>> {
    for (logged, record) in done {
        anyhow::ensure!(
            logged == &*plan,
            "the journal does not match this search (plan {})",
            logged.run_id
        );
        match tuner.observe(logged, record) {
            Next::Run(p) => *plan = *p,
            Next::Done(why) => return Ok(Some(why.to_string())),
        }
    }
    Ok(None)
}

/// The progress bar over `settings.max_runs` runs, already at the `done` runs replayed.
fn progress_bar(settings: &Settings, start: &Plan, done: usize) -> ProgressBar {
    let bar = ProgressBar::new(u64::from(settings.max_runs));
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} runs  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(format!("{} {}", settings.method.name(), start.label));
    bar.set_position(done as u64);
    bar
}

/// Reports the iteration the tuner just observed (of `plan`): publishes its status and
/// moves the progress bar, if any, to it.
fn report_iteration(
    cell: &dyn PlanRunner,
    settings: &Settings,
    tuner: &Tuner,
    plan: &Plan,
    converged: bool,
    bar: Option<&ProgressBar>,
) {
    let last = tuner.history().last().cloned();
    if let Some(it) = &last {
        cell.publish(&status(settings, tuner, plan, it, converged));
        if let Some(bar) = bar {
            show_progress(bar, it);
        }
    }
}

/// Moves the progress bar to iteration `it` and shows its p_tot and limit ratios.
fn show_progress(bar: &ProgressBar, it: &Iteration) {
    bar.set_position(u64::from(it.run));
    bar.set_message(format!(
        "p_tot {:.3} s  current {:.2}  velocity {:.2}{}",
        it.p_tot,
        it.current_ratio,
        it.velocity_ratio,
        if it.accepted {
            ""
        } else {
            "  (over a limit: backed off)"
        }
    ));
}

/// The optimiser's status after iteration `it` (of `plan`).
fn status(
    settings: &Settings,
    tuner: &Tuner,
    plan: &Plan,
    it: &Iteration,
    converged: bool,
) -> OptimizerStatus {
    OptimizerStatus {
        schema: OptimizerStatus::VERSION,
        iteration: it.run,
        method: settings.method.name().into(),
        run_id: plan.run_id,
        p_tot: it.p_tot,
        best_p_tot: tuner.best().map(|(p, _)| p.duration()),
        step: it.step,
        current_ratio: it.current_ratio,
        velocity_ratio: it.velocity_ratio,
        max_error: it.max_error,
        bound: it.bound,
        accepted: it.accepted,
        converged,
    }
}

/// The per-iteration table: each run's p_tot, limit ratios, error, its path's time-optimal
/// bound and the gap p_tot / bound − 1.
pub fn print_table(outcome: &Outcome) {
    print_iterations(&outcome.history);
    match &outcome.best {
        Some((plan, record)) => println!(
            "  best p_tot {:.3} s (from {:.3} s: ×{:.2}){}; stopped: {}",
            plan.duration(),
            outcome.start_p_tot,
            outcome.start_p_tot / plan.duration(),
            bound_text(record),
            outcome.reason
        ),
        None => println!("  no run within the limits; stopped: {}", outcome.reason),
    }
}

/// The rows of runs, with a header.
pub fn print_iterations(history: &[Iteration]) {
    println!(
        "  run   p_tot [s]  bound [s]    gap  current  velocity  max err [rad]  trip  accepted"
    );
    for it in history {
        let (bound, gap) = match it.bound {
            Some(b) => (
                format!("{:.3}", b.seconds),
                format!("{:.0} %", 100.0 * b.gap),
            ),
            None => ("–".into(), "–".into()),
        };
        println!(
            "  {:>3}  {:>10.3}  {:>9}  {:>5}  {:>7.3}  {:>8.3}  {:>13.5}  {:>4}  {}",
            it.run,
            it.p_tot,
            bound,
            gap,
            it.current_ratio,
            it.velocity_ratio,
            it.max_error,
            if it.tripped { "yes" } else { "" },
            if it.accepted { "yes" } else { "no" }
        );
    }
}

/// ", N.N % above its bound of B s" when the record carries the bound.
pub fn bound_text(record: &RunRecord) -> String {
    record.bound.map_or(String::new(), |b| {
        format!(
            ", {:.1} % above its bound of {:.3} s",
            100.0 * b.gap,
            b.seconds
        )
    })
}

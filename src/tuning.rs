//! Defaults of the run-after-run tuning, in one place: the optimiser binary, its comparison
//! bench, the demo and the task builders all take them from here (the step size per update
//! rule lives with the rules, `octotwin_optimizer::tuner::Method::default_step`).

/// Safety margin: plans aim at (1 − margin) of every rate limit — current, joint velocity
/// and a task's TCP speed.
pub const MARGIN: f64 = 0.05;
/// Relative change of p_tot or of the tracking error that counts as an improvement for the
/// stopping rule.
pub const TOLERANCE: f64 = 5e-3;
/// Accepted runs in a row without improvement before the optimiser stops.
pub const PATIENCE: u32 = 2;
/// Most runs of one optimisation.
pub const MAX_RUNS: u32 = 30;
/// Shortest transition half-width any timing uses, s (ten control periods).
pub const MIN_TRANSITION: f64 = 0.01;

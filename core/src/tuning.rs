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
/// Smallest margin below a task's TCP speed limit. A slow stroke that starts from rest
/// through a transition the optimiser has shortened overshoots its planned speed: measured up
/// to 11 % (0.0601 m/s at a planned 0.054 m/s at the start of the peg's extraction), so the
/// 5 % margin of the current and velocity limits does not cover it.
pub const TCP_SPEED_MARGIN: f64 = 0.15;

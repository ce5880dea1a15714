//! What the benchmark binaries print (one JSON object or line on stdout) and `octotwin
//! bench` reads: typed so both sides share one definition. Not wire messages of the cell.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// What `octotwin-optimizer bench` prints (one JSON object on stdout), read by
/// `octotwin bench`: plans evaluated by cells embedded in the optimiser's process.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct EmbeddedBench {
    /// Simulated time of one run of the B-shape's safe start, s.
    pub run_simulated_s: f64,
    /// Median wall time of that run on one embedded cell, s.
    pub run_wall_s: f64,
    /// Median wall time of the same run's physics alone (the twin's simulation replaying the
    /// run's commands, with its states), s.
    pub run_physics_wall_s: f64,
    /// What one control period of that run costs, and its parts.
    pub period: PeriodCosts,
    /// Runs per wall second on one cell on one thread, and on two cells on two threads.
    pub throughput: [f64; 2],
    /// Robust optimisations of the B-shape on K perturbed plants, one per spread.
    pub robust: Vec<RobustBench>,
}

/// Median cost of one control period of an embedded run and of its parts, each timed alone
/// on what passed in that run (part of [`EmbeddedBench`]), ns.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct PeriodCosts {
    /// The whole period in the embedded cell.
    pub embedded_ns: f64,
    /// The twin's simulation: command, ten substeps, state.
    pub physics_ns: f64,
    /// The controller's lifecycle given the run's states (the limit monitor included).
    pub controller_ns: f64,
    /// Of that, the limit monitor.
    pub monitor_ns: f64,
    /// The run record made from the run's rows at its end, per period.
    pub record_ns: f64,
}

/// A robust optimisation against the nominal one (part of [`EmbeddedBench`]).
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct RobustBench {
    /// How far the plants differ from the description (the optimiser's `--spread`).
    pub spread: String,
    /// Plants every plan runs on.
    pub plants: u64,
    /// Iterations of the robust search.
    pub runs: usize,
    /// Wall time of the robust search, s.
    pub wall_s: f64,
    /// p_tot of the plan accepted on the nominal plant, s.
    pub nominal_p_tot: f64,
    /// p_tot of the robust plan, s.
    pub robust_p_tot: f64,
    /// Fresh plants (not the K) each plan was checked on.
    pub fresh_plants: usize,
    /// Of those, how many the nominal plan exceeded a limit on.
    pub nominal_over: usize,
    /// Of those, how many the robust plan exceeded a limit on.
    pub robust_over: usize,
}

/// What `octotwin-twin bench` prints (one JSON object on stdout), read by `octotwin bench`.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct PhysicsBench {
    /// Median time of one forward-dynamics evaluation of both arms, ns.
    pub forward_dynamics_ns: f64,
    /// Median time of one integration substep, ns.
    pub substep_ns: f64,
    /// Median time of one control period (10 substeps), ns.
    pub period_ns: f64,
    /// Median time of one shadow-twin period (prediction + observer), ns.
    pub shadow_step_ns: f64,
    /// The shadow twin's collision detection delays.
    pub shadow_detection: DetectionBench,
    /// MuJoCo's step of the same robot timed in the same run, or why it was not.
    pub mujoco: Result<MujocoBench, String>,
}

/// MuJoCo's step of the same robot at the same state, timestep and integrator (part of
/// [`PhysicsBench`]).
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct MujocoBench {
    /// The `mujoco` package's version.
    pub version: String,
    /// Median time of one `mj_step` in MuJoCo's native rollout (its C++ loop), ns.
    pub rollout_step_ns: f64,
    /// Median time of one `mj_step` called from a Python loop, ns.
    pub python_step_ns: f64,
}

/// The shadow twin's detection of simulated collisions (part of [`PhysicsBench`]).
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct DetectionBench {
    /// Collisions struck.
    pub collisions: usize,
    /// Collisions alarmed on the right joint with the right class.
    pub detected: usize,
    /// Collisions never alarmed.
    pub missed: usize,
    /// Collisions alarmed on another joint or as another class.
    pub wrong: usize,
    /// Each wrong alarm, described.
    pub wrong_alarms: Vec<String>,
    /// Detection delays of each joint's collisions, ms.
    pub delays_ms_per_joint: Vec<Vec<f64>>,
    /// Median detection delay, ms (none when nothing was detected).
    pub delay_p50_ms: Option<f64>,
    /// 90th percentile detection delay, ms.
    pub delay_p90_ms: Option<f64>,
    /// Maximum detection delay, ms.
    pub delay_max_ms: Option<f64>,
}

/// What `octotwin-stream-load` prints, one JSON line each: `ready` when every client has
/// received its first message, `done` when its standard input closed (read by
/// `octotwin bench --web-load`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StreamLoadLine {
    /// Every client is connected: what each received so far.
    Ready(Vec<StreamCounts>),
    /// The clients stop: what each received in all.
    Done(Vec<StreamCounts>),
}

/// What one stream client received.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StreamCounts {
    /// Messages.
    pub messages: u64,
    /// Their encoded bytes (the gRPC messages' protobuf encoding).
    pub bytes: u64,
}

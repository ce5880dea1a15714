//! What each component answers in the `config` of its `info` ([`super::ComponentInfo`]):
//! one struct per component, written by it and read back through the same struct by the
//! launcher, the fleet page and the tests. Counters and the figures other processes use are
//! typed; a component's own settings that only people read (the twin's friction model,
//! perturbation and faults, the controller's options and gains, the shadow's configuration
//! and thresholds) are carried as the component describes them.

use std::time::Duration;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::RealtimeMeasures;
use crate::histogram::Spread;

/// How the twin advances time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// Publish state k, wait for command k, integrate, publish state k+1.
    Lockstep,
    /// Step on the wall clock, holding the last command; watchdog on.
    Realtime,
}

/// Options of the twin node (`node` in its info).
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct TwinNode {
    /// Lockstep or real time.
    pub clock: Clock,
    /// Real time: a command older than this many periods triggers a protective stop.
    pub watchdog_periods: u64,
    /// Lockstep: republish the pending state this long after its last publication while its
    /// command has not come, so a lost message does not stall the loop (seconds on the
    /// wire).
    #[serde(with = "secs")]
    #[schemars(with = "f64")]
    pub republish: Duration,
    /// Stop after this many control periods (None: run until killed).
    pub max_steps: Option<u64>,
    /// Fault injection for tests of lossy links: drop this fraction of the arriving
    /// commands, chosen by a generator seeded with `drop_seed`.
    pub drop_commands: f64,
    /// Seed of the command-drop generator.
    pub drop_seed: u64,
    /// Real time: the last part of each period is waited for by spinning instead of
    /// sleeping, against late wake-ups under the default scheduler. Under SCHED_FIFO the
    /// wake-up is prompt and a spinning thread would keep Zenoh's threads (same priority,
    /// same core) from delivering the command, so it is zero there (seconds on the wire).
    #[serde(with = "secs")]
    #[schemars(with = "f64")]
    pub spin: Duration,
    /// The real-time measures taken at start-up.
    pub realtime: RealtimeMeasures,
}

impl Default for TwinNode {
    fn default() -> Self {
        TwinNode {
            clock: Clock::Lockstep,
            watchdog_periods: 5,
            republish: Duration::from_millis(20),
            max_steps: None,
            drop_commands: 0.0,
            drop_seed: 0,
            spin: Duration::from_micros(200),
            realtime: RealtimeMeasures::default(),
        }
    }
}

/// A [`Duration`] as seconds.
mod secs {
    use std::time::Duration;

    pub fn serialize<S: serde::Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_f64(d.as_secs_f64())
    }

    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Duration, D::Error> {
        let secs: f64 = serde::Deserialize::deserialize(d)?;
        Duration::try_from_secs_f64(secs).map_err(serde::de::Error::custom)
    }
}

/// The twin's counters (`stats` in its info, and in its log when it stops).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TwinStats {
    /// Control periods integrated.
    pub steps: u64,
    /// Commands that did not decode or validate.
    pub rejected: u64,
    /// Commands not applied: for another step than the pending one (lockstep), or older
    /// than the last applied one or for a future state (real time).
    pub stale_commands: u64,
    /// Lockstep: states republished after the timeout.
    pub republished: u64,
    /// Real time: periods whose work finished after their deadline.
    pub deadline_misses: u64,
    /// Real time: watchdog stops.
    pub watchdog_stops: u64,
    /// Real time: periods, with the drives enabled, that began without a new command (the
    /// previous one was held): lost, late or bunched commands.
    pub missed_commands: u64,
    /// Real time: periods, with the drives enabled, that began with a new command.
    pub fresh_commands: u64,
    /// Real time: periods with the drives off. With `fresh_commands` and
    /// `missed_commands` this accounts for every period: their sum is `steps`.
    pub idle_periods: u64,
    /// Valid commands discarded by the `drop_commands` fault injection.
    pub dropped_commands: u64,
    /// Resets done (answered with the new state).
    pub resets: u64,
    /// Median state → command latency (publication of state k to arrival of command k), µs.
    pub latency_p50_us: f64,
    /// 99th percentile state → command latency, µs.
    pub latency_p99_us: f64,
    /// Maximum state → command latency, µs.
    pub latency_max_us: f64,
    /// Median interval between consecutive state publications (lockstep: one whole loop;
    /// real time: the period plus jitter), µs.
    pub period_p50_us: f64,
    /// 99th percentile of that interval, µs.
    pub period_p99_us: f64,
    /// Maximum of that interval, µs.
    pub period_max_us: f64,
    /// Real time: median lateness past its deadline at which the loop was ready to publish,
    /// µs: a late wake-up (the scheduler), or a step that overran.
    pub ready_late_p50_us: f64,
    /// 99th percentile of that lateness, µs.
    pub ready_late_p99_us: f64,
    /// Maximum of that lateness, µs.
    pub ready_late_max_us: f64,
    /// Real time: median time to integrate a period and encode its state, µs.
    pub compute_p50_us: f64,
    /// 99th percentile of that time, µs.
    pub compute_p99_us: f64,
    /// Maximum of that time, µs.
    pub compute_max_us: f64,
    /// Real time: periods whose work (step, encode, publication) took over 1 ms of wall
    /// time: stalls.
    pub busy_stalls: u64,
    /// Wall time of those stalls' work, summed, µs.
    pub busy_stall_wall_us: f64,
    /// CPU time the loop thread ran during that work, summed, µs: far below the wall time
    /// means the thread was not running (preempted, or its CPU taken by the hypervisor).
    pub busy_stall_cpu_us: f64,
    /// Times the loop thread blocked (voluntary context switches) during that work.
    pub busy_stall_blocked: u64,
    /// Times the loop thread was preempted (involuntary context switches) during that work:
    /// with neither, time off the CPU was taken by the hypervisor.
    pub busy_stall_preempted: u64,
    /// Real time: median time to hand a state to Zenoh, µs.
    pub publish_p50_us: f64,
    /// 99th percentile of that time, µs.
    pub publish_p99_us: f64,
    /// Maximum of that time, µs.
    pub publish_max_us: f64,
}

impl TwinStats {
    /// State → command latency.
    pub fn latency(&self) -> Spread {
        spread(
            self.latency_p50_us,
            self.latency_p99_us,
            self.latency_max_us,
        )
    }

    /// Interval between consecutive state publications.
    pub fn period(&self) -> Spread {
        spread(self.period_p50_us, self.period_p99_us, self.period_max_us)
    }

    /// Real time: lateness past the deadline at which the loop was ready to publish.
    pub fn ready_late(&self) -> Spread {
        spread(
            self.ready_late_p50_us,
            self.ready_late_p99_us,
            self.ready_late_max_us,
        )
    }

    /// Real time: time to integrate a period and encode its state.
    pub fn compute(&self) -> Spread {
        spread(
            self.compute_p50_us,
            self.compute_p99_us,
            self.compute_max_us,
        )
    }

    /// Real time: time to hand a state to Zenoh.
    pub fn publish(&self) -> Spread {
        spread(
            self.publish_p50_us,
            self.publish_p99_us,
            self.publish_max_us,
        )
    }
}

fn spread(p50_us: f64, p99_us: f64, max_us: f64) -> Spread {
    Spread {
        p50_us,
        p99_us,
        max_us,
    }
}

/// `config` of the twin's info.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct TwinInfo {
    /// The node's options.
    pub node: TwinNode,
    /// Control period, s.
    pub period: f64,
    /// Integration substep, s.
    pub substep: f64,
    /// The plant's friction model, as the twin describes it.
    pub friction: serde_json::Value,
    /// Payload the plant carries at the left and right TCP, kg (the plan's, or the
    /// perturbation's hidden one).
    pub payload: [f64; 2],
    /// Payload the last plan or reset asked for, kg.
    pub requested_payload: [f64; 2],
    /// How the plant differs from its description (`--perturb`), as the twin describes it.
    pub perturbation: serde_json::Value,
    /// Injected faults (`--fault`), as the twin describes them.
    pub faults: serde_json::Value,
    /// The step of the current state.
    pub step: u64,
    /// Counters.
    pub stats: TwinStats,
}

/// `config` of the controller's info.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct ControllerInfo {
    /// The node's options, as the controller describes them.
    pub node: serde_json::Value,
    /// The joint controllers' gains, as the controller describes them.
    pub gains: serde_json::Value,
    /// Whether a run is in progress.
    pub busy: bool,
    /// Runs started.
    pub runs: u64,
    /// Plans and states that did not decode or validate.
    pub rejected: u64,
    /// Time to handle one state during a run (receipt to command sent).
    pub handling: Spread,
}

/// The viewer's counters (`stats` in its info, and in its log when it stops).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ViewerStats {
    /// States logged.
    pub states: u64,
    /// Messages (and info queries) dropped because the queue was full.
    pub dropped: u64,
    /// Payloads that did not decode or validate (a plan outside the robot's range included).
    pub rejected: u64,
}

/// `config` of the viewer's info.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct ViewerInfo {
    /// Counters.
    pub stats: ViewerStats,
    /// With `--serve-web`: the page to open in a browser.
    pub web_viewer_url: Option<String>,
    /// With `--serve-web`: data chunks dropped from the stream while browsers read slowly.
    pub web_stream_dropped: Option<u64>,
}

/// The shadow twin's counters (`stats` in its info).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ShadowStats {
    /// States taken.
    pub states: u64,
    /// States the shadow followed (a residual was published).
    pub followed: u64,
    /// Jumps in the state steps (late start, lost or skipped states): the shadow restarted.
    pub gaps: u64,
    /// States missed in those gaps.
    pub missing_states: u64,
    /// States older than or equal to the last one (reordered or republished): ignored.
    pub reordered: u64,
    /// States whose period had no command to predict with.
    pub missing_commands: u64,
    /// States out of the joints' reach or speed (validated messages, but no robot's).
    pub implausible: u64,
    /// Times the shadow stopped following (gaps, drives off, resets, missing commands).
    pub restarts: u64,
    /// Alarms raised.
    pub alarms: u64,
}

/// `config` of the shadow twin's info.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct ShadowInfo {
    /// The shadow's options, as it describes them.
    pub shadow: serde_json::Value,
    /// The residual thresholds in use, as the shadow describes them.
    pub thresholds: serde_json::Value,
    /// Counters.
    pub stats: ShadowStats,
    /// Payloads that did not decode or validate.
    pub rejected: u64,
    /// Messages dropped because the shadow's queue was full.
    pub dropped: u64,
}

/// What `octotwin-optimizer bench` prints (one JSON object on stdout), read by
/// `octotwin bench`: plans evaluated by cells embedded in the optimiser's process.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
pub struct EmbeddedBench {
    /// Simulated time of one run of the B-shape's safe start, s.
    pub run_simulated_s: f64,
    /// Median wall time of that run on one embedded cell, s.
    pub run_wall_s: f64,
    /// Runs per wall second on one cell on one thread, and on two cells on two threads.
    pub throughput: [f64; 2],
    /// Robust optimisations of the B-shape on K perturbed plants, one per spread.
    pub robust: Vec<RobustBench>,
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

//! What each component answers on its `info` key: [`ComponentInfo`], and in its `config`
//! one struct per component, written by it and read back through the same struct by the
//! launcher, the fleet page and the tests. Counters and the figures other processes use are
//! typed; a component's own settings that only people read (the twin's friction model,
//! perturbation and faults, the controller's options and gains, the shadow's configuration
//! and thresholds) are carried as the component describes them.

use std::time::Duration;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Message;
use crate::histogram::Spread;
use crate::robot::{JOINTS, Robot};

/// Summary of one joint in [`ComponentInfo`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointInfo {
    /// Joint name, `left_1` … `right_4`: the one scheme of the URDF, the viewer's entity
    /// paths and the reports.
    pub name: String,
    /// What the joint's drive is called in the drive table (`shoulder`); empty from a
    /// component built before this field.
    #[serde(default)]
    pub drive: String,
    /// Position limits, rad.
    pub lower: f64,
    /// Upper position limit, rad.
    pub upper: f64,
    /// Velocity limit, rad/s.
    pub velocity_limit: f64,
    /// Current limit, A.
    pub current_limit: f64,
    /// Gear ratio.
    pub gear: f64,
}

/// The real-time measures a twin or controller took at start-up (in its `info`).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RealtimeMeasures {
    /// SCHED_FIFO priority of the loop thread, if taken.
    pub fifo_priority: Option<u8>,
    /// SCHED_FIFO priority of Zenoh's threads, if taken.
    pub zenoh_priority: Option<u8>,
    /// Whether all memory is locked (`mlockall`).
    pub memory_locked: bool,
    /// CPUs the process is pinned to (empty: not pinned).
    pub cpus: Vec<usize>,
    /// The measures the host refused, each with why and what it costs.
    pub refused: Vec<String>,
}

/// Reply of every component's `info` queryable. JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ComponentInfo {
    /// Schema version.
    pub schema: u16,
    /// Component name.
    pub component: String,
    /// Crate version.
    pub version: String,
    /// Cell name.
    pub cell: String,
    /// Component-specific configuration and live counters: one of [`TwinInfo`],
    /// [`ControllerInfo`], [`ViewerInfo`], [`ShadowInfo`] (read it with
    /// [`ComponentInfo::config_as`]); `null` if the component could not serialise it (logged
    /// there).
    pub config: serde_json::Value,
    /// URDF robot name.
    pub robot: String,
    /// The joints, ordered left 1–4, right 1–4.
    pub joints: Vec<JointInfo>,
}

impl ComponentInfo {
    /// The `config` as the component's info struct `T` ([`TwinInfo`], …).
    pub fn config_as<T: serde::de::DeserializeOwned>(&self) -> Result<T, crate::DecodeError> {
        serde_json::from_value(self.config.clone()).map_err(|e| crate::DecodeError::Invalid {
            kind: Self::KIND,
            reason: format!("{} info: {e}", self.component),
        })
    }

    /// Info of `component` running `robot`, with its own configuration.
    pub fn new(component: &str, cell: &str, robot: &Robot, config: serde_json::Value) -> Self {
        let joints = (0..JOINTS)
            .map(|j| JointInfo {
                name: crate::robot::joint_name(j),
                drive: robot.drives[j].name.clone(),
                lower: robot.limits[j].lower,
                upper: robot.limits[j].upper,
                velocity_limit: robot.limits[j].velocity,
                current_limit: robot.drives[j].current_limit,
                gear: robot.drives[j].gear,
            })
            .collect();
        ComponentInfo {
            schema: ComponentInfo::VERSION,
            component: component.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            cell: cell.into(),
            config,
            robot: robot.name.clone(),
            joints,
        }
    }
}

wire_message!(ComponentInfo, Json, version 3, oldest 1);

/// How the twin advances time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// Publish state k, wait for command k, integrate, publish state k+1.
    Lockstep,
    /// Step on the wall clock, holding the last command; watchdog on.
    Realtime,
}

/// Options of the twin node (`node` in its info). Fields missing from an older twin's info
/// take their defaults.
#[derive(Clone, Debug, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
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
    /// Real time, paced (`--pace`): with the drives on, a period is never integrated before
    /// the command answering the last state has arrived, so a stall of the host stretches
    /// simulated time instead of starving the plant of commands; the watchdog is then the
    /// wall-clock `paced_timeout`, not `watchdog_periods`.
    pub paced: bool,
    /// Paced: a protective stop when no command has come for this long (seconds on the wire).
    #[serde(with = "secs")]
    #[schemars(with = "f64")]
    pub paced_timeout: Duration,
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
            paced: false,
            paced_timeout: Duration::from_millis(200),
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

/// The twin's counters (`stats` in its info, and in its log when it stops). Counters missing
/// from an older twin's info read as zero.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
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
    /// Paced: periods that began over half a period late (the command came late, or the loop
    /// woke late) and stretched simulated time instead of being caught up.
    pub paced_stalls: u64,
    /// Paced: wall time those stalls added to the run, summed, µs.
    pub paced_stretch_us: f64,
    /// Real time: simulated time over wall time since the loop started (1 on a host that
    /// keeps up; below 1 by the stretch of a paced twin).
    pub realtime_factor: f64,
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

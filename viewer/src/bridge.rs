//! What the bridge logs to rerun, and where.
//!
//! - `world/{left,right}/link{1..4}`: a capsule per link in the link's own frame (static)
//!   and the link's pose as a `Transform3D` on `sim_time`, by forward kinematics of the
//!   measured joint angles; `world/{arm}/tcp` the TCP point, `world/{arm}/tcp/path` its
//!   trail during the current run, `world/{arm}/plan` the commanded Cartesian path and its
//!   via points, `world/{arm}/payload` the payload at the TCP.
//! - `track/{joint}/{position,velocity,torque,current}/{actual,desired,limit_max,limit_min}`:
//!   the track record (the paper's Figs 6–8), sent in columns of [`BATCH`] periods.
//! - `track/{joint}/{position,velocity,torque,current}/run/{id}`: the same per run on the
//!   run-relative `run_time` timeline (time since the run's start; also on `sim_time`), so
//!   that runs overlay; `…/run/{limit_max,limit_min}` the limits on `run_time`. When the
//!   optimiser stops, the layout shows its first and best run side by side on `run_time`.
//! - `optimizer/{p_tot,current_ratio,velocity_ratio}` on the `run` timeline (iteration) and
//!   `runs/{p_tot,…}` on the `run_id` timeline; both also on `sim_time`, at the end of the
//!   run they report, so the layout's plots all work on the timeline the viewer opens with.
//! - `shadow/{joint}/{external_torque,position}`: the shadow twin's residuals on `sim_time`
//!   (momentum-observer torque, N·m; predicted − measured position, rad), in columns like
//!   the track record; `shadow/alarms` its alarms as text-log entries, and
//!   `world/{arm}/link{k}/alarm` a red marker at the joint of the alarmed link.
//!
//! The layout (a rerun blueprint): the live tab gives the 3D view of both arms three fifths
//! of its width, from a fixed eye behind and above the shoulders, beside the four track
//! plots; the optimiser's and the shadow's panels join it, under the 3D view, with their
//! component's first data, so that a cell without them shows no empty panels.

use std::collections::VecDeque;

use nalgebra::UnitQuaternion;
use octotwin_core::kinematics::arm_q;
use octotwin_core::msg::{
    JointState, OptimizerStatus, Plan, RunRecord, Setpoint, ShadowAlarm, ShadowResidual,
};
use octotwin_core::{ARM_JOINTS, Arm, JOINTS, Robot};
use rerun::{RecordingStream, TimeColumn};

/// Control periods per columnar send of the time series.
pub const BATCH: usize = 250;
/// 3D poses are logged every this many control periods (50 Hz at 1 kHz).
pub const POSE_EVERY: u64 = 20;
/// Longest TCP trail kept, in logged poses.
const TRAIL: usize = 2000;

/// Entity name of joint `j` (0..7): `left_1` … `right_4`.
pub use octotwin_core::robot::joint_name;

/// Columns of one quantity of one joint awaiting a send.
#[derive(Default)]
struct Series {
    times: Vec<f64>,
    values: Vec<f64>,
}

impl Series {
    fn push(&mut self, t: f64, v: f64) {
        self.times.push(t);
        self.values.push(v);
    }
}

/// The bridge state: the recording and the batches being filled.
pub struct Bridge {
    rec: RecordingStream,
    robot: Robot,
    period: f64,
    /// Per joint: position, velocity, torque, current (actual), then the desired ones.
    actual: Vec<[Series; 4]>,
    desired: Vec<[Series; 4]>,
    /// Per joint: the shadow's external torque and position residual.
    shadow: Vec<[Series; 2]>,
    pending: usize,
    trail: [Vec<[f32; 3]>; 2],
    last_run: Option<u64>,
    last_step: Option<u64>,
    /// Simulated time of the newest state.
    last_time: Option<f64>,
    /// The run-relative track record (`track/{joint}/{q}/run/{id}`).
    runs: RunSeries,
    /// First and best run of the optimisation seen, for the comparison layout.
    optimisation: Optimisation,
    /// The live tab's optional panels (their components have sent data) and 3D eye.
    layout: Layout,
    /// Records and states logged.
    pub logged_states: u64,
}

/// The track record of the current run on the run-relative `run_time` timeline: each state
/// paired with the controller's setpoint of the same step, which carries the run id and the
/// time since the run's start. Either may arrive first, so the newest few of each wait.
#[derive(Default)]
struct RunSeries {
    /// Run being collected and the `run_time` of its newest sample.
    run: Option<(u64, f64)>,
    /// Per joint: position, velocity, torque, current, with `sim_time` beside `run_time`.
    series: Vec<[Series; 4]>,
    sim_times: Vec<f64>,
    /// States not yet paired with a setpoint (newest last).
    states: VecDeque<JointState>,
    /// Setpoints (step, run id, run time) not yet paired with a state.
    setpoints: VecDeque<(u64, u64, f64)>,
}

/// States or setpoints kept waiting for their partner.
const PAIRING: usize = 256;

/// What the optimiser's statuses say about its runs.
#[derive(Default)]
struct Optimisation {
    /// Run id of the first iteration.
    first: Option<(u64, f64)>,
    /// Fastest accepted run: id and p_tot.
    best: Option<(u64, f64)>,
    /// The (first, best) pair the comparison layout was last sent for.
    shown: Option<(u64, u64)>,
}

/// The live tab's panels of components that need not run (an optimiser, a shadow twin): each
/// joins the layout with its component's first data, so that until then the 3D view and the
/// track record have the room.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Panels {
    optimiser: bool,
    shadow: bool,
}

impl Panels {
    const OPTIMISER: Panels = Panels {
        optimiser: true,
        shadow: false,
    };
    const SHADOW: Panels = Panels {
        optimiser: false,
        shadow: true,
    };

    fn and(self, other: Panels) -> Panels {
        Panels {
            optimiser: self.optimiser || other.optimiser,
            shadow: self.shadow || other.shadow,
        }
    }
}

/// Where the 3D view looks from and at, in the world frame (m).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Eye {
    position: [f32; 3],
    look_target: [f32; 3],
}

impl Eye {
    /// Behind the arms and above their shoulders (the robot's x forward, z up), looking at
    /// the middle of their forward reach at shoulder height from 1.8 times that reach: both arms
    /// and the work in front of them in rerun's 55° field of view, left arm on the left. A
    /// fixed eye: rerun's default one follows the scene's bounds as the arms move.
    fn over_the_shoulders(robot: &Robot) -> Eye {
        let (mut shoulders, mut reach) = (nalgebra::Vector3::zeros(), 0.0f64);
        for arm in Arm::BOTH {
            let chain = robot.arm(arm);
            shoulders += chain.links[0].origin.translation + chain.links[1].origin.translation;
            let beyond: f64 = chain.links[2..]
                .iter()
                .map(|l| l.origin.translation.norm())
                .sum();
            reach = reach.max(beyond + chain.tcp.translation.norm());
        }
        let target = shoulders / 2.0 + nalgebra::Vector3::new(reach / 2.0, 0.0, 0.0);
        let from = nalgebra::Vector3::new(-0.9, -0.45, 0.8).normalize() * 1.8 * reach;
        let f32s = |v: nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        Eye {
            position: f32s(target + from),
            look_target: f32s(target),
        }
    }
}

/// What the layout's live tab shows besides its fixed panels.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Layout {
    panels: Panels,
    eye: Eye,
}

/// Plot colour (RGBA) of each joint: left arm cool hues, right arm warm ones.
const JOINT_COLOURS: [u32; JOINTS] = [
    0x1F77B4FF, 0x2CA02CFF, 0x9467BDFF, 0x17BECFFF, 0xFF7F0EFF, 0x8C564BFF, 0xE377C2FF, 0xBCBD22FF,
];

const QUANTITIES: [&str; 4] = ["position", "velocity", "torque", "current"];

/// The shadow twin's residuals logged per joint.
const SHADOW_RESIDUALS: [&str; 2] = ["external_torque", "position"];

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("rerun: {e}")
}

/// The left arm's links in 3D (RGBA).
pub const LEFT_ARM_COLOR: u32 = 0x4C9BE8FF;
/// The right arm's links in 3D (RGBA).
pub const RIGHT_ARM_COLOR: u32 = 0xE8804CFF;
/// The marker on an alarmed link in 3D (RGBA).
pub const ALARM_COLOR: u32 = 0xD64545FF;

impl Bridge {
    /// A bridge logging into `rec`; logs the static geometry, limits' styles and blueprint.
    pub fn new(rec: RecordingStream, robot: &Robot, period: f64) -> anyhow::Result<Bridge> {
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())
            .map_err(err)?;
        log_link_capsules(&rec, robot)?;
        log_track_styles(&rec)?;
        log_shadow_styles(&rec)?;
        let layout = Layout {
            panels: Panels::default(),
            eye: Eye::over_the_shoulders(robot),
        };
        blueprint(&rec, layout)?;
        Ok(Bridge {
            rec,
            robot: robot.clone(),
            period,
            actual: (0..JOINTS).map(|_| Default::default()).collect(),
            desired: (0..JOINTS).map(|_| Default::default()).collect(),
            shadow: (0..JOINTS).map(|_| Default::default()).collect(),
            pending: 0,
            trail: [Vec::new(), Vec::new()],
            last_run: None,
            last_step: None,
            last_time: None,
            runs: RunSeries {
                series: (0..JOINTS).map(|_| Default::default()).collect(),
                ..Default::default()
            },
            optimisation: Optimisation::default(),
            layout,
            logged_states: 0,
        })
    }

    /// One twin state: track record columns, and every [`POSE_EVERY`] periods the 3D pose.
    /// A state the twin republished (same step, while it waits in lockstep) is logged once;
    /// a smaller step is a restarted twin and is logged.
    pub fn state(&mut self, s: &JointState) -> anyhow::Result<()> {
        if self.last_step == Some(s.step) {
            return Ok(());
        }
        self.last_step = Some(s.step);
        self.last_time = Some(s.sim_time);
        let t = s.sim_time;
        for j in 0..JOINTS {
            let a = &mut self.actual[j];
            a[0].push(t, s.q[j]);
            a[1].push(t, s.qd[j]);
            a[2].push(t, s.torque[j]);
            a[3].push(t, s.current[j]);
        }
        self.logged_states += 1;
        self.pending += 1;
        let waiting = &mut self.runs.setpoints;
        if let Some(k) = waiting.iter().position(|w| w.0 == s.step) {
            let (_, run, time) = waiting.remove(k).unwrap_or_default();
            self.run_sample(s, run, time)?;
        } else {
            let states = &mut self.runs.states;
            if states.back().is_some_and(|b| b.step > s.step) {
                states.clear(); // a restarted twin counts from 0 again
            }
            if states.len() >= PAIRING {
                states.pop_front();
            }
            states.push_back(s.clone());
        }
        if self.pending >= BATCH {
            self.flush_series()?;
        }
        if s.step.is_multiple_of(POSE_EVERY) {
            self.pose(s)?;
        }
        Ok(())
    }

    /// One setpoint: the desired series, and the run-relative sample of its state.
    pub fn setpoint(&mut self, sp: &Setpoint) -> anyhow::Result<()> {
        let states = &mut self.runs.states;
        if let Some(k) = states.iter().position(|st| st.step == sp.step) {
            if let Some(state) = states.remove(k) {
                self.run_sample(&state, sp.run_id, sp.time)?;
            }
        } else {
            if self.runs.setpoints.len() >= PAIRING {
                self.runs.setpoints.pop_front();
            }
            self.runs.setpoints.push_back((sp.step, sp.run_id, sp.time));
        }
        let t = sp.step as f64 * self.period;
        for j in 0..JOINTS {
            let d = &mut self.desired[j];
            d[0].push(t, sp.q[j]);
            d[1].push(t, sp.qd[j]);
            d[3].push(t, sp.current[j]);
        }
        if self.last_run != Some(sp.run_id) {
            self.last_run = Some(sp.run_id);
            self.trail = [Vec::new(), Vec::new()];
        }
        Ok(())
    }

    /// State `s` at `time` since the start of run `run`, on the run-relative series. A new
    /// run id first sends what was collected of the previous run and names the new series.
    fn run_sample(&mut self, s: &JointState, run: u64, time: f64) -> anyhow::Result<()> {
        match self.runs.run {
            Some((id, _)) if id == run => {}
            _ => {
                self.flush_run()?;
                for j in 0..JOINTS {
                    let name = joint_name(j);
                    for q in QUANTITIES {
                        let style = rerun::SeriesLines::new()
                            .with_colors([JOINT_COLOURS[j]])
                            .with_names([format!("{name} run {run}")]);
                        self.rec
                            .log_static(format!("track/{name}/{q}/run/{run}"), &style)
                            .map_err(err)?;
                    }
                }
            }
        }
        self.runs.run = Some((run, time));
        self.runs.sim_times.push(s.sim_time);
        for j in 0..JOINTS {
            let series = &mut self.runs.series[j];
            for (k, v) in [s.q[j], s.qd[j], s.torque[j], s.current[j]]
                .into_iter()
                .enumerate()
            {
                series[k].push(time, v);
            }
        }
        Ok(())
    }

    /// Sends the collected run-relative columns (on `run_time` and `sim_time`), and the
    /// velocity and current limits over the run on `run_time`.
    fn flush_run(&mut self) -> anyhow::Result<()> {
        let Some((run, end)) = self.runs.run else {
            return Ok(());
        };
        let sim_times = std::mem::take(&mut self.runs.sim_times);
        if sim_times.is_empty() {
            return Ok(());
        }
        let limits = (self.robot.current_limits(), self.robot.velocity_limits());
        for j in 0..JOINTS {
            let name = joint_name(j);
            for (qi, q) in QUANTITIES.iter().enumerate() {
                let series = &mut self.runs.series[j][qi];
                let times = std::mem::take(&mut series.times);
                let values = std::mem::take(&mut series.values);
                self.rec
                    .send_columns(
                        format!("track/{name}/{q}/run/{run}"),
                        [
                            TimeColumn::new_duration_secs("run_time", times),
                            TimeColumn::new_duration_secs("sim_time", sim_times.clone()),
                        ],
                        rerun::Scalars::new(values)
                            .columns_of_unit_batches()
                            .map_err(err)?,
                    )
                    .map_err(err)?;
                let limit = match *q {
                    "current" => limits.0[j],
                    "velocity" => limits.1[j],
                    _ => continue,
                };
                for (sign, label) in [(1.0, "limit_max"), (-1.0, "limit_min")] {
                    self.rec
                        .send_columns(
                            format!("track/{name}/{q}/run/{label}"),
                            [TimeColumn::new_duration_secs("run_time", [0.0, end])],
                            rerun::Scalars::new([sign * limit, sign * limit])
                                .columns_of_unit_batches()
                                .map_err(err)?,
                        )
                        .map_err(err)?;
                }
            }
        }
        Ok(())
    }

    fn pose(&mut self, s: &JointState) -> anyhow::Result<()> {
        self.rec.reset_time();
        self.rec.set_duration_secs("sim_time", s.sim_time);
        for arm in Arm::BOTH {
            let chain = self.robot.arm(arm);
            let pose = chain.pose(&arm_q(&s.q, arm));
            for (k, frame) in pose.joints.iter().enumerate() {
                let p = frame.translation;
                let q = UnitQuaternion::from_matrix(&frame.rotation);
                let transform = rerun::Transform3D::from_translation_rotation(
                    [p.x as f32, p.y as f32, p.z as f32],
                    rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
                );
                self.rec
                    .log(format!("world/{}/link{}", arm.name(), k + 1), &transform)
                    .map_err(err)?;
            }
            let tcp = pose.tcp.translation;
            let point = [tcp.x as f32, tcp.y as f32, tcp.z as f32];
            let trail = &mut self.trail[arm.index()];
            if trail.len() >= TRAIL {
                trail.remove(0);
            }
            trail.push(point);
            let name = arm.name();
            self.rec
                .log(
                    format!("world/{name}/tcp"),
                    &rerun::Points3D::new([point]).with_radii([0.012]),
                )
                .map_err(err)?;
            self.rec
                .log(
                    format!("world/{name}/tcp/path"),
                    &rerun::LineStrips3D::new([trail.clone()]).with_radii([0.003]),
                )
                .map_err(err)?;
        }
        Ok(())
    }

    /// One residual of the shadow twin, queued like the track record.
    pub fn residual(&mut self, r: &ShadowResidual) -> anyhow::Result<()> {
        self.show(Panels::SHADOW)?;
        for j in 0..JOINTS {
            let s = &mut self.shadow[j];
            s[0].push(r.sim_time, r.external_torque[j]);
            s[1].push(r.sim_time, r.q[j]);
        }
        Ok(())
    }

    /// A shadow alarm: a text-log entry and a marker on the alarmed link.
    pub fn alarm(&mut self, a: &ShadowAlarm) -> anyhow::Result<()> {
        self.show(Panels::SHADOW)?;
        self.rec.reset_time();
        self.rec.set_duration_secs("sim_time", a.sim_time);
        let text = format!(
            "{}{} on {}: {:.4} (threshold {:.4}) at step {}",
            a.class.name(),
            if a.refined { " (refined)" } else { "" },
            joint_name(a.joint),
            a.value,
            a.threshold,
            a.step
        );
        self.rec
            .log(
                "shadow/alarms",
                &rerun::TextLog::new(text).with_level(rerun::TextLogLevel::WARN),
            )
            .map_err(err)?;
        let arm = Arm::of_joint(a.joint);
        let link = a.joint - arm.offset() + 1;
        self.rec
            .log(
                format!("world/{}/link{link}/alarm", arm.name()),
                &rerun::Points3D::new([[0.0f32; 3]])
                    .with_radii([0.05])
                    .with_colors([ALARM_COLOR]),
            )
            .map_err(err)
    }

    /// A new run starts without the previous run's alarm markers.
    fn clear_alarm_markers(&mut self) -> anyhow::Result<()> {
        self.rec.reset_time();
        if let Some(t) = self.last_time {
            self.rec.set_duration_secs("sim_time", t);
        }
        for arm in Arm::BOTH {
            for k in 1..=ARM_JOINTS {
                self.rec
                    .log(
                        format!("world/{}/link{k}/alarm", arm.name()),
                        &rerun::Clear::flat(),
                    )
                    .map_err(err)?;
            }
        }
        Ok(())
    }

    fn flush_shadow(&mut self) -> anyhow::Result<()> {
        for j in 0..JOINTS {
            for (k, r) in SHADOW_RESIDUALS.iter().enumerate() {
                let series = &mut self.shadow[j][k];
                if series.times.is_empty() {
                    continue;
                }
                let times = std::mem::take(&mut series.times);
                let values = std::mem::take(&mut series.values);
                self.rec
                    .send_columns(
                        format!("shadow/{}/{r}", joint_name(j)),
                        [TimeColumn::new_duration_secs("sim_time", times)],
                        rerun::Scalars::new(values)
                            .columns_of_unit_batches()
                            .map_err(err)?,
                    )
                    .map_err(err)?;
            }
        }
        Ok(())
    }

    /// Sends the pending time-series columns, and the limits as two-point constant series.
    pub fn flush_series(&mut self) -> anyhow::Result<()> {
        self.flush_shadow()?;
        let limits = (self.robot.current_limits(), self.robot.velocity_limits());
        for j in 0..JOINTS {
            let name = joint_name(j);
            for (qi, q) in QUANTITIES.iter().enumerate() {
                for (kind, series) in [
                    ("actual", &mut self.actual[j][qi]),
                    ("desired", &mut self.desired[j][qi]),
                ] {
                    if series.times.is_empty() {
                        continue;
                    }
                    let times = std::mem::take(&mut series.times);
                    let values = std::mem::take(&mut series.values);
                    let (first, last) = (times[0], times[times.len() - 1]);
                    self.rec
                        .send_columns(
                            format!("track/{name}/{q}/{kind}"),
                            [TimeColumn::new_duration_secs("sim_time", times)],
                            rerun::Scalars::new(values)
                                .columns_of_unit_batches()
                                .map_err(err)?,
                        )
                        .map_err(err)?;
                    let limit = match (*q, kind) {
                        ("current", "actual") => Some(limits.0[j]),
                        ("velocity", "actual") => Some(limits.1[j]),
                        _ => None,
                    };
                    if let Some(l) = limit {
                        for (sign, label) in [(1.0, "limit_max"), (-1.0, "limit_min")] {
                            self.rec
                                .send_columns(
                                    format!("track/{name}/{q}/{label}"),
                                    [TimeColumn::new_duration_secs("sim_time", [first, last])],
                                    rerun::Scalars::new([sign * l, sign * l])
                                        .columns_of_unit_batches()
                                        .map_err(err)?,
                                )
                                .map_err(err)?;
                        }
                    }
                }
            }
        }
        self.pending = 0;
        self.flush_run()
    }

    /// The plan being executed: its Cartesian path and payload.
    pub fn plan(&mut self, plan: &Plan) -> anyhow::Result<()> {
        self.clear_alarm_markers()?;
        self.rec.reset_time();
        if let Some(path) = &plan.tcp_path {
            for arm in Arm::BOTH {
                let points: Vec<[f32; 3]> = path
                    .iter()
                    .map(|p| p[arm.index()].map(|x| x as f32))
                    .collect();
                let name = arm.name();
                self.rec
                    .log_static(
                        format!("world/{name}/plan"),
                        &rerun::LineStrips3D::new([points.clone()])
                            .with_radii([0.002])
                            .with_colors([0x8A8A8AFF]),
                    )
                    .map_err(err)?;
                self.rec
                    .log_static(
                        format!("world/{name}/plan/via"),
                        &rerun::Points3D::new(points).with_radii([0.008]),
                    )
                    .map_err(err)?;
            }
        }
        for arm in Arm::BOTH {
            let m = plan.payload[arm.index()] as f32;
            let end = self.robot.arm(arm).tcp.translation;
            let payload = rerun::Points3D::new([[end.x as f32, end.y as f32, end.z as f32]])
                .with_radii([0.02 + 0.02 * m.min(5.0)]);
            // In link 4's frame, so it follows the arm.
            self.rec
                .log_static(format!("world/{}/link4/payload", arm.name()), &payload)
                .map_err(err)?;
        }
        Ok(())
    }

    /// A run record on the `run_id` timeline (the `run` timeline counts optimiser
    /// iterations; run ids are the optimiser's or the launcher's and need not be small).
    pub fn record(&mut self, r: &RunRecord) -> anyhow::Result<()> {
        let id = i64::try_from(r.run_id).unwrap_or(i64::MAX);
        self.scalars(
            ("run_id", id),
            [
                ("runs/p_tot", r.planned_p_tot),
                ("runs/current_ratio", r.worst_current_ratio),
                ("runs/velocity_ratio", r.worst_velocity_ratio),
            ],
        )
    }

    /// An optimiser status on the `run` timeline (sequence = iteration). When the optimiser
    /// stops, the layout switches to its first and best run side by side.
    pub fn optimizer(&mut self, s: &OptimizerStatus) -> anyhow::Result<()> {
        self.show(Panels::OPTIMISER)?;
        let o = &mut self.optimisation;
        if s.iteration == 1 || o.first.is_none() {
            o.first = Some((s.run_id, s.p_tot));
        }
        if s.accepted && o.best.is_none_or(|(_, p)| s.p_tot < p) {
            o.best = Some((s.run_id, s.p_tot));
        }
        if s.converged {
            self.show_first_and_best()?;
        }
        self.scalars(
            ("run", i64::from(s.iteration)),
            [
                ("optimizer/p_tot", s.p_tot),
                ("optimizer/current_ratio", s.current_ratio),
                ("optimizer/velocity_ratio", s.velocity_ratio),
            ],
        )
    }

    /// Scalars at `sequence` of their timeline, and on `sim_time` at the newest state.
    fn scalars(
        &mut self,
        (timeline, sequence): (&'static str, i64),
        values: [(&str, f64); 3],
    ) -> anyhow::Result<()> {
        self.rec.reset_time();
        self.rec.set_time_sequence(timeline, sequence);
        if let Some(t) = self.last_time {
            self.rec.set_duration_secs("sim_time", t);
        }
        for (name, value) in values {
            self.rec
                .log(name, &rerun::Scalars::new([value]))
                .map_err(err)?;
        }
        Ok(())
    }

    /// Sends the comparison layout for the optimisation's first and best run, unless it was
    /// sent for them already.
    fn show_first_and_best(&mut self) -> anyhow::Result<()> {
        let o = &mut self.optimisation;
        let (Some(first), Some(best)) = (o.first, o.best) else {
            return Ok(());
        };
        if o.shown == Some((first.0, best.0)) {
            return Ok(());
        }
        o.shown = Some((first.0, best.0));
        comparison_blueprint(&self.rec, first, best, self.layout)
    }

    /// Adds `panels` to the live tab and sends the layout again, unless it shows them
    /// already (rerun replaces the layout: at most once per optional component).
    fn show(&mut self, panels: Panels) -> anyhow::Result<()> {
        let wanted = self.layout.panels.and(panels);
        if wanted == self.layout.panels {
            return Ok(());
        }
        self.layout.panels = wanted;
        let o = &self.optimisation;
        match (o.shown, o.first, o.best) {
            (Some(_), Some(first), Some(best)) => {
                comparison_blueprint(&self.rec, first, best, self.layout)
            }
            _ => blueprint(&self.rec, self.layout),
        }
    }

    /// Sends what is pending and flushes the sinks.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.flush_series()?;
        self.show_first_and_best()?;
        self.rec.flush_blocking().map_err(err)?;
        Ok(())
    }
}

/// Logs each link of both arms as a static capsule in the link's own frame, from its joint
/// to the next joint (or the TCP), in the arm's colour.
fn log_link_capsules(rec: &RecordingStream, robot: &Robot) -> anyhow::Result<()> {
    for arm in Arm::BOTH {
        let chain = robot.arm(arm);
        for k in 0..ARM_JOINTS {
            // The link runs from its joint to the next joint (or the TCP).
            let end = if k + 1 < ARM_JOINTS {
                chain.links[k + 1].origin.translation
            } else {
                chain.tcp.translation
            };
            let capsule = rerun::Capsules3D::from_endpoints_and_radii(
                [[0.0f32; 3]],
                [[end.x as f32, end.y as f32, end.z as f32]],
                [0.04 - 0.006 * k as f32],
            )
            .with_colors([if arm == Arm::Left {
                LEFT_ARM_COLOR
            } else {
                RIGHT_ARM_COLOR
            }]);
            rec.log_static(format!("world/{}/link{}", arm.name(), k + 1), &capsule)
                .map_err(err)?;
        }
    }
    Ok(())
}

/// Logs the static line styles of the track record: per joint and quantity, the actual and
/// desired series in the joint's hue and the limits (live and run-relative) in red.
fn log_track_styles(rec: &RecordingStream) -> anyhow::Result<()> {
    for j in 0..JOINTS {
        let name = joint_name(j);
        // One hue per joint (no red: red is the limits); the setpoint is the same hue,
        // half transparent.
        let hue = JOINT_COLOURS[j];
        for q in QUANTITIES {
            for (series, colour, label) in [
                ("actual", hue, name.clone()),
                (
                    "desired",
                    hue & 0xFFFF_FF00 | 0x70,
                    format!("{name} desired"),
                ),
                ("limit_max", 0xD64545FF, format!("{name} limit")),
                ("limit_min", 0xD64545FF, format!("{name} limit")),
                ("run/limit_max", 0xD64545FF, format!("{name} limit")),
                ("run/limit_min", 0xD64545FF, format!("{name} limit")),
            ] {
                let style = rerun::SeriesLines::new()
                    .with_colors([colour])
                    .with_names([label]);
                rec.log_static(format!("track/{name}/{q}/{series}"), &style)
                    .map_err(err)?;
            }
        }
    }
    Ok(())
}

/// Logs the static line styles of the shadow twin's residuals, in each joint's hue.
fn log_shadow_styles(rec: &RecordingStream) -> anyhow::Result<()> {
    for j in 0..JOINTS {
        for r in SHADOW_RESIDUALS {
            let style = rerun::SeriesLines::new()
                .with_colors([JOINT_COLOURS[j]])
                .with_names([joint_name(j)]);
            rec.log_static(format!("shadow/{}/{r}", joint_name(j)), &style)
                .map_err(err)?;
        }
    }
    Ok(())
}

/// The entity filter of the plot of quantity `q` for all joints. Rerun's filters take `**`
/// only as a whole last component (no `track/*/…`), hence one rule per joint.
fn plot_contents(q: &str) -> Vec<String> {
    (0..JOINTS)
        .flat_map(|j| {
            let name = joint_name(j);
            // The run-relative series belong to the run plots.
            [
                format!("+ track/{name}/{q}/**"),
                format!("- track/{name}/{q}/run/**"),
            ]
        })
        .collect()
}

/// The entity filter of the plot of quantity `q` of run `run` (an id, or `**` for every
/// run), with the run-relative limits.
fn run_plot_contents(q: &str, run: &str) -> Vec<String> {
    (0..JOINTS)
        .flat_map(|j| {
            let name = joint_name(j);
            let mut rules = vec![format!("+ track/{name}/{q}/run/{run}")];
            if run != "**" {
                rules.push(format!("+ track/{name}/{q}/run/limit_max"));
                rules.push(format!("+ track/{name}/{q}/run/limit_min"));
            }
            rules
        })
        .collect()
}

/// One column of run-relative plots (position, velocity, torque, current) of `run`.
fn run_column(title: String, run: &str) -> rerun::blueprint::ContainerLike {
    use rerun::blueprint::{TimeSeriesView, Vertical};
    let plots = QUANTITIES.map(|q| {
        TimeSeriesView::new(format!("{q}, {title}"))
            .with_origin("track")
            .with_contents(run_plot_contents(q, run))
            .into()
    });
    Vertical::new(plots).with_name(title).into()
}

/// The live tab: the arms in 3D, the largest panel, beside the track records of position,
/// velocity, torque and current; below the 3D view, once their components have sent data, the
/// optimiser's progress and the shadow twin's residuals and alarms (all on `sim_time`).
/// Also returns the 3D view's blueprint path, for its eye.
fn live_layout(panels: Panels) -> (rerun::blueprint::ContainerLike, String) {
    use rerun::blueprint::{ContainerLike, Horizontal, Spatial3DView, TimeSeriesView, Vertical};
    let plots = QUANTITIES.map(|q| {
        TimeSeriesView::new(q)
            .with_origin("track")
            .with_contents(plot_contents(q))
            .into()
    });
    let arms: ContainerLike = Spatial3DView::new("dual arm").with_origin("world").into();
    let arms_path = match &arms {
        ContainerLike::View(view) => view.blueprint_path().to_string(),
        _ => String::new(),
    };
    let optional = optional_panels(panels);
    let left = if optional.is_empty() {
        arms
    } else {
        Vertical::new([arms, Horizontal::new(optional).into()])
            .with_row_shares([3.0, 1.0])
            .into()
    };
    let live = Horizontal::new([left, Vertical::new(plots).into()])
        .with_column_shares([3.0, 2.0])
        .with_name("live")
        .into();
    (live, arms_path)
}

/// The panels of the optional components in `panels`: the optimiser's p_tot and ratios, the
/// shadow's external torque and position residuals and its alarm log.
fn optional_panels(panels: Panels) -> Vec<rerun::blueprint::ContainerLike> {
    use rerun::blueprint::{TextLogView, TimeSeriesView};
    let mut views = Vec::new();
    if panels.optimiser {
        views.push(
            TimeSeriesView::new("optimiser")
                .with_origin("optimizer")
                .into(),
        );
    }
    if panels.shadow {
        for r in SHADOW_RESIDUALS {
            let contents: Vec<String> = (0..JOINTS)
                .map(|j| format!("+ shadow/{}/{r}", joint_name(j)))
                .collect();
            views.push(
                TimeSeriesView::new(format!("shadow {r}"))
                    .with_origin("shadow")
                    .with_contents(contents)
                    .into(),
            );
        }
        views.push(
            TextLogView::new("shadow alarms")
                .with_origin("shadow/alarms")
                .into(),
        );
    }
    views
}

/// Sends `blueprint` as the recording's layout, the blueprint and selection panels and the
/// time panel collapsed (an operator watches the cell; the panels open from the top bar), and
/// the 3D view at `arms` looking with `eye`. Rerun's Rust blueprint API (0.36) sets no view's
/// eye, so the blueprint is made in memory first and the eye is logged into its store where
/// the viewer reads a view's properties (`{view}/EyeControls3D`).
fn send(
    rec: &RecordingStream,
    blueprint: rerun::blueprint::Blueprint,
    (arms, eye): (String, Eye),
) -> anyhow::Result<()> {
    use rerun::blueprint::components::PanelState;
    use rerun::blueprint::{BlueprintActivation, BlueprintPanel, SelectionPanel};
    use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
    use rerun::log::LogMsg;
    let blueprint = blueprint
        .with_blueprint_panel(BlueprintPanel::from_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed));
    let app = rec.store_info().map(|i| i.application_id().clone());
    let app = app.ok_or_else(|| anyhow::anyhow!("rerun: the recording has no store info"))?;
    let (made, msgs) = rerun::RecordingStreamBuilder::new(app.clone())
        .memory()
        .map_err(err)?;
    let activation = BlueprintActivation {
        make_active: true,
        make_default: true,
    };
    blueprint.send(&made, activation).map_err(err)?;
    let msgs = msgs.take();
    let Some(cmd) = msgs.iter().find_map(|m| match m {
        LogMsg::BlueprintActivationCommand(c) => Some(c.clone()),
        _ => None,
    }) else {
        anyhow::bail!("rerun: the blueprint was not made");
    };
    let (eye_rec, eye_msgs) = rerun::RecordingStreamBuilder::new(app)
        .recording_id(cmd.blueprint_id.recording_id().clone())
        .blueprint()
        .memory()
        .map_err(err)?;
    eye_rec.set_time_sequence("blueprint", 0);
    let controls = EyeControls3D::new()
        .with_position(eye.position)
        .with_look_target(eye.look_target);
    eye_rec
        .log(format!("{arms}/EyeControls3D"), &controls)
        .map_err(err)?;
    let store = cmd.blueprint_id.clone();
    let parts = msgs
        .into_iter()
        .filter(|m| m.store_id() == &store && !matches!(m, LogMsg::BlueprintActivationCommand(_)))
        .chain(
            eye_msgs
                .take()
                .into_iter()
                .filter(|m| matches!(m, LogMsg::ArrowMsg(..))),
        )
        .collect();
    rec.send_blueprint(parts, cmd);
    Ok(())
}

/// The layout the recording opens with: the live tab with `panels`, and a tab with every
/// run overlaid on `run_time`.
fn blueprint(rec: &RecordingStream, layout: Layout) -> anyhow::Result<()> {
    use rerun::blueprint::components::PanelState;
    use rerun::blueprint::{Blueprint, Tabs, TimePanel};
    let runs = run_column("every run".into(), "**");
    let time = TimePanel::new().with_state(PanelState::Collapsed);
    let (live, arms) = live_layout(layout.panels);
    let tabs = Tabs::new([live, runs]);
    send(
        rec,
        Blueprint::new(tabs).with_time_panel(time),
        (arms, layout.eye),
    )
}

/// The layout after an optimisation: its first and best run side by side on `run_time`
/// (time since each run's start), then the live view and every run overlaid.
fn comparison_blueprint(
    rec: &RecordingStream,
    (first, first_p): (u64, f64),
    (best, best_p): (u64, f64),
    layout: Layout,
) -> anyhow::Result<()> {
    use rerun::blueprint::components::PanelState;
    use rerun::blueprint::{Blueprint, Horizontal, Tabs, TimePanel};
    let side_by_side = Horizontal::new([
        run_column(
            format!("first: run {first}, p_tot {first_p:.3} s"),
            &first.to_string(),
        ),
        run_column(
            format!("best: run {best}, p_tot {best_p:.3} s"),
            &best.to_string(),
        ),
    ])
    .with_name("first vs best");
    let (live, arms) = live_layout(layout.panels);
    let tabs = Tabs::new([
        side_by_side.into(),
        live,
        run_column("every run".into(), "**"),
    ]);
    let time = TimePanel::new()
        .with_timeline("run_time")
        .with_state(PanelState::Collapsed);
    send(
        rec,
        Blueprint::new(tabs).with_time_panel(time),
        (arms, layout.eye),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_core::Message;
    use re_log_types::{EntityPath, EntityPathFilter, EntityPathSubs};
    use rerun::ComponentIdentifier;
    use rerun::blueprint::components::{ColumnShare, ContainerKind, IncludedContent, RowShare};
    use rerun::log::LogMsg;

    /// A container or view of a blueprint, as rerun received it.
    #[derive(Default)]
    struct Node {
        name: Option<String>,
        kind: Option<ContainerKind>,
        contents: Vec<String>,
        shares: Vec<f32>,
    }

    /// The containers and views (by blueprint path) of the blueprint last activated in `msgs`.
    fn last_blueprint(msgs: &[LogMsg]) -> std::collections::HashMap<String, Node> {
        let active = msgs
            .iter()
            .rev()
            .find_map(|m| match m {
                LogMsg::BlueprintActivationCommand(c) if c.make_active => Some(&c.blueprint_id),
                _ => None,
            })
            .expect("an activated blueprint");
        msgs.iter()
            .filter_map(|msg| match msg {
                LogMsg::ArrowMsg(store, arrow) if store == active => {
                    let chunk = re_chunk::Chunk::from_arrow_msg(arrow).unwrap();
                    let path = chunk.entity_path().to_string();
                    let path = path.trim_start_matches('/').to_string();
                    node(&chunk, &path).map(|n| (path, n))
                }
                _ => None,
            })
            .collect()
    }

    /// The container or view a blueprint's chunk at `path` logs (its last row), if any.
    fn node(chunk: &re_chunk::Chunk, path: &str) -> Option<Node> {
        let field = ComponentIdentifier::from_static_str;
        let row = chunk.num_rows().checked_sub(1)?;
        let container = path.starts_with("container/");
        let name = if container {
            "ContainerBlueprint:display_name"
        } else if path.starts_with("view/") && path.matches('/').count() == 1 {
            "ViewBlueprint:display_name"
        } else {
            return None;
        };
        let mut node = Node {
            name: chunk
                .component_mono::<rerun::components::Name>(field(name), row)
                .and_then(Result::ok)
                .map(|n| n.as_str().to_string()),
            ..Node::default()
        };
        if !container {
            return Some(node);
        }
        let kind = field("ContainerBlueprint:container_kind");
        node.kind = chunk.component_mono::<ContainerKind>(kind, row)?.ok();
        let contents = field("ContainerBlueprint:contents");
        if let Some(Ok(c)) = chunk.component_batch::<IncludedContent>(contents, row) {
            node.contents = c
                .iter()
                .map(|c| c.0.as_str().trim_start_matches('/').to_string())
                .collect();
        }
        let shares = if node.kind == Some(ContainerKind::Horizontal) {
            let col = field("ContainerBlueprint:col_shares");
            chunk
                .component_batch::<ColumnShare>(col, row)
                .and_then(Result::ok)
                .map(|s| s.iter().map(|s| s.0.0).collect())
        } else {
            let row_shares = field("ContainerBlueprint:row_shares");
            chunk
                .component_batch::<RowShare>(row_shares, row)
                .and_then(Result::ok)
                .map(|s| s.iter().map(|s| s.0.0).collect())
        };
        node.shares = shares.unwrap_or_default();
        Some(node)
    }

    /// The eye (position, look target) the last activated blueprint gives the 3D view.
    fn arms_eye(msgs: &[LogMsg]) -> Option<([f32; 3], [f32; 3])> {
        let nodes = last_blueprint(msgs);
        let (view, _) = nodes
            .iter()
            .find(|(_, n)| n.kind.is_none() && n.name.as_deref() == Some("dual arm"))?;
        let path = format!("{view}/EyeControls3D");
        let field = ComponentIdentifier::from_static_str;
        msgs.iter().rev().find_map(|m| {
            let LogMsg::ArrowMsg(_, arrow) = m else {
                return None;
            };
            let chunk = re_chunk::Chunk::from_arrow_msg(arrow).ok()?;
            if chunk.entity_path().to_string().trim_start_matches('/') != path {
                return None;
            }
            let at = |f| {
                chunk
                    .component_mono::<rerun::components::Position3D>(field(f), 0)?
                    .ok()
                    .map(|p| [p.x(), p.y(), p.z()])
            };
            Some((
                at("EyeControls3D:position")?,
                at("EyeControls3D:look_target")?,
            ))
        })
    }

    /// The views of the tab `tab` of the last activated blueprint, with the share of the
    /// tab's area each takes (by the containers' shares; equal shares where none are given).
    fn tab_views(msgs: &[LogMsg], tab: &str) -> Vec<(String, f64)> {
        let nodes = last_blueprint(msgs);
        let (path, _) = nodes
            .iter()
            .find(|(_, n)| n.kind.is_some() && n.name.as_deref() == Some(tab))
            .unwrap_or_else(|| panic!("no tab {tab:?}"));
        let mut views = Vec::new();
        let mut stack = vec![(path.clone(), 1.0)];
        while let Some((path, area)) = stack.pop() {
            let node = &nodes[&path];
            if node.kind.is_none() {
                views.push((node.name.clone().unwrap_or_default(), area));
                continue;
            }
            let n = node.contents.len();
            let shares: Vec<f64> = if node.shares.len() == n {
                node.shares.iter().map(|&s| f64::from(s)).collect()
            } else {
                vec![1.0; n]
            };
            let total: f64 = shares.iter().sum();
            for (child, share) in node.contents.iter().zip(shares) {
                stack.push((child.clone(), area * share / total));
            }
        }
        views
    }

    /// The live tab shows the 3D view of both arms as its largest panel, and the shadow's and
    /// the optimiser's panels only from their first data on, the layout sent once for each.
    #[test]
    fn the_live_tab_gives_the_arms_the_most_room_and_adds_panels_with_their_data() {
        let (rec, storage) = rerun::RecordingStreamBuilder::new("octotwin")
            .memory()
            .unwrap();
        let mut bridge = Bridge::new(rec, &Robot::reference(), 1e-3).unwrap();
        let eye = Eye::over_the_shoulders(&Robot::reference());
        let live = |bridge: &Bridge| {
            bridge.rec.flush_blocking().unwrap();
            let msgs = storage.take();
            // Every layout keeps the 3D view's fixed eye.
            let sent = arms_eye(&msgs).expect("the 3D view's eye");
            assert_eq!(sent, (eye.position, eye.look_target));
            tab_views(&msgs, "live")
        };
        let residual = ShadowResidual {
            schema: ShadowResidual::VERSION,
            step: 1,
            sim_time: 1e-3,
            q: [0.0; JOINTS],
            qd: [0.0; JOINTS],
            current: [0.0; JOINTS],
            external_torque: [0.0; JOINTS],
        };
        let status = OptimizerStatus {
            schema: OptimizerStatus::VERSION,
            iteration: 1,
            method: "paper".into(),
            run_id: 3,
            p_tot: 13.8,
            best_p_tot: None,
            step: 0.5,
            current_ratio: 0.5,
            velocity_ratio: 0.5,
            max_error: 1e-3,
            bound: None,
            accepted: true,
            converged: false,
        };
        let tracks = ["position", "velocity", "torque", "current"];
        let shadow = ["shadow external_torque", "shadow position", "shadow alarms"];
        let mut expected: Vec<&str> = [&["dual arm"][..], &tracks].concat();
        let mut layouts = vec![(live(&bridge), expected.clone())];
        bridge.residual(&residual).unwrap();
        expected.extend(shadow);
        layouts.push((live(&bridge), expected.clone()));
        bridge.optimizer(&status).unwrap();
        expected.push("optimiser");
        layouts.push((live(&bridge), expected.clone()));
        // Further data changes nothing: no blueprint is sent again.
        bridge.residual(&residual).unwrap();
        bridge.optimizer(&status).unwrap();
        bridge.rec.flush_blocking().unwrap();
        assert!(
            !storage
                .take()
                .iter()
                .any(|m| matches!(m, LogMsg::BlueprintActivationCommand(_)))
        );
        for (views, expected) in layouts {
            let mut names: Vec<&str> = views.iter().map(|(n, _)| n.as_str()).collect();
            names.sort_unstable();
            let mut want = expected.clone();
            want.sort_unstable();
            assert_eq!(names, want);
            let arms = views.iter().find(|(n, _)| n == "dual arm").unwrap().1;
            println!(
                "live tab of {} views: the arms take {arms:.2} of it",
                views.len()
            );
            for (name, area) in &views {
                assert!(
                    name == "dual arm" || *area < arms,
                    "{name} takes {area:.2}, the arms {arms:.2}"
                );
            }
        }
    }

    /// A run's plot shows that run's series of its quantity for every joint and the limits,
    /// not another run's; the overlay shows every run.
    #[test]
    fn a_run_plot_matches_its_run_only() {
        let filter = |rules: Vec<String>| {
            EntityPathFilter::from_query_expressions(rules.iter().map(|r| r.as_str()))
                .resolve_forgiving(&EntityPathSubs::new_with_origin(&EntityPath::from("track")))
        };
        let one = filter(run_plot_contents("velocity", "17"));
        let all = filter(run_plot_contents("velocity", "**"));
        for j in 0..JOINTS {
            let at = |s: &str| EntityPath::from(format!("track/{}/{s}", joint_name(j)));
            assert!(one.matches(&at("velocity/run/17")));
            assert!(one.matches(&at("velocity/run/limit_max")));
            assert!(!one.matches(&at("velocity/run/18")));
            assert!(!one.matches(&at("current/run/17")));
            assert!(!one.matches(&at("velocity/actual")));
            assert!(all.matches(&at("velocity/run/17")) && all.matches(&at("velocity/run/18")));
            assert!(!all.matches(&at("position/run/17")));
        }
    }

    /// Each plot shows, by rerun's own filter semantics, its quantity of every joint and
    /// nothing else.
    #[test]
    fn each_plot_matches_its_quantity_of_every_joint() {
        for q in QUANTITIES {
            let rules = plot_contents(q);
            let filter = EntityPathFilter::from_query_expressions(rules.iter().map(|r| r.as_str()))
                .resolve_forgiving(&EntityPathSubs::new_with_origin(&EntityPath::from("track")));
            for j in 0..JOINTS {
                for other in QUANTITIES {
                    for series in ["actual", "desired", "limit_max", "run/17", "run/limit_max"] {
                        let path =
                            EntityPath::from(format!("track/{}/{other}/{series}", joint_name(j)));
                        let live = other == q && !series.starts_with("run/");
                        assert_eq!(filter.matches(&path), live, "{q} plot, {path}");
                    }
                }
            }
        }
    }
}

//! What the bridge logs to rerun, and where (DESIGN.md §9).
//!
//! - `world/{left,right}/link{1..4}`: a capsule per link in the link's own frame (static)
//!   and the link's pose as a `Transform3D` on `sim_time`, by forward kinematics of the
//!   measured joint angles; `world/{arm}/tcp` the TCP point, `world/{arm}/tcp/path` its
//!   trail during the current run, `world/{arm}/plan` the commanded Cartesian path and its
//!   via points, `world/{arm}/payload` the payload at the TCP.
//! - `track/{joint}/{position,velocity,torque,current}/{actual,desired,limit_max,limit_min}`:
//!   the track record (the paper's Figs 6–8), sent in columns of [`BATCH`] periods.
//! - `optimizer/{p_tot,current_ratio,velocity_ratio}` on the `run` timeline (iteration) and
//!   `runs/{p_tot,…}` on the `run_id` timeline; both also on `sim_time`, at the end of the
//!   run they report, so the layout's plots all work on the timeline the viewer opens with.

use nalgebra::UnitQuaternion;
use octotwin::kinematics::arm_q;
use octotwin::msg::{JointState, OptimizerStatus, Plan, RunRecord, Setpoint};
use octotwin::{ARM_JOINTS, Arm, JOINTS, Robot};
use rerun::{RecordingStream, TimeColumn};

/// Control periods per columnar send of the time series.
pub const BATCH: usize = 250;
/// 3D poses are logged every this many control periods (50 Hz at 1 kHz).
pub const POSE_EVERY: u64 = 20;
/// Longest TCP trail kept, in logged poses.
const TRAIL: usize = 2000;

/// Entity name of joint `j` (0..7): `left_1` … `right_4`.
pub fn joint_name(j: usize) -> String {
    let arm = if j < ARM_JOINTS { "left" } else { "right" };
    format!("{arm}_{}", j % ARM_JOINTS + 1)
}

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
    pending: usize,
    trail: [Vec<[f32; 3]>; 2],
    last_run: Option<u64>,
    last_step: Option<u64>,
    /// Simulated time of the newest state.
    last_time: Option<f64>,
    /// Records and states logged.
    pub logged_states: u64,
}

/// Plot colour (RGBA) of each joint: left arm cool hues, right arm warm ones.
const JOINT_COLOURS: [u32; JOINTS] = [
    0x1F77B4FF, 0x2CA02CFF, 0x9467BDFF, 0x17BECFFF, 0xFF7F0EFF, 0x8C564BFF, 0xE377C2FF, 0xBCBD22FF,
];

const QUANTITIES: [&str; 4] = ["position", "velocity", "torque", "current"];

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("rerun: {e}")
}

impl Bridge {
    /// A bridge logging into `rec`; logs the static geometry, limits' styles and blueprint.
    pub fn new(rec: RecordingStream, robot: &Robot, period: f64) -> anyhow::Result<Bridge> {
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())
            .map_err(err)?;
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
                    0x4C9BE8FF
                } else {
                    0xE8804CFF
                }]);
                rec.log_static(format!("world/{}/link{}", arm.name(), k + 1), &capsule)
                    .map_err(err)?;
            }
        }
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
                ] {
                    let style = rerun::SeriesLines::new()
                        .with_colors([colour])
                        .with_names([label]);
                    rec.log_static(format!("track/{name}/{q}/{series}"), &style)
                        .map_err(err)?;
                }
            }
        }
        blueprint(&rec)?;
        Ok(Bridge {
            rec,
            robot: robot.clone(),
            period,
            actual: (0..JOINTS).map(|_| Default::default()).collect(),
            desired: (0..JOINTS).map(|_| Default::default()).collect(),
            pending: 0,
            trail: [Vec::new(), Vec::new()],
            last_run: None,
            last_step: None,
            last_time: None,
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
        if self.pending >= BATCH {
            self.flush_series()?;
        }
        if s.step.is_multiple_of(POSE_EVERY) {
            self.pose(s)?;
        }
        Ok(())
    }

    /// One setpoint: the desired series.
    pub fn setpoint(&mut self, sp: &Setpoint) {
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

    /// Sends the pending time-series columns, and the limits as two-point constant series.
    pub fn flush_series(&mut self) -> anyhow::Result<()> {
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
        Ok(())
    }

    /// The plan being executed: its Cartesian path and payload.
    pub fn plan(&mut self, plan: &Plan) -> anyhow::Result<()> {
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

    /// An optimiser status on the `run` timeline (sequence = iteration).
    pub fn optimizer(&mut self, s: &OptimizerStatus) -> anyhow::Result<()> {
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

    /// Sends what is pending and flushes the sinks.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.flush_series()?;
        self.rec.flush_blocking().map_err(err)?;
        Ok(())
    }
}

/// The entity filter of the plot of quantity `q` for all joints. Rerun's filters take `**`
/// only as a whole last component (no `track/*/…`), hence one rule per joint.
fn plot_contents(q: &str) -> Vec<String> {
    (0..JOINTS)
        .map(|j| format!("+ track/{}/{q}/**", joint_name(j)))
        .collect()
}

/// The layout the recording opens with: the arms in 3D on the left, the track records of
/// position, velocity, torque and current on the right, the optimiser below.
fn blueprint(rec: &RecordingStream) -> anyhow::Result<()> {
    use rerun::blueprint::{
        Blueprint, BlueprintActivation, Horizontal, Spatial3DView, TimeSeriesView, Vertical,
    };
    let plots = QUANTITIES.map(|q| {
        TimeSeriesView::new(q)
            .with_origin("track")
            .with_contents(plot_contents(q))
            .into()
    });
    let left = Vertical::new([
        Spatial3DView::new("dual arm").with_origin("world").into(),
        TimeSeriesView::new("optimiser")
            .with_origin("optimizer")
            .into(),
    ]);
    let root = Horizontal::new([left.into(), Vertical::new(plots).into()]);
    Blueprint::new(root)
        .send(
            rec,
            BlueprintActivation {
                make_active: true,
                make_default: true,
            },
        )
        .map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use re_log_types::{EntityPath, EntityPathFilter, EntityPathSubs};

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
                    for series in ["actual", "desired", "limit_max"] {
                        let path =
                            EntityPath::from(format!("track/{}/{other}/{series}", joint_name(j)));
                        assert_eq!(filter.matches(&path), other == q, "{q} plot, {path}");
                    }
                }
            }
        }
    }
}

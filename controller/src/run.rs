//! One run of a plan: the per-period control step with the limit monitor, the recorded
//! samples, and the run record computed from them.

use std::path::Path;

use nalgebra::Vector3;
use octotwin::kinematics::arm_q;
use octotwin::msg::{
    JointState, LimitKind, Plan, RunOutcome, RunRecord, SegmentStats, TransitionStats, Trip,
};
use octotwin::samples::SampleRow;
use octotwin::{Arm, JOINTS, JointVec, Robot, SCHEMA_VERSION};

use crate::joint::{JointControllers, Output};
use crate::trajectory::{Sample, Trajectory};

/// (desired q̈, measured current) pairs kept per transition for α/β fits.
const FIT_SAMPLES: usize = 25;

/// Limit-monitor and settling options.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RunConfig {
    /// Control period, s.
    pub period: f64,
    /// Velocity and current trip at this factor over their limits (the paper's emergency
    /// stop). Position trips at the joint range plus `position_margin`.
    pub trip_factor: f64,
    /// Allowance beyond the position limits before a trip, rad.
    pub position_margin: f64,
    /// Tracking error that trips a following-error stop, rad.
    pub following_limit: f64,
    /// Settled: every |error| below this, rad …
    pub settle_error: f64,
    /// … and every |q̇| below this, rad/s.
    pub settle_velocity: f64,
    /// Longest wait for settling after p_tot, s.
    pub settle_timeout: f64,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            period: octotwin::CONTROL_PERIOD,
            trip_factor: 1.2,
            position_margin: 0.01,
            following_limit: 0.2,
            settle_error: 2e-3,
            settle_velocity: 0.05,
            settle_timeout: 1.0,
        }
    }
}

/// One recorded control period.
#[derive(Clone, Copy, Debug)]
pub struct Row {
    /// Time since the start of the run, s.
    pub t: f64,
    /// Desired motion.
    pub desired: Sample,
    /// Measured position, velocity, current and joint torque.
    pub q: JointVec,
    /// Measured velocity.
    pub qd: JointVec,
    /// Measured current.
    pub current: JointVec,
    /// Joint torque N·Kt·i.
    pub torque: JointVec,
    /// Controller output.
    pub output: Output,
}

/// What the run wants done after a control step.
#[allow(clippy::large_enum_variant)] // returned by value every period; boxing would allocate
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Step {
    /// Send these currents (drives enabled).
    Command(Output, Sample),
    /// The run is over; send drives-off.
    Done(RunOutcome),
}

/// A run in progress.
pub struct Run {
    /// The plan being executed.
    pub plan: Plan,
    traj: Trajectory,
    config: RunConfig,
    robot: Robot,
    /// Step number of the state at t = 0.
    pub start_step: u64,
    rows: Vec<Row>,
    trip: Option<Trip>,
    settled_at: Option<f64>,
}

impl Run {
    /// A run of a validated plan starting at state `start_step`.
    pub fn new(plan: Plan, robot: &Robot, config: RunConfig, start_step: u64) -> Run {
        let traj = Trajectory::new(&plan);
        // Reserve for a typical run; longer ones grow the vector once in a while.
        let expected = ((traj.duration() + config.settle_timeout) / config.period) as usize + 2;
        let capacity = expected.min(1 << 16);
        Run {
            plan,
            traj,
            config,
            robot: robot.clone(),
            start_step,
            rows: Vec::with_capacity(capacity),
            trip: None,
            settled_at: None,
        }
    }

    /// The trajectory being followed.
    pub fn trajectory(&self) -> &Trajectory {
        &self.traj
    }

    /// Time since the start of the state `state`.
    pub fn time_of(&self, state: &JointState) -> f64 {
        state.step.saturating_sub(self.start_step) as f64 * self.config.period
    }

    /// One control period: monitor the limits, compute the currents, record.
    pub fn step(&mut self, state: &JointState, controllers: &mut JointControllers) -> Step {
        let t = self.time_of(state);
        let desired = self.traj.sample(t);
        let output = controllers.update(
            (&desired.q, &desired.qd, &desired.qdd),
            (&state.q, &state.qd),
            self.plan.payload,
        );
        self.rows.push(Row {
            t,
            desired,
            q: state.q,
            qd: state.qd,
            current: state.current,
            torque: state.torque,
            output,
        });
        if let Some(trip) = self.monitor(t, state, &desired, &output) {
            tracing::warn!(
                run = self.plan.run_id,
                ?trip,
                "limit monitor: emergency stop"
            );
            self.trip = Some(trip);
            return Step::Done(RunOutcome::Tripped);
        }
        if t >= self.traj.duration() {
            let settled = (0..JOINTS).all(|j| {
                (desired.q[j] - state.q[j]).abs() < self.config.settle_error
                    && state.qd[j].abs() < self.config.settle_velocity
            });
            if settled || t >= self.traj.duration() + self.config.settle_timeout {
                self.settled_at = Some(t);
                return Step::Done(RunOutcome::Completed);
            }
        }
        Step::Command(output, desired)
    }

    /// The paper's emergency action: the first limit exceeded, if any.
    fn monitor(&self, t: f64, state: &JointState, desired: &Sample, out: &Output) -> Option<Trip> {
        let c = &self.config;
        let trip = |joint, kind, value: f64, level: f64| Trip {
            time: t,
            joint,
            kind,
            value,
            level,
        };
        for j in 0..JOINTS {
            let lim = &self.robot.limits[j];
            let q = state.q[j];
            // NaN trips too (`contains` and `exceeds` treat it as out of range).
            let (low, high) = (lim.lower - c.position_margin, lim.upper + c.position_margin);
            if !(low..=high).contains(&q) {
                let level = if q < lim.lower { low } else { high };
                return Some(trip(j, LimitKind::Position, q, level));
            }
            let v_level = c.trip_factor * lim.velocity;
            if exceeds(state.qd[j], v_level) {
                return Some(trip(j, LimitKind::Velocity, state.qd[j], v_level));
            }
            let i_level = c.trip_factor * self.robot.drives[j].current_limit;
            for value in [state.current[j], out.demand[j]] {
                if exceeds(value, i_level) {
                    return Some(trip(j, LimitKind::Current, value, i_level));
                }
            }
            let e = desired.q[j] - q;
            if exceeds(e, c.following_limit) {
                return Some(trip(j, LimitKind::Following, e, c.following_limit));
            }
        }
        None
    }

    /// The recorded samples.
    pub fn rows(&self) -> &[Row] {
        &self.rows
    }

    /// The record of the run as it ended.
    pub fn record(&self, outcome: RunOutcome, reason: Option<String>) -> RunRecord {
        let n = self.traj.segments();
        let rows = &self.rows;
        // Rows are in time order: a window is a slice found by binary search.
        let within = |(a, b): (f64, f64)| {
            let from = rows.partition_point(|r| r.t < a);
            let to = rows.partition_point(|r| r.t <= b);
            rows[from..to.max(from)].iter()
        };
        let transitions = (0..=n)
            .map(|i| {
                let window: Vec<&Row> = within(self.traj.transition_window(i)).collect();
                let every = window.len().div_ceil(FIT_SAMPLES).max(1);
                TransitionStats {
                    peak_current: peak(window.iter().map(|r| &r.current)),
                    peak_acceleration: peak(window.iter().map(|r| &r.desired.qdd)),
                    samples: window
                        .iter()
                        .step_by(every)
                        .map(|r| (r.desired.qdd, r.current))
                        .collect(),
                }
            })
            .collect();
        let segments = (1..=n)
            .map(|i| {
                let span = (self.traj.via_time(i - 1), self.traj.via_time(i));
                let (a, b) = self.traj.cruise_window(i);
                let cruise: Vec<&Row> = within((a, b)).collect();
                SegmentStats {
                    peak_velocity: peak(within(span).map(|r| &r.qd)),
                    cruise_current: (!cruise.is_empty()).then(|| {
                        let sum = cruise.iter().fold([0.0; JOINTS], |mut acc, r| {
                            for j in 0..JOINTS {
                                acc[j] += r.current[j];
                            }
                            acc
                        });
                        sum.map(|s| s / cruise.len() as f64)
                    }),
                    cruise_end_q: cruise.last().map(|r| r.q),
                }
            })
            .collect();
        let errors = || rows.iter().map(|r| joint_diff(&r.desired.q, &r.q));
        let max_error = errors().fold([0.0; JOINTS], |acc, e| max_abs(acc, &e));
        let mut rms_error = errors().fold([0.0; JOINTS], |mut acc, e| {
            for j in 0..JOINTS {
                acc[j] += e[j] * e[j];
            }
            acc
        });
        let count = rows.len().max(1) as f64;
        rms_error = rms_error.map(|s| (s / count).sqrt());
        let final_error = rows
            .last()
            .map(|r| joint_diff(&self.plan.via[n], &r.q))
            .unwrap_or([0.0; JOINTS]);
        let limits = self.robot.current_limits();
        let speeds = self.robot.velocity_limits();
        let mut worst_current: f64 = 0.0;
        let mut worst_velocity: f64 = 0.0;
        for r in rows {
            for j in 0..JOINTS {
                let i = r.current[j].abs().max(r.output.demand[j].abs());
                worst_current = worst_current.max(i / limits[j]);
                worst_velocity = worst_velocity.max(r.qd[j].abs() / speeds[j]);
            }
        }
        RunRecord {
            schema: SCHEMA_VERSION,
            run_id: self.plan.run_id,
            label: self.plan.label.clone(),
            outcome,
            trip: self.trip.clone(),
            reason,
            planned_p_tot: self.traj.duration(),
            achieved_p_tot: self
                .settled_at
                .unwrap_or_else(|| rows.last().map_or(0.0, |r| r.t)),
            segment_times: self.plan.segment_times.clone(),
            transition_times: self.plan.transition_times.clone(),
            transitions,
            segments,
            max_error,
            rms_error,
            final_error,
            tcp_path_error: self.tcp_path_error(),
            worst_current_ratio: worst_current,
            worst_velocity_ratio: worst_velocity,
            steps: rows.len() as u64,
            samples_file: None,
        }
    }

    /// Largest distance of each TCP from the commanded polyline through the task's points.
    fn tcp_path_error(&self) -> Option<[f64; 2]> {
        let path = self.plan.tcp_path.as_ref()?;
        let mut worst = [0.0f64; 2];
        for r in &self.rows {
            for arm in Arm::BOTH {
                let chain = self.robot.arm(arm);
                let p = chain.pose(&arm_q(&r.q, arm)).tcp.translation;
                let d = path
                    .windows(2)
                    .map(|w| {
                        let a = Vector3::from(w[0][arm.index()]);
                        let b = Vector3::from(w[1][arm.index()]);
                        point_segment_distance(&p, &a, &b)
                    })
                    .fold(f64::INFINITY, f64::min);
                worst[arm.index()] = worst[arm.index()].max(d);
            }
        }
        Some(worst)
    }

    /// Writes the samples as CSV to `path` (the shared [`SampleRow`] format).
    pub fn write_samples(&self, path: &Path) -> std::io::Result<()> {
        let rows = self.rows.iter().map(|r| SampleRow {
            t: r.t,
            segment: r.desired.segment,
            q_des: r.desired.q,
            q: r.q,
            qd_des: r.desired.qd,
            qd: r.qd,
            qdd_des: r.desired.qdd,
            current: r.current,
            current_cmd: r.output.current,
            torque: r.torque,
        });
        octotwin::samples::write_csv(path, rows)
    }
}

/// |value| above `level`, or not a number.
fn exceeds(value: f64, level: f64) -> bool {
    value.is_nan() || value.abs() > level
}

fn joint_diff(a: &JointVec, b: &JointVec) -> JointVec {
    std::array::from_fn(|j| a[j] - b[j])
}

fn max_abs(mut acc: JointVec, v: &JointVec) -> JointVec {
    for j in 0..JOINTS {
        acc[j] = acc[j].max(v[j].abs());
    }
    acc
}

fn peak<'a>(values: impl Iterator<Item = &'a JointVec>) -> JointVec {
    values.fold([0.0; JOINTS], max_abs)
}

fn point_segment_distance(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let s = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * s)).norm()
}

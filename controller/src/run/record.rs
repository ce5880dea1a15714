//! The run record: what the recorded samples of a run say about it (per-transition
//! peaks and fits, per-segment speeds, tracking errors, the time-optimal bound, TCP
//! accuracy against the commanded path), and the samples as CSV.

use std::path::Path;

use nalgebra::Vector3;
use octotwin_core::cartesian::{Corner, Outline, point_segment_distance};
use octotwin_core::kinematics::arm_q;
use octotwin_core::msg::{
    CornerError, RunOutcome, RunRecord, SegmentStats, StrokeError, TcpAccuracy, TimeBound,
    TransitionStats,
};
use octotwin_core::samples::SampleRow;
use octotwin_core::{Arm, JOINTS, JointVec, Message, tuning};

use super::{Row, Run};

/// (desired q̈, measured current) pairs kept per transition for α/β fits.
const FIT_SAMPLES: usize = 25;
/// Half-width of the central difference that gives the measured TCP speed, periods.
const SPEED_WINDOW: usize = 5;
/// Grid points of the time-optimal bound in each record (a few ms of work, well resolved:
/// halving the grid changes the bound by < 0.5 %).
const BOUND_GRID_POINTS: usize = 1000;

impl Run {
    /// Indices of the rows whose time lies in [a, b] (rows are in time order: found by
    /// binary search).
    fn range(&self, (a, b): (f64, f64)) -> std::ops::Range<usize> {
        let from = self.rows.partition_point(|r| r.t < a);
        let to = self.rows.partition_point(|r| r.t <= b);
        from..to.max(from)
    }

    /// The rows whose time lies in [a, b].
    fn within(&self, window: (f64, f64)) -> &[Row] {
        &self.rows[self.range(window)]
    }

    /// Peaks and (q̈, current) samples of every transition.
    fn transition_stats(&self) -> Vec<TransitionStats> {
        (0..=self.motion.segments())
            .map(|i| {
                let window = self.within(self.motion.transition_window(i));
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
            .collect()
    }

    /// Peak velocities, cruise currents and TCP speeds of every segment.
    fn segment_stats(&self, tcp: &[[(Vector3<f64>, f64); 2]]) -> Vec<SegmentStats> {
        (1..=self.motion.segments())
            .map(|i| {
                let span = (self.motion.via_time(i - 1), self.motion.via_time(i));
                let range = self.range(span);
                let (rows, speeds) = (&self.rows[range.clone()], &tcp[range]);
                let cruise = self.within(self.motion.cruise_window(i));
                SegmentStats {
                    peak_velocity: peak(rows.iter().map(|r| &r.qd)),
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
                    peak_tcp_speed: std::array::from_fn(|k| {
                        speeds.iter().map(|at| at[k].1).fold(0.0, f64::max)
                    }),
                }
            })
            .collect()
    }

    /// Maximum, RMS and final tracking error per joint.
    fn tracking_errors(&self) -> (JointVec, JointVec, JointVec) {
        let errors = || self.rows.iter().map(|r| joint_diff(&r.desired.q, &r.q));
        let max_error = errors().fold([0.0; JOINTS], |acc, e| max_abs(acc, &e));
        let squares = errors().fold([0.0; JOINTS], |mut acc, e| {
            for j in 0..JOINTS {
                acc[j] += e[j] * e[j];
            }
            acc
        });
        let count = self.rows.len().max(1) as f64;
        let last_via = &self.plan.via[self.motion.segments()];
        let final_error = self
            .rows
            .last()
            .map(|r| joint_diff(last_via, &r.q))
            .unwrap_or([0.0; JOINTS]);
        (max_error, squares.map(|s| (s / count).sqrt()), final_error)
    }

    /// Peak |current| per joint (measured or demanded) and the worst |current| / D_limit and
    /// |q̇| / S_limit over the run.
    fn peaks(&self) -> (JointVec, f64, f64) {
        let limits = self.robot.current_limits();
        let speeds = self.robot.velocity_limits();
        let (mut peak, mut velocity) = ([0.0f64; JOINTS], 0.0f64);
        for r in &self.rows {
            for j in 0..JOINTS {
                peak[j] = peak[j].max(r.current[j].abs().max(r.output.demand[j].abs()));
                velocity = velocity.max(r.qd[j].abs() / speeds[j]);
            }
        }
        let current = (0..JOINTS).map(|j| peak[j] / limits[j]).fold(0.0, f64::max);
        (peak, current, velocity)
    }

    /// The record of the run as it ended.
    pub fn record(&self, outcome: RunOutcome, reason: Option<String>) -> RunRecord {
        let tcp = self.tcp_motion();
        let (max_error, rms_error, final_error) = self.tracking_errors();
        let (peak_current, worst_current_ratio, worst_velocity_ratio) = self.peaks();
        RunRecord {
            schema: RunRecord::VERSION,
            run_id: self.plan.run_id,
            label: self.plan.label.clone(),
            outcome,
            trip: self.trip.clone(),
            reason,
            alarm: None,
            planned_p_tot: self.motion.duration(),
            achieved_p_tot: self
                .settled_at
                .unwrap_or_else(|| self.rows.last().map_or(0.0, |r| r.t)),
            segment_times: self.plan.segment_times.clone(),
            transition_times: self.plan.transition_times.clone(),
            transitions: self.transition_stats(),
            segments: self.segment_stats(&tcp),
            max_error,
            rms_error,
            final_error,
            tcp_path_error: self.tcp_path_error(&tcp),
            tcp_accuracy: self.tcp_accuracy(&tcp),
            bound: self.bound(),
            peak_current,
            worst_current_ratio,
            worst_velocity_ratio,
            steps: self.rows.len() as u64,
            samples_file: None,
        }
    }

    /// The time-optimal bound of the plan's geometric path for this robot description, with
    /// the optimiser's margin, and the plan's gap to it.
    fn bound(&self) -> Option<TimeBound> {
        let limits = octotwin_topp::Limits {
            margin: tuning::MARGIN,
            ..Default::default()
        };
        match octotwin_topp::plan_bound(&self.robot, &self.plan, &limits, BOUND_GRID_POINTS) {
            Ok(b) => Some(TimeBound {
                seconds: b.seconds,
                gap: self.motion.duration() / b.seconds - 1.0,
            }),
            Err(e) => {
                tracing::warn!(run = self.plan.run_id, "no time-optimal bound: {e}");
                None
            }
        }
    }

    /// Position and speed of each TCP at every recorded period, by forward kinematics of the
    /// measured joints. The speed is the central difference of the TCP position over
    /// ±[`SPEED_WINDOW`] periods: the encoders' one-period joint velocity is quantised to
    /// one count per period, several mm/s at the TCP, while over 10 ms the quantisation
    /// error is below 1 mm/s.
    fn tcp_motion(&self) -> Vec<[(Vector3<f64>, f64); 2]> {
        let positions: Vec<[Vector3<f64>; 2]> = self
            .rows
            .iter()
            .map(|r| {
                Arm::BOTH.map(|arm| self.robot.arm(arm).pose(&arm_q(&r.q, arm)).tcp.translation)
            })
            .collect();
        let last = positions.len().saturating_sub(1);
        (0..positions.len())
            .map(|k| {
                let (a, b) = (k.saturating_sub(SPEED_WINDOW), (k + SPEED_WINDOW).min(last));
                let dt = self.rows[b].t - self.rows[a].t;
                std::array::from_fn(|arm| {
                    let speed = if dt > 0.0 {
                        (positions[b][arm] - positions[a][arm]).norm() / dt
                    } else {
                        0.0
                    };
                    (positions[k][arm], speed)
                })
            })
            .collect()
    }

    /// Largest distance of each TCP from the commanded polyline through the task's points.
    fn tcp_path_error(&self, tcp: &[[(Vector3<f64>, f64); 2]]) -> Option<[f64; 2]> {
        let path = self.plan.tcp_path.as_ref()?;
        let mut worst = [0.0f64; 2];
        for at in tcp {
            for arm in Arm::BOTH {
                let k = arm.index();
                let d = path
                    .windows(2)
                    .map(|w| {
                        let (a, b) = (Vector3::from(w[0][k]), Vector3::from(w[1][k]));
                        point_segment_distance(&at[k].0, &a, &b)
                    })
                    .fold(f64::INFINITY, f64::min);
                worst[k] = worst[k].max(d);
            }
        }
        Some(worst)
    }

    /// Time window of a corner: from the start of its first transition to the end of its
    /// last.
    fn corner_window(&self, corner: &Corner) -> (f64, f64) {
        let (first, last) = corner.transitions;
        (
            self.motion.transition_window(first).0,
            self.motion.transition_window(last).1,
        )
    }

    /// Accuracy per stroke and per corner against the commanded TCP path.
    fn tcp_accuracy(&self, tcp: &[[(Vector3<f64>, f64); 2]]) -> Option<TcpAccuracy> {
        let path = self.plan.tcp_path.as_ref()?;
        let outline = Outline::of(&self.plan)?;
        if tcp.is_empty() {
            return None; // nothing was measured
        }
        let n = self.motion.segments();
        let point = |via: usize, k: usize| Vector3::from(path[via][k]);
        // Corners passed in motion are rounded: their transitions count for the corner, not
        // for the strokes on either side.
        let rounded: Vec<(f64, f64)> = outline
            .corners
            .iter()
            .filter(|c| !c.stop)
            .map(|c| self.corner_window(c))
            .collect();
        let in_corner = |t: f64| rounded.iter().any(|(a, b)| (*a..=*b).contains(&t));
        let strokes = outline
            .strokes
            .iter()
            .map(|s| {
                // Rows before the start and after the end belong to the first and last stroke.
                let first = if s.from == 0 { 0 } else { s.from + 1 };
                let last = if s.to == n { n + 1 } else { s.to };
                let mut error = [0.0f64; 2];
                for (r, at) in self.rows.iter().zip(tcp) {
                    if !(first..=last).contains(&r.desired.segment) || in_corner(r.t) {
                        continue;
                    }
                    for k in 0..2 {
                        let d =
                            point_segment_distance(&at[k].0, &point(s.from, k), &point(s.to, k));
                        error[k] = error[k].max(d);
                    }
                }
                StrokeError {
                    from: s.from,
                    to: s.to,
                    error,
                }
            })
            .collect();
        let closest = |rows: &[[(Vector3<f64>, f64); 2]], via: usize| -> [f64; 2] {
            std::array::from_fn(|k| {
                let d = rows.iter().map(|at| (at[k].0 - point(via, k)).norm());
                d.fold(f64::INFINITY, f64::min)
            })
        };
        let corners = outline
            .corners
            .iter()
            .map(|c| {
                let range = self.range(self.corner_window(c));
                // A run that ended before the corner: the closest approach of the whole run.
                let rows = if range.is_empty() { tcp } else { &tcp[range] };
                CornerError {
                    via: c.via,
                    error: closest(rows, c.via),
                }
            })
            .collect();
        let lowest =
            std::array::from_fn(|k| tcp.iter().map(|at| at[k].0.z).fold(f64::INFINITY, f64::min));
        Some(TcpAccuracy {
            strokes,
            corners,
            lowest,
        })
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
        octotwin_core::samples::write_csv(path, rows)
    }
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

//! Plan validation: the checks of a plan's content, which [`crate::Message::validate`] runs on
//! every plan decoded from the wire (they need the motion the plan describes), and the
//! checks against a robot's limits that the controller runs before it accepts a plan.

use crate::cartesian::{tcp_speed, tcp_speed_floor};
use crate::codec::all_finite;
use crate::motion::{check_timing, grid_velocities};
use crate::msg::{Constraint, MAX_PLAN_SECONDS, MAX_VIA_POINTS, PathTiming, Plan, check_payload};
use crate::robot::Robot;

impl Plan {
    /// Content checks beyond the type system.
    pub(crate) fn check(&self) -> Result<(), String> {
        let n = self.via.len();
        if !(2..=MAX_VIA_POINTS).contains(&n) {
            return Err(format!(
                "a plan needs 2 to {MAX_VIA_POINTS} via points, got {n}"
            ));
        }
        if self.segment_times.len() != n - 1 || self.transition_times.len() != n {
            return Err(format!(
                "{n} via points need {} segment times and {n} transition times, got {} and {}",
                n - 1,
                self.segment_times.len(),
                self.transition_times.len()
            ));
        }
        if !self.via.iter().all(all_finite) {
            return Err("non-finite via point".into());
        }
        let times = self.segment_times.iter().chain(&self.transition_times);
        if let Some(t) = times.clone().find(|t| !t.is_finite() || **t <= 0.0) {
            return Err(format!("times must be finite and positive, got {t}"));
        }
        for (i, tau) in self.segment_times.iter().enumerate() {
            let need = self.transition_times[i] + self.transition_times[i + 1];
            if *tau < need * (1.0 - 1e-12) {
                return Err(format!(
                    "segment {} lasts {tau} s, less than its transitions T_{} + T_{} = {need} s",
                    i + 1,
                    i,
                    i + 1
                ));
            }
        }
        if self.p_tot() > MAX_PLAN_SECONDS {
            return Err(format!(
                "plan lasts {} s, more than {MAX_PLAN_SECONDS} s",
                self.p_tot()
            ));
        }
        check_payload(&self.payload)?;
        self.check_constraints()?;
        if let Some(timing) = &self.timing {
            check_timing(self, timing, MAX_PLAN_SECONDS)?;
        }
        if let Some(path) = &self.tcp_path {
            if path.len() != n {
                return Err(format!(
                    "tcp_path has {} points for {n} via points",
                    path.len()
                ));
            }
            if !path.iter().flatten().all(all_finite) {
                return Err("non-finite tcp_path point".into());
            }
        }
        Ok(())
    }

    /// The constraint checks that need no robot: indices, values, stops that do not move,
    /// minimum times and dwells kept (with a relative slack of 1e-12 for rounding).
    fn check_constraints(&self) -> Result<(), String> {
        let n = self.segment_times.len();
        if self.constraints.len() > 3 * n {
            return Err(format!(
                "{} constraints for {n} segments (at most 3 per segment)",
                self.constraints.len()
            ));
        }
        for c in &self.constraints {
            let (i, value) = (c.segment(), c.value());
            for k in [i, c.last_segment()] {
                if !(1..=n).contains(&k) || k < i {
                    return Err(format!("{c:?} names segment {k}, the plan has 1..{n}"));
                }
            }
            let valid = match c {
                Constraint::Stop { .. } => value.is_finite() && value >= 0.0,
                _ => value.is_finite() && value > 0.0,
            };
            if !valid {
                return Err(format!("{c:?} has an invalid value"));
            }
            let slack = 1.0 - 1e-12;
            match c {
                Constraint::MinTime { seconds, .. }
                    if self.segment_times[i - 1] < seconds * slack =>
                {
                    return Err(format!(
                        "segment {i} lasts {} s, its minimum time is {seconds} s",
                        self.segment_times[i - 1]
                    ));
                }
                Constraint::SameSpeed { first, last } => {
                    let times = &self.segment_times[first - 1..*last];
                    let (lo, hi) = times
                        .iter()
                        .fold((f64::MAX, 0.0f64), |(lo, hi), t| (lo.min(*t), hi.max(*t)));
                    if hi > lo * (1.0 + 1e-9) {
                        return Err(format!(
                            "segments {first}..={last} are one stroke but last {lo} to {hi} s"
                        ));
                    }
                }
                Constraint::Stop { .. } if !self.is_stop(i) => {
                    return Err(format!("segment {i} is a stop but its via points differ"));
                }
                Constraint::Stop { dwell, .. } if self.cruise_time(i) < dwell * slack - 1e-12 => {
                    return Err(format!(
                        "segment {i} rests {} s, its dwell is {dwell} s",
                        self.cruise_time(i)
                    ));
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// The checks that need the robot: every via point within the position limits, every
    /// TCP speed limit kept, and for a timed plan the joint velocity limits and TCP speed
    /// limits at every grid point of its timing.
    pub fn check_limits(&self, robot: &Robot) -> Result<(), String> {
        self.check_position_limits(robot)?;
        if let Some(timing) = &self.timing {
            self.check_timed_speeds(robot, timing)?;
        }
        for c in &self.constraints {
            if let Constraint::MaxTcpSpeed { segment, speed } = c {
                let floor = tcp_speed_floor(robot, self, *segment, *speed);
                if self.segment_times[segment - 1] < floor * (1.0 - 1e-12) {
                    return Err(format!(
                        "segment {segment} lasts {} s: its TCP speed limit {speed} m/s needs {floor} s",
                        self.segment_times[segment - 1]
                    ));
                }
            }
        }
        Ok(())
    }

    /// A timing's joint velocities and TCP speeds at its grid points and interval middles
    /// ([`crate::motion::grid_velocities`]), against the robot's velocity limits and the
    /// plan's TCP speed limits.
    fn check_timed_speeds(&self, robot: &Robot, timing: &PathTiming) -> Result<(), String> {
        for (k, (segment, q, qd)) in grid_velocities(self, timing).iter().enumerate() {
            for (j, (v, l)) in qd.iter().zip(&robot.limits).enumerate() {
                if v.abs() > l.velocity {
                    return Err(format!(
                        "timing sample {k}: joint {} at {v:.4} rad/s exceeds {:.4}",
                        j + 1,
                        l.velocity
                    ));
                }
            }
            if let Some(limit) = self.tcp_speed_limit(*segment) {
                let speed = tcp_speed(robot, q, qd);
                if speed > limit {
                    return Err(format!(
                        "timing sample {k}: TCP at {speed:.4} m/s in segment {segment}, its limit is {limit} m/s"
                    ));
                }
            }
        }
        Ok(())
    }

    fn check_position_limits(&self, robot: &Robot) -> Result<(), String> {
        for (i, p) in self.via.iter().enumerate() {
            for (j, (q, l)) in p.iter().zip(&robot.limits).enumerate() {
                if !(l.lower..=l.upper).contains(q) {
                    return Err(format!(
                        "via point {i} joint {} at {q:.4} rad is outside [{:.4}, {:.4}]",
                        j + 1,
                        l.lower,
                        l.upper
                    ));
                }
            }
        }
        Ok(())
    }
}

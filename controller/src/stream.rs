//! Streamed position setpoints (a ROS 2 `ros2_control` command stream) as the reference of a
//! run, without I/O: each setpoint is checked ([`Servo::update`]) and becomes the target; every
//! control period the reference moves toward it ([`Servo::next`]) at no more than a fraction
//! of each joint's velocity limit and with a bounded acceleration, so a streamed jump never
//! reaches the joint controllers as a step. The lifecycle runs the joint controllers and the
//! limit monitor on that reference as on any plan's, and ends the run when the stream stops.

use std::time::{Duration, Instant};

use octotwin_core::msg::StreamSetpoint;
use octotwin_core::robot::{JointLimit, joint_name};
use octotwin_core::trajectory::Sample;
use octotwin_core::{JOINTS, JointVec, Robot};

/// Options of streaming runs.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StreamConfig {
    /// A streaming run is aborted (drives off, brakes on) when no setpoint arrives for this
    /// long, s (the stream's watchdog, on the wall clock).
    pub timeout: f64,
    /// The reference moves at most at this fraction of each joint's velocity limit.
    pub speed: f64,
    /// … and reaches that speed from rest in this time at the least, s.
    pub ramp: f64,
    /// A streaming run ends (completed, drives off) after this long, s: its record keeps
    /// every period, so it is bounded as a plan is; a stream goes on in a new run.
    pub max_seconds: f64,
}

impl Default for StreamConfig {
    fn default() -> Self {
        StreamConfig {
            timeout: 0.1,
            speed: 0.5,
            ramp: 0.2,
            max_seconds: 600.0,
        }
    }
}

/// The reference of a streaming run: the newest target and the rate-limited motion toward it.
#[derive(Clone, Debug)]
pub struct Servo {
    /// The streaming run's id.
    pub run_id: u64,
    target: JointVec,
    q: JointVec,
    qd: JointVec,
    v_max: JointVec,
    a_max: JointVec,
    /// Largest step between two setpoints: what the joint covers at its velocity limit
    /// within the timeout.
    max_step: JointVec,
    limits: Vec<JointLimit>,
    seq: Option<u64>,
    last: Instant,
    timeout: Duration,
}

impl Servo {
    /// A reference at rest at `q` (where the robot is) for run `run_id`, its watchdog
    /// started at `now`.
    pub fn new(
        robot: &Robot,
        config: &StreamConfig,
        run_id: u64,
        q: JointVec,
        now: Instant,
    ) -> Servo {
        let v_max: JointVec = std::array::from_fn(|j| config.speed * robot.limits[j].velocity);
        Servo {
            run_id,
            target: q,
            q,
            qd: [0.0; JOINTS],
            v_max,
            a_max: v_max.map(|v| v / config.ramp),
            max_step: std::array::from_fn(|j| robot.limits[j].velocity * config.timeout),
            limits: robot.limits.to_vec(),
            seq: None,
            last: now,
            timeout: Duration::from_secs_f64(config.timeout),
        }
    }

    /// Checks a setpoint of this run and makes it the target (an older or repeated one is
    /// ignored); the reason when refused: a position outside the joint's range (as a plan's
    /// via points), or a step from the last target longer than the joint covers at its
    /// velocity limit within the timeout. A refused setpoint changes nothing, not even the
    /// watchdog.
    pub fn update(&mut self, sp: &StreamSetpoint, now: Instant) -> Result<(), String> {
        check_positions(&sp.q, &self.limits)?;
        for j in 0..JOINTS {
            let step = (sp.q[j] - self.target[j]).abs();
            if step > self.max_step[j] {
                return Err(format!(
                    "setpoint {} of joint {} steps {step:.4} rad from the last one, more than \
                     {:.4} rad (its velocity limit for the stream timeout)",
                    sp.seq,
                    joint_name(j),
                    self.max_step[j]
                ));
            }
        }
        if self.seq.is_some_and(|s| sp.seq <= s) {
            return Ok(());
        }
        self.seq = Some(sp.seq);
        self.target = sp.q;
        self.last = now;
        Ok(())
    }

    /// When the run is aborted unless a setpoint arrives first.
    pub fn deadline(&self) -> Option<Instant> {
        self.last.checked_add(self.timeout)
    }

    /// The newest target.
    pub fn target(&self) -> &JointVec {
        &self.target
    }

    /// The reference of the next period of `dt` s: per joint, the speed toward the target
    /// that can still stop there at the deceleration a (v = √(2·a·|e|)), capped at v_max and
    /// at the rest of the way in one period, reached from the present speed within a·dt.
    pub fn next(&mut self, dt: f64) -> Sample {
        let mut qdd = [0.0; JOINTS];
        for j in 0..JOINTS {
            let e = self.target[j] - self.q[j];
            let (a, v) = (self.a_max[j], self.qd[j]);
            let want = e.signum()
                * (e.abs() / dt)
                    .min(self.v_max[j])
                    .min((2.0 * a * e.abs()).sqrt());
            let v_next = v + (want - v).clamp(-a * dt, a * dt);
            qdd[j] = (v_next - v) / dt;
            self.qd[j] = v_next;
            self.q[j] += v_next * dt;
        }
        Sample {
            q: self.q,
            qd: self.qd,
            qdd,
            segment: 0,
            transition: None,
        }
    }
}

/// Every position within its joint's range `[lower, upper]`, or the first that is not.
pub fn check_positions(q: &JointVec, limits: &[JointLimit]) -> Result<(), String> {
    for (j, (q, l)) in q.iter().zip(limits).enumerate() {
        if !(l.lower..=l.upper).contains(q) {
            return Err(format!(
                "streamed position of joint {} at {q:.4} rad is outside [{:.4}, {:.4}]",
                joint_name(j),
                l.lower,
                l.upper
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use octotwin_core::{CONTROL_PERIOD, Message};

    fn setpoint(seq: u64, q: JointVec) -> StreamSetpoint {
        StreamSetpoint {
            schema: StreamSetpoint::VERSION,
            run_id: 3,
            seq,
            q,
            end: false,
        }
    }

    fn servo(now: Instant) -> Servo {
        Servo::new(
            &Robot::reference(),
            &StreamConfig::default(),
            3,
            [0.0; JOINTS],
            now,
        )
    }

    #[test]
    fn the_reference_reaches_the_target_within_its_speed_and_acceleration() {
        let robot = Robot::reference();
        let config = StreamConfig::default();
        let now = Instant::now();
        let mut s = servo(now);
        let mut target = [0.0; JOINTS];
        target[1] = 0.9 * robot.limits[1].velocity * config.timeout;
        target[5] = -0.5 * robot.limits[5].velocity * config.timeout;
        s.update(&setpoint(1, target), now).unwrap();
        let (mut peak_v, mut peak_a) = ([0.0f64; JOINTS], [0.0f64; JOINTS]);
        let mut last = s.next(CONTROL_PERIOD);
        for _ in 0..5000 {
            last = s.next(CONTROL_PERIOD);
            for j in 0..JOINTS {
                peak_v[j] = peak_v[j].max(last.qd[j].abs());
                peak_a[j] = peak_a[j].max(last.qdd[j].abs());
            }
        }
        for j in 0..JOINTS {
            let v_max = config.speed * robot.limits[j].velocity;
            assert!(
                peak_v[j] <= v_max * (1.0 + 1e-12),
                "joint {j}: {}",
                peak_v[j]
            );
            assert!(
                peak_a[j] <= v_max / config.ramp * (1.0 + 1e-9),
                "joint {j}: {}",
                peak_a[j]
            );
            assert!(
                (last.q[j] - target[j]).abs() < 1e-9,
                "joint {j}: {:?}",
                last.q
            );
            assert!(last.qd[j].abs() < 1e-9);
        }
        assert!(peak_v[1] > 0.0 && peak_v[0] == 0.0);
    }

    #[test]
    fn setpoints_outside_the_range_or_too_far_are_refused_and_change_nothing() {
        let robot = Robot::reference();
        let t0 = Instant::now();
        let mut s = servo(t0);
        let mut outside = [0.0; JOINTS];
        outside[2] = robot.limits[2].upper + 1e-6;
        let later = t0 + Duration::from_millis(50);
        let why = s.update(&setpoint(1, outside), later).unwrap_err();
        assert!(
            why.contains("joint left_3") && why.contains("outside"),
            "{why}"
        );
        let mut far = [0.0; JOINTS];
        far[0] = 1.01 * robot.limits[0].velocity * StreamConfig::default().timeout;
        let why = s.update(&setpoint(2, far), later).unwrap_err();
        assert!(why.contains("joint left_1 steps"), "{why}");
        assert_eq!(
            (s.target(), s.deadline()),
            (&[0.0; JOINTS], t0.checked_add(s.timeout))
        );
        // A good one moves the target and the watchdog; an older one is ignored.
        let mut near = [0.0; JOINTS];
        near[0] = 0.05;
        s.update(&setpoint(5, near), later).unwrap();
        s.update(&setpoint(4, [0.0; JOINTS]), later + s.timeout)
            .unwrap();
        assert_eq!(
            (s.target(), s.deadline()),
            (&near, later.checked_add(s.timeout))
        );
    }
}

//! One run of a plan: the per-period control step with the limit monitor and the recorded
//! samples; the run record computed from them is [`record`]'s.

use octotwin_core::motion::Motion;
use octotwin_core::msg::{JointState, LimitKind, Plan, RunOutcome, Trip};
use octotwin_core::trajectory::Sample;
use octotwin_core::{JOINTS, JointVec, Robot};

use crate::joint::{FeedForward, JointControllers, Output};

mod record;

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
            period: octotwin_core::CONTROL_PERIOD,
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
    motion: Motion,
    feed_forward: FeedForward,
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
        let motion = Motion::new(&plan);
        let feed_forward = FeedForward::for_plan(&plan);
        // Reserve for a typical run; longer ones grow the vector once in a while.
        let expected = ((motion.duration() + config.settle_timeout) / config.period) as usize + 2;
        let capacity = expected.min(1 << 16);
        Run {
            plan,
            motion,
            feed_forward,
            config,
            robot: robot.clone(),
            start_step,
            rows: Vec::with_capacity(capacity),
            trip: None,
            settled_at: None,
        }
    }

    /// The motion being followed.
    pub fn motion(&self) -> &Motion {
        &self.motion
    }

    /// Time since the start of the state `state`.
    pub fn time_of(&self, state: &JointState) -> f64 {
        state.step.saturating_sub(self.start_step) as f64 * self.config.period
    }

    /// One control period: monitor the limits, compute the currents, record.
    pub fn step(&mut self, state: &JointState, controllers: &mut JointControllers) -> Step {
        let t = self.time_of(state);
        let desired = self.motion.sample(t);
        // For a timed plan (see `FeedForward::RigidBody`): feed forward the motion of the
        // coming period's middle, and compare the encoder velocity, a difference over the
        // last period, with the desired velocity of that period's middle: at a time-optimal
        // plan's accelerations both half-period offsets are worth a tenth of an ampere.
        let (ahead, velocity) = match self.feed_forward {
            FeedForward::Joint => (desired, desired.qd),
            FeedForward::RigidBody => {
                let half = 0.5 * self.config.period;
                (
                    self.motion.sample(t + half),
                    self.motion.sample(t - half).qd,
                )
            }
        };
        let output = controllers.update(
            (&desired.q, &velocity, &desired.qdd),
            (&state.q, &state.qd),
            self.plan.payload,
            (self.feed_forward, (&ahead.q, &ahead.qd, &ahead.qdd)),
        );
        if let Some(tripped) = self.record_step(t, state, desired, output) {
            return tripped;
        }
        if t >= self.motion.duration() {
            let settled = (0..JOINTS).all(|j| {
                (desired.q[j] - state.q[j]).abs() < self.config.settle_error
                    && state.qd[j].abs() < self.config.settle_velocity
            });
            if settled || t >= self.motion.duration() + self.config.settle_timeout {
                self.settled_at = Some(t);
                return Step::Done(RunOutcome::Completed);
            }
        }
        Step::Command(output, desired)
    }

    /// One control period toward a reference of the caller's (a streamed target's, see
    /// [`crate::stream`]) instead of the plan's motion: the same joint controllers (with the
    /// per-joint feed-forward), limit monitor and record; it never completes by itself.
    pub fn step_toward(
        &mut self,
        state: &JointState,
        controllers: &mut JointControllers,
        desired: Sample,
    ) -> Step {
        let t = self.time_of(state);
        let d = (&desired.q, &desired.qd, &desired.qdd);
        let output = controllers.update(
            d,
            (&state.q, &state.qd),
            self.plan.payload,
            (FeedForward::Joint, d),
        );
        self.record_step(t, state, desired, output)
            .unwrap_or(Step::Command(output, desired))
    }

    /// Records a period and runs the limit monitor on it: `Some` when it trips.
    fn record_step(
        &mut self,
        t: f64,
        state: &JointState,
        desired: Sample,
        output: Output,
    ) -> Option<Step> {
        self.rows.push(Row {
            t,
            desired,
            q: state.q,
            qd: state.qd,
            current: state.current,
            torque: state.torque,
            output,
        });
        let trip = self.monitor(t, state, &desired, &output)?;
        tracing::warn!(
            run = self.plan.run_id,
            ?trip,
            "limit monitor: emergency stop"
        );
        self.trip = Some(trip);
        Some(Step::Done(RunOutcome::Tripped))
    }

    /// The paper's emergency action: the first limit exceeded, if any.
    pub fn monitor(
        &self,
        t: f64,
        state: &JointState,
        desired: &Sample,
        out: &Output,
    ) -> Option<Trip> {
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
}

/// |value| above `level`, or not a number.
fn exceeds(value: f64, level: f64) -> bool {
    value.is_nan() || value.abs() > level
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use octotwin_core::msg::{RunRecord, StateFlags};
    use octotwin_core::tasks::{self, TaskKind};
    use octotwin_core::{CONTROL_PERIOD, Message};

    /// A measured state at step `step` equal to the desired motion `d` (perfect tracking),
    /// with every current at `current`.
    fn measured(step: u64, d: &Sample, current: f64) -> JointState {
        JointState {
            schema: JointState::VERSION,
            step,
            sim_time: step as f64 * CONTROL_PERIOD,
            q: d.q,
            qd: d.qd,
            current: [current; JOINTS],
            torque: [0.0; JOINTS],
            flags: StateFlags::ENABLED,
        }
    }

    /// Runs `plan` fed its own setpoints; `current(step)` is the measured current.
    fn run_ideal(plan: Plan, current: impl Fn(u64) -> f64) -> (Run, RunOutcome) {
        let robot = Robot::reference();
        let mut controllers = JointControllers::new(&robot, 5.0, CONTROL_PERIOD, true);
        let mut run = Run::new(plan, &robot, RunConfig::default(), 0);
        for step in 0.. {
            let desired = run.motion().sample(step as f64 * CONTROL_PERIOD);
            match run.step(&measured(step, &desired, current(step)), &mut controllers) {
                Step::Command(..) => {}
                Step::Done(outcome) => return (run, outcome),
            }
        }
        unreachable!("the step counter does not end")
    }

    #[test]
    fn a_b_shape_followed_exactly_is_within_the_stroke_sag_and_reaches_every_corner() {
        let plan = tasks::build(&Robot::reference(), TaskKind::BShape, 1)
            .expect("b-shape")
            .plan;
        let (run, outcome) = run_ideal(plan, |_| 0.0);
        assert_eq!(outcome, RunOutcome::Completed);
        let acc = run
            .record(outcome, None)
            .tcp_accuracy
            .expect("a Cartesian task");
        assert_eq!((acc.strokes.len(), acc.corners.len()), (9, 8));
        // The commanded joint trajectory itself: within the densification's sag (0.1 mm)
        // plus the transitions between pieces; corners reached exactly (exact stops).
        assert!(
            acc.worst_stroke() <= tasks::STROKE_SAG * 1.5,
            "{}",
            acc.worst_stroke()
        );
        assert!(acc.worst_corner() < 1e-9, "{}", acc.worst_corner());
        for low in acc.lowest {
            assert!((low - 0.35).abs() <= tasks::STROKE_SAG * 1.5, "{low}");
        }
    }

    #[test]
    fn a_run_that_trips_early_has_a_record_that_decodes() {
        let plan = tasks::build(&Robot::reference(), TaskKind::BShape, 1)
            .expect("b-shape")
            .plan;
        // 100 A measured from step 50 on: a current trip long before any corner.
        let (run, outcome) = run_ideal(plan, |step| if step < 50 { 0.0 } else { 100.0 });
        assert_eq!(outcome, RunOutcome::Tripped);
        let record = run.record(outcome, None);
        assert_eq!(
            record.trip.as_ref().map(|t| t.kind),
            Some(LimitKind::Current)
        );
        // Corners never reached report the closest approach of the run: finite, large.
        let acc = record.tcp_accuracy.as_ref().expect("accuracy");
        assert!(
            acc.corners
                .iter()
                .all(|c| c.error.iter().all(|e| e.is_finite()))
        );
        assert!(acc.worst_corner() > 0.1);
        assert_eq!(
            RunRecord::decode(&record.encode()).expect("decodes"),
            record
        );
    }

    /// A three-via plan with dyadic times: transitions [0, 0.5], [1.0, 1.5], [2.0, 2.5] s,
    /// segment spans [0.25, 1.25] and [1.25, 2.25] s, p_tot = 2.5 s.
    pub(crate) fn small_plan() -> Plan {
        let plan = Plan {
            schema: Plan::VERSION,
            run_id: 7,
            via: vec![[0.0; JOINTS], [0.125; JOINTS], [-0.125; JOINTS]],
            segment_times: vec![1.0, 1.0],
            transition_times: vec![0.25, 0.25, 0.25],
            payload: [0.0; 2],
            tcp_path: None,
            constraints: Vec::new(),
            timing: None,
            label: "synthetic".into(),
        };
        plan.validate().expect("a valid plan");
        plan.check_limits(&Robot::reference())
            .expect("within limits");
        plan
    }

    /// Controllers so soft (0.001 Hz, no gravity feed-forward) that the demanded current stays
    /// near zero whatever the synthetic state: the monitor's rule for the measured quantity
    /// is tested alone, not through the PID's reaction to it.
    fn soft_controllers(robot: &Robot) -> JointControllers {
        JointControllers::new(robot, 1e-3, CONTROL_PERIOD, false)
    }

    /// One step of a fresh run of [`small_plan`] at step `step` with the perfectly tracking
    /// state edited by `edit`; the run, the state sent and the step's result.
    fn one_step(
        step: u64,
        config: RunConfig,
        edit: impl FnOnce(&mut JointState),
    ) -> (Run, JointState, Step) {
        let robot = Robot::reference();
        let mut controllers = soft_controllers(&robot);
        let mut run = Run::new(small_plan(), &robot, config, 0);
        let desired = run.motion().sample(step as f64 * CONTROL_PERIOD);
        let mut state = measured(step, &desired, 0.0);
        edit(&mut state);
        let result = run.step(&state, &mut controllers);
        (run, state, result)
    }

    #[test]
    fn velocity_trips_only_above_the_trip_factor_times_the_limit() {
        let robot = Robot::reference();
        let config = RunConfig::default();
        let step = 750; // mid-cruise of segment 1
        let t = step as f64 * CONTROL_PERIOD;
        for j in 0..JOINTS {
            let level = config.trip_factor * robot.limits[j].velocity;
            // |q̇| exactly at the trip level, either sign: no trip (the rule is |q̇| > level).
            for at in [level, -level] {
                let (run, _, result) = one_step(step, config.clone(), |s| s.qd[j] = at);
                assert!(matches!(result, Step::Command(..)), "joint {j} at {at}");
                assert_eq!(run.rows().len(), 1);
            }
            // One ulp over it: an emergency stop naming the joint, the velocity, the value and
            // the level.
            for over in [level.next_up(), -level.next_up()] {
                let (run, _, result) = one_step(step, config.clone(), |s| s.qd[j] = over);
                assert_eq!(
                    result,
                    Step::Done(RunOutcome::Tripped),
                    "joint {j} at {over}"
                );
                // The tripping period is recorded too.
                assert_eq!(run.rows().len(), 1);
                assert_eq!(run.rows()[0].qd[j], over);
                if j == 5 {
                    // One record (the bound makes records slow in a debug build).
                    let record = run.record(RunOutcome::Tripped, None);
                    assert_eq!(record.outcome, RunOutcome::Tripped);
                    assert_eq!(
                        record.trip,
                        Some(Trip {
                            time: t,
                            joint: 5,
                            kind: LimitKind::Velocity,
                            value: over,
                            level,
                        })
                    );
                    assert_eq!(record.reason, None);
                }
            }
        }
        // NaN is not within any limit.
        let (run, _, result) = one_step(step, config, |s| s.qd[2] = f64::NAN);
        assert_eq!(result, Step::Done(RunOutcome::Tripped));
        let trip = run.record(RunOutcome::Tripped, None).trip.expect("a trip");
        assert_eq!((trip.joint, trip.kind), (2, LimitKind::Velocity));
        assert!(trip.value.is_nan());
    }

    #[test]
    fn position_trips_only_beyond_the_range_plus_the_margin() {
        let robot = Robot::reference();
        // The following-error stop would catch these offsets first otherwise.
        let config = RunConfig {
            following_limit: f64::INFINITY,
            ..RunConfig::default()
        };
        let j = 1;
        let lim = &robot.limits[j];
        let (low, high) = (
            lim.lower - config.position_margin,
            lim.upper + config.position_margin,
        );
        for q in [low, high] {
            let (_, _, result) = one_step(100, config.clone(), |s| s.q[j] = q);
            assert!(matches!(result, Step::Command(..)), "{q}");
        }
        for (q, level) in [(low.next_down(), low), (high.next_up(), high)] {
            let (run, _, result) = one_step(100, config.clone(), |s| s.q[j] = q);
            assert_eq!(result, Step::Done(RunOutcome::Tripped), "{q}");
            let trip = run.record(RunOutcome::Tripped, None).trip.expect("a trip");
            assert_eq!(
                trip,
                Trip {
                    time: 100.0 * CONTROL_PERIOD,
                    joint: j,
                    kind: LimitKind::Position,
                    value: q,
                    level,
                }
            );
        }
    }

    #[test]
    fn current_trips_above_its_level_measured_or_demanded_first_joint_first() {
        let robot = Robot::reference();
        let config = RunConfig::default();
        let level = |j: usize| config.trip_factor * robot.drives[j].current_limit;
        // Measured current exactly at the level: no trip; one ulp over (negative): a trip.
        let (_, _, result) = one_step(300, config.clone(), |s| s.current[3] = -level(3));
        assert!(matches!(result, Step::Command(..)));
        let (run, _, result) = one_step(300, config.clone(), |s| {
            s.current[3] = -level(3).next_up();
            s.current[6] = 2.0 * level(6); // a later joint over as well: not the one named
        });
        assert_eq!(result, Step::Done(RunOutcome::Tripped));
        let record = run.record(RunOutcome::Tripped, Some("monitor".into()));
        assert_eq!(
            record.trip,
            Some(Trip {
                time: 300.0 * CONTROL_PERIOD,
                joint: 3,
                kind: LimitKind::Current,
                value: -level(3).next_up(),
                level: level(3),
            })
        );
        assert_eq!(record.reason.as_deref(), Some("monitor"));
        assert_eq!(record.steps, 1);

        // Zero measured current but a 0.15 rad error on the shoulder (below the 0.2 rad
        // following limit) under the stiff default gains: the demand trips.
        let mut controllers = JointControllers::new(&robot, 5.0, CONTROL_PERIOD, true);
        let mut run = Run::new(small_plan(), &robot, config.clone(), 0);
        let desired = run.motion().sample(0.0);
        let mut state = measured(0, &desired, 0.0);
        state.q[1] -= 0.15;
        assert_eq!(
            run.step(&state, &mut controllers),
            Step::Done(RunOutcome::Tripped)
        );
        let demand = run.rows()[0].output.demand[1];
        assert!(demand.abs() > level(1), "{demand}");
        let trip = run.record(RunOutcome::Tripped, None).trip.expect("a trip");
        assert_eq!(
            (trip.joint, trip.kind, trip.value, trip.level),
            (1, LimitKind::Current, demand, level(1))
        );
    }

    #[test]
    fn a_completed_run_records_the_steps_it_ran_as_its_achieved_p_tot() {
        let robot = Robot::reference();
        let mut controllers = soft_controllers(&robot);
        let start = 1_000; // the run's t = 0 is state 1000
        let mut run = Run::new(small_plan(), &robot, RunConfig::default(), start);
        let duration = run.motion().duration();
        assert_eq!(duration, 2.5);
        // First step k with k·period ≥ p_tot: the motion is over and perfect tracking has
        // settled.
        let last = (0u64..)
            .find(|&k| k as f64 * CONTROL_PERIOD >= duration)
            .expect("finite");
        for k in 0..=last {
            let t = k as f64 * CONTROL_PERIOD;
            let desired = run.motion().sample(t);
            let result = run.step(&measured(start + k, &desired, 0.0), &mut controllers);
            assert_eq!(run.rows().len() as u64, k + 1);
            assert_eq!(run.rows()[k as usize].t, t);
            if k < last {
                // Commands carry the recorded output and the desired motion of that time.
                assert_eq!(
                    result,
                    Step::Command(run.rows()[k as usize].output, desired),
                    "step {k}"
                );
            } else {
                assert_eq!(result, Step::Done(RunOutcome::Completed));
            }
        }
        let record = run.record(RunOutcome::Completed, None);
        assert_eq!(record.outcome, RunOutcome::Completed);
        assert_eq!((record.trip, record.reason), (None, None));
        assert_eq!(record.run_id, 7);
        assert_eq!(record.planned_p_tot, 2.5);
        assert_eq!(record.achieved_p_tot, last as f64 * CONTROL_PERIOD);
        assert!(record.achieved_p_tot >= duration);
        assert!(record.achieved_p_tot < duration + CONTROL_PERIOD);
        assert_eq!(record.steps, last + 1);
        assert_eq!(record.transitions.len(), 3);
        assert_eq!(record.segments.len(), 2);
        assert_eq!(record.final_error, [0.0; JOINTS]);
    }

    #[test]
    fn an_unsettled_run_completes_at_the_settle_timeout() {
        let robot = Robot::reference();
        let mut controllers = soft_controllers(&robot);
        let config = RunConfig::default();
        let (timeout, settle) = (config.settle_timeout, config.settle_error);
        let mut run = Run::new(small_plan(), &robot, config, 0);
        let end = run.motion().duration() + timeout;
        let mut steps = 0u64;
        let outcome = loop {
            let desired = run.motion().sample(steps as f64 * CONTROL_PERIOD);
            // Joint 7 stays 2.5 × the settle error off: never settled, never tripped.
            let mut state = measured(steps, &desired, 0.0);
            state.q[7] += 2.5 * settle;
            match run.step(&state, &mut controllers) {
                Step::Command(..) => steps += 1,
                Step::Done(outcome) => break outcome,
            }
        };
        assert_eq!(outcome, RunOutcome::Completed);
        let achieved = steps as f64 * CONTROL_PERIOD;
        assert!(achieved >= end && (steps - 1) as f64 * CONTROL_PERIOD < end);
        let record = run.record(outcome, None);
        assert_eq!(record.achieved_p_tot, achieved);
        assert!(record.achieved_p_tot - record.planned_p_tot >= timeout);
        // Final error against the last via point, maximum error against the motion.
        assert!((record.final_error[7] + 2.5 * settle).abs() < 1e-12);
        assert!((record.max_error[7] - 2.5 * settle).abs() < 1e-12);
        assert_eq!(record.max_error[6], 0.0);
    }

    #[test]
    fn record_peaks_are_the_maxima_of_the_synthetic_measurements() {
        let robot = Robot::reference();
        let mut controllers = soft_controllers(&robot);
        let mut run = Run::new(small_plan(), &robot, RunConfig::default(), 0);
        // A ±1/16 A square wave with one negative spike per transition (at its via time,
        // steps 250, 1250, 2250) and one velocity spike per segment, mid-cruise (steps 750,
        // 1750); all dyadic, all below their trip levels.
        let spike_current = |i: usize, j: usize| -(0.5 + 0.25 * i as f64 + 0.03125 * j as f64);
        let spike_velocity = |i: usize, j: usize| 0.25 + 0.125 * i as f64 + 0.0625 * j as f64;
        let mut steps = 0u64;
        loop {
            let desired = run.motion().sample(steps as f64 * CONTROL_PERIOD);
            let mut state = measured(steps, &desired, 0.0);
            for j in 0..JOINTS {
                state.current[j] = match steps {
                    250 => spike_current(0, j),
                    1250 => spike_current(1, j),
                    2250 => spike_current(2, j),
                    k if k % 2 == 0 => 0.0625,
                    _ => -0.0625,
                };
                match steps {
                    750 => state.qd[j] = spike_velocity(1, j),
                    1750 => state.qd[j] = -spike_velocity(2, j),
                    _ => {}
                }
            }
            match run.step(&state, &mut controllers) {
                Step::Command(..) => steps += 1,
                Step::Done(outcome) => {
                    assert_eq!(outcome, RunOutcome::Completed);
                    break;
                }
            }
        }
        assert!(steps > 2250);
        // The soft controllers demand less than any spike: the peaks are the measured ones.
        let demanded = run
            .rows()
            .iter()
            .flat_map(|r| r.output.demand)
            .fold(0.0f64, |m, d| m.max(d.abs()));
        assert!(demanded < 0.5, "{demanded}");
        let record = run.record(RunOutcome::Completed, None);
        for (i, transition) in record.transitions.iter().enumerate() {
            let want: JointVec = std::array::from_fn(|j| -spike_current(i, j));
            assert_eq!(transition.peak_current, want, "transition {i}");
        }
        for (k, segment) in record.segments.iter().enumerate() {
            let want: JointVec = std::array::from_fn(|j| spike_velocity(k + 1, j));
            assert_eq!(segment.peak_velocity, want, "segment {}", k + 1);
        }
        let peak: JointVec = std::array::from_fn(|j| -spike_current(2, j));
        assert_eq!(record.peak_current, peak);
        let (currents, speeds) = (robot.current_limits(), robot.velocity_limits());
        let ratio = |values: &JointVec, limits: &JointVec| {
            (0..JOINTS)
                .map(|j| values[j] / limits[j])
                .fold(0.0, f64::max)
        };
        assert_eq!(record.worst_current_ratio, ratio(&peak, &currents));
        let fastest: JointVec = std::array::from_fn(|j| spike_velocity(2, j));
        assert_eq!(record.worst_velocity_ratio, ratio(&fastest, &speeds));
    }
}

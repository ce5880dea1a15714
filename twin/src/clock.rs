//! The rules of the twin's clock, without I/O: which command a step takes, when the pending
//! state is republished, how a late period moves the next deadline, when the watchdog
//! stops the robot. Time comes in as arguments, so each rule has unit tests with synthetic
//! instants; [`crate::node`] wires them to Zenoh and the wall clock.

use std::time::{Duration, Instant};

/// What a lockstep command does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LockstepCommand {
    /// It answers the current state: apply it, integrate one period, publish the next state.
    Step,
    /// It answers another state (a duplicate or a late resend): counted, not applied.
    Stale,
    /// The twin has run its `max_steps`: ignored.
    Done,
}

/// Lockstep: command for step `command_step` with the twin at `sim_step`.
pub fn lockstep_command(command_step: u64, sim_step: u64, done: bool) -> LockstepCommand {
    if done {
        LockstepCommand::Done
    } else if command_step == sim_step {
        LockstepCommand::Step
    } else {
        LockstepCommand::Stale
    }
}

/// Lockstep: the last state published and when, so that it is republished when no command
/// answers it for `republish` (a lost message never stalls the loop).
#[derive(Clone, Debug)]
pub struct Pending {
    /// The encoded state waiting for its command (empty before the first).
    pub state: Vec<u8>,
    /// When it was published.
    pub published_at: Instant,
    /// Whether it was published right after a command: loop periods are measured only
    /// between two such states, never across a republication, a reset or an idle gap.
    pub streaming: bool,
}

impl Pending {
    /// Nothing published yet.
    pub fn new(now: Instant) -> Pending {
        Pending {
            state: Vec::new(),
            published_at: now,
            streaming: false,
        }
    }

    /// `state` published at `now` after a command; returns the loop period it closes, if it
    /// closes one.
    pub fn stepped(&mut self, state: Vec<u8>, now: Instant) -> Option<Duration> {
        let period = self.streaming.then(|| now - self.published_at);
        (self.state, self.published_at, self.streaming) = (state, now, true);
        period
    }

    /// `state` published at `now` for another cause (the first state, a reset).
    pub fn published(&mut self, state: Vec<u8>, now: Instant) {
        (self.state, self.published_at, self.streaming) = (state, now, false);
    }

    /// Whether the pending state is due for republication at `now`.
    pub fn due(&self, now: Instant, republish: Duration) -> bool {
        now.saturating_duration_since(self.published_at) >= republish
    }

    /// The pending state republished at `now`.
    pub fn republished(&mut self, now: Instant) {
        (self.published_at, self.streaming) = (now, false);
    }

    /// How long the loop may wait for a command at `now` before the state is due again.
    pub fn wait(&self, now: Instant, republish: Duration) -> Duration {
        republish.saturating_sub(now.saturating_duration_since(self.published_at))
    }
}

/// Real time: whether a command for `command_step` is applied with the twin at `sim_step`
/// and the newest applied command for `last_command_step`. The newest command wins: one
/// older than the last applied, or for a state not yet published, is stale.
pub fn realtime_command_applies(command_step: u64, sim_step: u64, last_command_step: u64) -> bool {
    command_step <= sim_step && command_step >= last_command_step
}

/// How a real-time period ended against its deadline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lateness {
    /// Within half a period of its deadline.
    OnTime,
    /// Hard real time: a deadline miss, caught up from the old deadline.
    Missed,
    /// Hard real time, ten periods behind: a miss, resynchronised rather than burst.
    MissedResync,
    /// Paced: a stall absorbed; simulated time stretches by the lateness.
    Stalled,
}

/// Real time: the deadline after one at `deadline` whose state went out at `now`, and how
/// late that was.
pub fn next_deadline(
    deadline: Instant,
    now: Instant,
    period: Duration,
    paced: bool,
) -> (Instant, Lateness) {
    if now <= deadline + period / 2 {
        (deadline + period, Lateness::OnTime)
    } else if paced {
        (now + period, Lateness::Stalled)
    } else if now > deadline + 10 * period {
        (now + period, Lateness::MissedResync)
    } else {
        (deadline + period, Lateness::Missed)
    }
}

/// Real time, hard mode: whether the watchdog stops the robot — drives on and the last
/// command more than `watchdog_periods` old. The paced mode's watchdog is wall-clock
/// ([`crate::node`]'s `--pace-timeout`), never this one.
pub fn watchdog_expired(
    paced: bool,
    enabled: bool,
    sim_step: u64,
    last_command_step: u64,
    watchdog_periods: u64,
) -> bool {
    !paced && enabled && sim_step.saturating_sub(last_command_step) > watchdog_periods
}

/// Paced: whether the twin must wait before integrating the next period — drives on and
/// no command yet for the last state published.
pub fn must_wait(paced: bool, enabled: bool, sim_step: u64, last_command_step: u64) -> bool {
    paced && enabled && last_command_step < sim_step
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_lockstep_command_steps_only_for_the_current_state() {
        assert_eq!(lockstep_command(7, 7, false), LockstepCommand::Step);
        assert_eq!(lockstep_command(6, 7, false), LockstepCommand::Stale);
        assert_eq!(lockstep_command(8, 7, false), LockstepCommand::Stale);
        assert_eq!(lockstep_command(7, 7, true), LockstepCommand::Done);
    }

    #[test]
    fn periods_are_measured_only_between_two_stepped_states() {
        let t0 = Instant::now();
        let mut p = Pending::new(t0);
        p.published(vec![1], t0);
        assert_eq!(
            p.stepped(vec![2], t0 + MS),
            None,
            "first after a publication"
        );
        assert_eq!(p.stepped(vec![3], t0 + 3 * MS), Some(2 * MS));
        p.republished(t0 + 30 * MS);
        assert_eq!(
            p.stepped(vec![4], t0 + 31 * MS),
            None,
            "across a republication"
        );
        p.published(vec![5], t0 + 40 * MS);
        assert_eq!(p.stepped(vec![6], t0 + 41 * MS), None, "across a reset");
        assert_eq!(p.state, vec![6]);
    }

    #[test]
    fn the_pending_state_is_due_exactly_at_the_republish_interval() {
        let t0 = Instant::now();
        let republish = 20 * MS;
        let mut p = Pending::new(t0);
        p.published(vec![1], t0);
        assert!(!p.due(t0 + republish - Duration::from_nanos(1), republish));
        assert!(p.due(t0 + republish, republish));
        assert_eq!(p.wait(t0 + 5 * MS, republish), 15 * MS);
        assert_eq!(p.wait(t0 + 25 * MS, republish), Duration::ZERO);
        // Counted from the last publication: a republication restarts it.
        p.republished(t0 + republish);
        assert!(!p.due(t0 + republish + MS, republish));
    }

    #[test]
    fn a_realtime_command_applies_from_the_last_applied_to_the_current_step() {
        assert!(realtime_command_applies(5, 6, 5));
        assert!(realtime_command_applies(6, 6, 5));
        assert!(
            !realtime_command_applies(4, 6, 5),
            "older than the last applied"
        );
        assert!(
            !realtime_command_applies(7, 6, 5),
            "for a state not yet published"
        );
    }

    #[test]
    fn a_late_period_is_a_miss_a_resync_or_a_paced_stall() {
        let d = Instant::now();
        let p = MS;
        assert_eq!(
            next_deadline(d, d + p / 2, p, false),
            (d + p, Lateness::OnTime)
        );
        let late = d + p / 2 + Duration::from_nanos(1);
        assert_eq!(next_deadline(d, late, p, false), (d + p, Lateness::Missed));
        assert_eq!(
            next_deadline(d, late, p, true),
            (late + p, Lateness::Stalled)
        );
        let far = d + 10 * p + Duration::from_nanos(1);
        assert_eq!(
            next_deadline(d, far, p, false),
            (far + p, Lateness::MissedResync)
        );
        assert_eq!(
            next_deadline(d, d + 10 * p, p, false),
            (d + p, Lateness::Missed)
        );
    }

    #[test]
    fn the_hard_watchdog_fires_one_period_after_its_limit_and_never_when_paced() {
        assert!(!watchdog_expired(false, true, 105, 100, 5));
        assert!(watchdog_expired(false, true, 106, 100, 5));
        assert!(!watchdog_expired(true, true, 1000, 100, 5), "paced");
        assert!(!watchdog_expired(false, false, 1000, 100, 5), "drives off");
    }

    #[test]
    fn a_paced_twin_waits_only_with_the_drives_on_and_the_answer_missing() {
        assert!(must_wait(true, true, 10, 9));
        assert!(!must_wait(true, true, 10, 10));
        assert!(!must_wait(true, false, 10, 9));
        assert!(!must_wait(false, true, 10, 9));
    }
}

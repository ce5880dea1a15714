//! Timing updates: from a plan and the record of its run to the next transition and segment
//! times. Only the observations (peak currents, velocities, samples), the current and
//! velocity limits and the task's constraints are used: no robot parameters.
//!
//! Notation (paper §2): T_i transition half-widths (i = 0..n), τ_i segment times (1..n),
//! D_ij,max the peak current of joint j in transition i, D_j the usable current limit,
//! S_j the usable velocity limit, δq_ij the travel of joint j in segment i.

use octotwin_core::cartesian::Floors;
use octotwin_core::msg::{Plan, RunRecord};
use octotwin_core::tuning::MIN_TRANSITION;
use octotwin_core::{JOINTS, JointVec};

/// The usable limits: the rated ones less a safety margin, and the task's constraints.
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    /// Usable current per joint, A.
    pub current: JointVec,
    /// Usable velocity per joint, rad/s.
    pub velocity: JointVec,
    /// Segment-time floors of the task's constraints (TCP speed with the same margin).
    pub floors: Floors,
}

/// Segment times that are consistent with `transitions` and respect the velocity limits and
/// the task's constraints: τ_i = max(T_{i−1} + T_i + dwell_i, max_j |δq_ij| / S_j,
/// constraint floor_i) — the paper's (2.15) and (2.16), plus the task's lower bounds — and
/// then the pieces of each stroke at the stroke's longest time (one TCP speed along it).
/// This is the one place that keeps every constraint.
pub fn consistent_segments(plan: &Plan, transitions: &[f64], limits: &Limits) -> Vec<f64> {
    let own = (1..plan.via.len())
        .map(|i| {
            let dq = plan.displacement(i);
            let travel = (0..JOINTS)
                .map(|j| dq[j].abs() / limits.velocity[j])
                .fold(0.0, f64::max);
            limits.floors.segment(i, transitions).max(travel)
        })
        .collect();
    limits.floors.same_speed(own)
}

/// The plan with new transition times and the segment times that follow from them.
pub fn with_transitions(plan: &Plan, transitions: Vec<f64>, limits: &Limits) -> Plan {
    let transitions: Vec<f64> = transitions
        .into_iter()
        .map(|t| t.max(MIN_TRANSITION))
        .collect();
    Plan {
        segment_times: consistent_segments(plan, &transitions, limits),
        transition_times: transitions,
        ..plan.clone()
    }
}

/// T_new = T_old + s·(T_est − T_old), the paper's (2.14).
fn relax(old: &[f64], estimate: &[f64], step: f64) -> Vec<f64> {
    old.iter()
        .zip(estimate)
        .map(|(o, e)| o + step * (e - o))
        .collect()
}

/// The paper's update (2.13)–(2.16): T_est,i = max_j(D_ij,max / D_j)·T_old,i, relaxed with
/// step s, then the segment times from (2.15)/(2.16). β is dropped as in the paper's first
/// version: the whole peak current is scaled as if it were inertial.
pub fn paper(plan: &Plan, record: &RunRecord, limits: &Limits, step: f64) -> Plan {
    let estimate: Vec<f64> = plan
        .transition_times
        .iter()
        .zip(&record.transitions)
        .map(|(t, stats)| {
            let ratio = (0..JOINTS)
                .map(|j| stats.peak_current[j] / limits.current[j])
                .fold(0.0, f64::max);
            ratio * t
        })
        .collect();
    with_transitions(plan, relax(&plan.transition_times, &estimate, step), limits)
}

/// The static (gravity + friction) current of joint j in a transition: the mean of its
/// first and last samples, where the planned acceleration is zero.
fn static_current(samples: &[(JointVec, JointVec)], j: usize) -> f64 {
    match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => 0.5 * (a.1[j] + b.1[j]),
        _ => 0.0,
    }
}

/// Square-root update. The transition's acceleration scales as 1/T² when the segment times
/// follow the transitions (Δv ∝ 1/τ ∝ 1/T, q̈ = (3/4)Δv/T), so the dynamic part of the
/// current does too (Hollerbach's time scaling), while the static part stays. Reaching the
/// limit exactly needs T_est = T_old·√(D_dyn / (D_j − |D_static|)), D_dyn = D_max − |D_static|.
pub fn sqrt(plan: &Plan, record: &RunRecord, limits: &Limits, step: f64) -> Plan {
    let estimate: Vec<f64> = plan
        .transition_times
        .iter()
        .zip(&record.transitions)
        .map(|(t, stats)| {
            let factor = (0..JOINTS)
                .map(|j| {
                    let fixed = static_current(&stats.samples, j).abs();
                    let dynamic = (stats.peak_current[j] - fixed).max(0.0);
                    let room = limits.current[j] - fixed;
                    if room <= 0.0 {
                        2.0 // the static load alone exceeds the usable current: slow down
                    } else {
                        (dynamic / room).sqrt()
                    }
                })
                .fold(0.0, f64::max);
            factor * t
        })
        .collect();
    with_transitions(plan, relax(&plan.transition_times, &estimate, step), limits)
}

/// Least-squares fit of D = α·q̈ + β (paper, eq. 2.9) for one joint over a transition's
/// samples: closed-form normal equations after centring (two unknowns need no solver).
pub fn fit(samples: &[(JointVec, JointVec)], j: usize) -> (f64, f64) {
    let n = samples.len() as f64;
    if samples.is_empty() {
        return (0.0, 0.0);
    }
    let mean_x = samples.iter().map(|s| s.0[j]).sum::<f64>() / n;
    let mean_y = samples.iter().map(|s| s.1[j]).sum::<f64>() / n;
    let sxx: f64 = samples.iter().map(|s| (s.0[j] - mean_x).powi(2)).sum();
    let sxy: f64 = samples
        .iter()
        .map(|s| (s.0[j] - mean_x) * (s.1[j] - mean_y))
        .sum();
    if sxx < 1e-12 {
        return (0.0, mean_y); // the joint does not accelerate here: all static
    }
    let alpha = sxy / sxx;
    (alpha, mean_y - alpha * mean_x)
}

/// Velocity jumps Δv_ij of every transition for given segment times.
fn velocity_jumps(plan: &Plan, segments: &[f64]) -> Vec<JointVec> {
    let n = plan.via.len() - 1;
    let v = |i: usize| -> JointVec {
        if i == 0 || i > n {
            [0.0; JOINTS]
        } else {
            plan.displacement(i).map(|d| d / segments[i - 1])
        }
    };
    (0..=n)
        .map(|i| {
            let (a, b) = (v(i), v(i + 1));
            std::array::from_fn(|j| b[j] - a[j])
        })
        .collect()
}

/// Model-based update: fit α_ij, β_ij per transition and joint from the recorded samples,
/// then solve (2.12b) with the exact factor 3/4,
///   (3/4)·|α_ij|·|Δv_ij|/T_i + |β_ij| ≤ D_j  ⇒  T_i = max_j (3/4)·|α_ij|·|Δv_ij| / (D_j − |β_ij|),
/// where Δv depends on the segment times and those on the T_i (2.15)/(2.16). The coupled
/// equations are solved by a geometric-mean fixed-point iteration (T ← √(T·f(T)), which
/// settles at once when f ∝ 1/T), then relaxed with step s.
pub fn model(plan: &Plan, record: &RunRecord, limits: &Limits, step: f64) -> Plan {
    let fits: Vec<Vec<(f64, f64)>> = record
        .transitions
        .iter()
        .map(|stats| (0..JOINTS).map(|j| fit(&stats.samples, j)).collect())
        .collect();
    let old = &plan.transition_times;
    let mut t: Vec<f64> = old.clone();
    for _ in 0..40 {
        let segments = consistent_segments(plan, &t, limits);
        let jumps = velocity_jumps(plan, &segments);
        let target: Vec<f64> = (0..t.len())
            .map(|i| {
                (0..JOINTS)
                    .map(|j| {
                        let (alpha, beta) = fits[i][j];
                        let room = limits.current[j] - beta.abs();
                        if room <= 0.0 {
                            2.0 * old[i]
                        } else {
                            0.75 * alpha.abs() * jumps[i][j].abs() / room
                        }
                    })
                    .fold(MIN_TRANSITION, f64::max)
            })
            .collect();
        t = t.iter().zip(&target).map(|(a, b)| (a * b).sqrt()).collect();
    }
    with_transitions(plan, relax(old, &t, step), limits)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use octotwin_core::Message;
    use octotwin_core::msg::{RunOutcome, SegmentStats, TransitionStats};

    /// A one-segment plan (P_0 → P_1, joint 0 moves by `travel`) with T_0 = T_1 = `t`.
    pub(crate) fn one_segment(travel: f64, t: f64) -> Plan {
        let mut p1 = [0.0; JOINTS];
        p1[0] = travel;
        Plan {
            schema: Plan::VERSION,
            run_id: 1,
            via: vec![[0.0; JOINTS], p1],
            segment_times: vec![(2.0 * t).max(travel)],
            transition_times: vec![t, t],
            payload: [0.0; 2],
            tcp_path: None,
            constraints: Vec::new(),
            timing: None,
            label: String::new(),
        }
    }

    /// Limits of 1 A and 1 rad/s on every joint, no constraints.
    pub(crate) fn unit_limits(segments: usize) -> Limits {
        Limits {
            current: [1.0; JOINTS],
            velocity: [1.0; JOINTS],
            floors: Floors::none(segments),
        }
    }

    /// A completed record of `plan` whose transitions carry `stats`.
    pub(crate) fn record_of(plan: &Plan, stats: Vec<TransitionStats>) -> RunRecord {
        let n = plan.segment_times.len();
        RunRecord {
            schema: RunRecord::VERSION,
            run_id: plan.run_id,
            label: String::new(),
            outcome: RunOutcome::Completed,
            trip: None,
            reason: None,
            alarm: None,
            planned_p_tot: plan.p_tot(),
            achieved_p_tot: plan.p_tot(),
            segment_times: plan.segment_times.clone(),
            transition_times: plan.transition_times.clone(),
            transitions: stats,
            segments: vec![
                SegmentStats {
                    peak_velocity: [0.5; JOINTS],
                    cruise_current: None,
                    cruise_end_q: None,
                    peak_tcp_speed: [0.0; 2],
                };
                n
            ],
            max_error: [1e-4; JOINTS],
            rms_error: [1e-5; JOINTS],
            final_error: [0.0; JOINTS],
            tcp_path_error: None,
            tcp_accuracy: None,
            bound: None,
            peak_current: [0.0; JOINTS],
            worst_current_ratio: 0.5,
            worst_velocity_ratio: 0.5,
            steps: 1000,
            samples_file: None,
        }
    }

    /// Transition statistics with peak current `peak` on joint 0 and samples of
    /// D = α·q̈ + β for q̈ from 0 up to `qdd` and back.
    fn stats(peak: f64, alpha: f64, beta: f64, qdd: f64) -> TransitionStats {
        let samples = (0..=10)
            .map(|k| {
                let a = qdd * (1.0 - ((k as f64 - 5.0) / 5.0).powi(2));
                let mut x = [0.0; JOINTS];
                let mut y = [0.0; JOINTS];
                (x[0], y[0]) = (a, alpha * a + beta);
                (x, y)
            })
            .collect();
        let mut peak_current = [0.0; JOINTS];
        peak_current[0] = peak;
        TransitionStats {
            peak_current,
            peak_acceleration: [0.0; JOINTS],
            samples,
        }
    }

    #[test]
    fn fit_recovers_a_line() {
        let samples: Vec<(JointVec, JointVec)> = (0..20)
            .map(|k| {
                let x = k as f64 - 7.0;
                ([x; JOINTS], [0.3 * x + 1.5; JOINTS])
            })
            .collect();
        let (a, b) = fit(&samples, 3);
        assert!((a - 0.3).abs() < 1e-12 && (b - 1.5).abs() < 1e-12);
        let flat: Vec<(JointVec, JointVec)> = vec![([0.0; JOINTS], [2.0; JOINTS]); 5];
        assert_eq!(fit(&flat, 0), (0.0, 2.0));
    }

    #[test]
    fn paper_rule_scales_by_the_peak_ratio_and_relaxes_by_the_step() {
        // Peaks exactly 2× the limit: T_est = 2·T_old, T_new = T_old + s·(2·T_old − T_old).
        let plan = one_segment(0.1, 0.2);
        let record = record_of(&plan, vec![stats(2.0, 0.0, 0.0, 0.0); 2]);
        let next = paper(&plan, &record, &unit_limits(1), 0.5);
        for t in &next.transition_times {
            assert!((t - (0.2 + 0.5 * (0.4 - 0.2))).abs() < 1e-12, "{t}");
        }
        // τ follows (2.15)/(2.16): the transitions dominate the 0.1 s travel at 1 rad/s.
        assert!((next.segment_times[0] - 0.6).abs() < 1e-12);
        // Half the limit: the transitions shrink by s·(T/2 − T).
        let record = record_of(&plan, vec![stats(0.5, 0.0, 0.0, 0.0); 2]);
        let next = paper(&plan, &record, &unit_limits(1), 1.0);
        assert!((next.transition_times[0] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn sqrt_rule_scales_only_the_dynamic_current_by_the_square_root() {
        // Static 0.2 A (first and last samples), peak 1.8 A: dynamic 1.6 A against 0.8 A
        // of room → T_est = T·√2.
        let plan = one_segment(0.1, 0.2);
        let record = record_of(&plan, vec![stats(1.8, 1.0, 0.2, 1.6); 2]);
        let next = sqrt(&plan, &record, &unit_limits(1), 1.0);
        let expected = 0.2 * 2.0f64.sqrt();
        assert!((next.transition_times[0] - expected).abs() < 1e-12);
        // The static load alone above the usable current: the transition doubles.
        let record = record_of(&plan, vec![stats(1.5, 0.0, 1.2, 0.0); 2]);
        let next = sqrt(&plan, &record, &unit_limits(1), 1.0);
        assert!((next.transition_times[0] - 0.4).abs() < 1e-12);
    }

    #[test]
    fn model_rule_solves_the_fitted_current_for_the_limit() {
        // 2 rad at 1 rad/s: τ = 2 s whatever the transitions, so Δv = ±1 rad/s is fixed and
        // (3/4)·α·|Δv|/T + β = D_lim gives T = 0.75·α/(D_lim − β) = 0.75·0.4/0.7.
        let plan = one_segment(2.0, 0.3);
        let record = record_of(&plan, vec![stats(0.0, 0.4, 0.3, 2.0); 2]);
        let next = model(&plan, &record, &unit_limits(1), 1.0);
        let expected = 0.75 * 0.4 / 0.7;
        for t in &next.transition_times {
            assert!((t - expected).abs() < 1e-9, "{t} vs {expected}");
        }
        // With step 0.5 it goes half way.
        let next = model(&plan, &record, &unit_limits(1), 0.5);
        assert!((next.transition_times[0] - (0.3 + 0.5 * (expected - 0.3))).abs() < 1e-9);
    }

    #[test]
    fn segment_times_keep_every_constraint_floor() {
        let plan = one_segment(0.1, 0.05);
        let mut limits = unit_limits(1);
        // A minimum time of 0.7 s wins over the 0.1 s travel and the 0.1 s of transitions.
        limits.floors.time[0] = 0.7;
        assert_eq!(
            consistent_segments(&plan, &[0.05, 0.05], &limits),
            vec![0.7]
        );
        // A dwell of 0.9 s on top of the transitions.
        limits.floors.cruise[0] = 0.9;
        let tau = consistent_segments(&plan, &[0.05, 0.05], &limits)[0];
        assert!((tau - 1.0).abs() < 1e-12);
        // Every method's output keeps them.
        let record = record_of(&plan, vec![stats(0.1, 0.1, 0.0, 1.0); 2]);
        for next in [
            paper(&plan, &record, &limits, 1.0),
            sqrt(&plan, &record, &limits, 1.0),
            model(&plan, &record, &limits, 1.0),
        ] {
            let t = &next.transition_times;
            assert!(next.segment_times[0] >= 0.7 && next.segment_times[0] >= t[0] + t[1] + 0.9);
        }
    }
}

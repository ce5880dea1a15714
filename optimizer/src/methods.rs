//! Timing updates: from a plan and the record of its run to the next transition and segment
//! times. Only the observations (peak currents, velocities, samples) and the current and
//! velocity limits are used: no robot parameters.
//!
//! Notation (paper §2): T_i transition half-widths (i = 0..n), τ_i segment times (1..n),
//! D_ij,max the peak current of joint j in transition i, D_j the usable current limit,
//! S_j the usable velocity limit, δq_ij the travel of joint j in segment i.

use octotwin::msg::{Plan, RunRecord};
use octotwin::{JOINTS, JointVec};

/// Shortest transition half-width any method proposes, s (ten control periods).
pub const MIN_TRANSITION: f64 = 0.01;

/// The usable limits: the rated ones less a safety margin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Usable current per joint, A.
    pub current: JointVec,
    /// Usable velocity per joint, rad/s.
    pub velocity: JointVec,
}

/// Segment times that are consistent with `transitions` and respect the velocity limits:
/// τ_i = max(T_{i−1} + T_i, max_j |δq_ij| / S_j) — the paper's (2.15) and (2.16).
pub fn consistent_segments(plan: &Plan, transitions: &[f64], limits: &Limits) -> Vec<f64> {
    (1..plan.via.len())
        .map(|i| {
            let dq = plan.displacement(i);
            let floor = (0..JOINTS)
                .map(|j| dq[j].abs() / limits.velocity[j])
                .fold(0.0, f64::max);
            (transitions[i - 1] + transitions[i]).max(floor)
        })
        .collect()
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
mod tests {
    use super::*;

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
}

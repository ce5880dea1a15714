//! Contact or drive: what one joint's recent residual says about its cause.
//!
//! The residual r estimates the torque the model lacks. A contact's torque has nothing to
//! do with the motor current: a step, struck in the window or before it. A drive whose
//! gain is off (the torque constant Kt·(1 + δ), or a current sensor that reads 1/(1 + δ) of
//! the current) delivers N·Kt·(1 + δ)·i while the model counts N·Kt·i, so τ_ext = δ·τ_m
//! with τ_m = N·Kt·i the reported motor torque: the residual follows the joint's own torque
//! through the residual's filter, r = δ·F(τ_m), from the fault's onset on. A friction change
//! is a factor on the model's friction, F(Δ·τ_f). Each hypothesis has one size and one
//! onset (any sample of the window, or before it) and is fitted by least squares; the drive
//! is blamed when its fit explains most of the residual and leaves clearly less of it than
//! the best step and the best friction change. While the torque holds still a gain change
//! and a contact are the same torque and cannot be told apart; the shadow then answers a
//! contact, the reading that stops a robot told to stop on collisions.
//!
//! The filter F is two first-order stages of K·T = a. Gated at onset o, a regressor is the
//! ungated one minus the zero-input response of the stages' state (s₁, s₂) before o,
//! z_m = bᵐ·(s₂ + a·m·s₁) m samples on (b = 1 − a), so every onset's sums come from a
//! few running sums over the window: each fit is exact and costs O(n).

/// Share of the residual's energy the drive hypothesis must explain.
const EXPLAINED: f64 = 0.9;

/// How much less of the residual one hypothesis must leave than the other to be the
/// better: at least this share of the other's misfit …
const RATIO: f64 = 0.5;

/// … and at least this many noise variances summed over the window (σ from the channel's
/// threshold, which counts half the joint's Coulomb friction for the stick–slip
/// ambiguity). On the B-shape with a 25 % weak shoulder the step's misfit exceeds the
/// drive's by 100 σ² once the arm has moved for 100–200 ms; on nominal runs the drive fits
/// better by a few at most.
const EXCESS: f64 = 100.0;

/// Largest |δ| taken for a drive: beyond it the drive would deliver less than half or more
/// than one and a half times its torque, and a contact the controller answers with current
/// against it (r ≈ −τ_m) would pass for a dead drive.
const MAX_GAIN_CHANGE: f64 = 0.5;

/// A joint's window: its residuals, oldest first, and over the same samples the regressors
/// after the first and the second stage of the filter, filtered since before the window.
#[derive(Clone, Copy, Debug)]
pub(super) struct Window<'a> {
    /// The residual, N·m.
    pub r: &'a [f64],
    /// The reported motor torque, N·m.
    pub torque: [&'a [f64]; 2],
    /// The model's friction torque, N·m: a change of friction is the third hypothesis.
    pub friction: [&'a [f64]; 2],
}

/// What the three fits made of a joint's window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Evidence {
    /// Σ r² over the window, N²·m².
    pub energy: f64,
    /// Misfit Σ (r − fit)² of the best torque step, N²·m².
    pub step_misfit: f64,
    /// Its onset: a sample of the window, none for a step older than the window.
    pub step_onset: Option<usize>,
    /// Misfit of the best gain change, N²·m².
    pub drive_misfit: f64,
    /// Misfit of the best friction change (a factor on the model's friction), N²·m².
    pub friction_misfit: f64,
    /// The best gain change δ.
    pub gain_change: f64,
}

impl Evidence {
    /// Fits the hypotheses to a window filtered by stages of K·T = `a`.
    pub fn weigh<'a>(w: Window<'a>, a: f64) -> Evidence {
        let n = [w.torque, w.friction]
            .iter()
            .flatten()
            .fold(w.r.len(), |n, x| n.min(x.len()));
        let r = &w.r[..n];
        let cut = |x: [&'a [f64]; 2]| (&x[0][..n], &x[1][..n]);
        let ones = vec![1.0; n];
        // A step p samples before the window lacks (bᵖ, bᵖ·(1 + a·p)) of the settled one.
        let b = 1.0 - a;
        let old = (0..OLD_ONSETS).map(|p| {
            let bp = b.powi(p as i32);
            (bp, bp * (1.0 + a * p as f64))
        });
        let step = best_gated(r, (&ones, &ones), a, old);
        let drive = best_gated(r, cut(w.torque), a, std::iter::empty());
        let friction = best_gated(r, cut(w.friction), a, std::iter::empty());
        Evidence {
            energy: r.iter().map(|x| x * x).sum(),
            step_misfit: step.misfit,
            step_onset: step.onset,
            drive_misfit: drive.misfit,
            friction_misfit: friction.misfit,
            gain_change: drive.size,
        }
    }

    /// Whether the joint's own drive explains the residual (see the module docs); `sigma`
    /// is the residual's noise, N·m.
    pub fn is_drive(&self, sigma: f64) -> bool {
        self.gain_change.abs() <= MAX_GAIN_CHANGE
            && self.drive_misfit <= (1.0 - EXPLAINED) * self.energy
            && better(self.drive_misfit, self.step_misfit, sigma)
            && better(self.drive_misfit, self.friction_misfit, sigma)
    }

    /// Whether a torque step explains the residual clearly better than the drive.
    pub fn is_contact(&self, sigma: f64) -> bool {
        better(self.step_misfit, self.drive_misfit, sigma)
    }
}

/// Whether a fit leaving `misfit` is clearly better than one leaving `other`.
fn better(misfit: f64, other: f64, sigma: f64) -> bool {
    misfit <= RATIO * other && other - misfit >= EXCESS * sigma * sigma
}

/// The best least-squares fit of one regressor.
#[derive(Clone, Copy, Debug)]
struct Fit {
    size: f64,
    misfit: f64,
    /// The onset, none for the ungated regressor.
    onset: Option<usize>,
}

/// Onsets before the window tried for a step, samples: by then its response through the
/// stages has settled onto the constant (within 5·10⁻⁴ at K·T = 0.02).
const OLD_ONSETS: usize = 500;

/// The best fit to `r` of one input through the stages (`first`, `second`: its response
/// since before the window), gated at any onset of the window or ungated; `old`: the
/// stages' states, before the window, of what the gated input lacks for onsets before it
/// (none: the ungated regressor only).
fn best_gated(
    r: &[f64],
    (first, second): (&[f64], &[f64]),
    a: f64,
    old: impl Iterator<Item = (f64, f64)>,
) -> Fit {
    let n = r.len();
    let b = 1.0 - a;
    let energy: f64 = r.iter().map(|x| x * x).sum();
    let mut best = Fit {
        size: 0.0,
        misfit: energy,
        onset: None,
    };
    let mut consider = |gr: f64, gg: f64, onset| {
        let size = if gg > 1e-12 { gr / gg } else { 0.0 };
        if energy - size * gr < best.misfit {
            best = Fit {
                size,
                misfit: energy - size * gr,
                onset,
            };
        }
    };
    // The regressor gated at o is the ungated one minus z_k = b^m·(s₂ + a·m·s₁),
    // m = k − o + 1, (s₁, s₂) the stages' state before o. From the end: the tails
    // Σ_{k≥o} r·s and s·s, A_x = Σ b^m·x_k and B_x = Σ m·b^m·x_k for x = r and x = s, and
    // C_p = Σ_{m=1}^{n−o} m^p·b^{2m}.
    let (mut rs, mut ss) = (0.0, 0.0);
    let (mut ar, mut br, mut a_s, mut bs) = (0.0, 0.0, 0.0, 0.0);
    let (mut c0, mut c1, mut c2) = (0.0, 0.0, 0.0);
    let c = b * b;
    let sums = |(s1, s2): (f64, f64), t: [f64; 9]| {
        let [rs, ss, ar, br, a_s, bs, c0, c1, c2] = t;
        let gr = rs - (s2 * ar + a * s1 * br);
        let zz = s2 * s2 * c0 + 2.0 * a * s1 * s2 * c1 + a * a * s1 * s1 * c2;
        (gr, ss - 2.0 * (s2 * a_s + a * s1 * bs) + zz)
    };
    for o in (0..n).rev() {
        let s = second[o];
        rs += r[o] * s;
        ss += s * s;
        (ar, br) = (b * (r[o] + ar), b * (r[o] + ar + br));
        (a_s, bs) = (b * (s + a_s), b * (s + a_s + bs));
        (c0, c1, c2) = (
            c * (1.0 + c0),
            c * (1.0 + c0 + c1),
            c * (1.0 + c2 + 2.0 * c1 + c0),
        );
        if o > 0 {
            let (gr, gg) = sums(
                (first[o - 1], second[o - 1]),
                [rs, ss, ar, br, a_s, bs, c0, c1, c2],
            );
            consider(gr, gg, Some(o));
        }
    }
    consider(rs, ss, None);
    for (p, state) in old.enumerate() {
        let (gr, gg) = sums(state, [rs, ss, ar, br, a_s, bs, c0, c1, c2]);
        consider(gr, gg, (p == 0).then_some(0));
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: f64 = 0.05;
    const N: usize = 300;

    /// Two first-order stages of K·T = `a` in series, started at rest: both outputs.
    fn stages(input: impl Iterator<Item = f64>, a: f64) -> (Vec<f64>, Vec<f64>) {
        let (mut first, mut second) = (0.0, 0.0);
        input
            .map(|x| {
                first += a * (x - first);
                second += a * (first - second);
                (first, second)
            })
            .unzip()
    }

    /// A motor torque of `mean` N·m swinging by ±`swing` with a period of 200 samples.
    fn torque(mean: f64, swing: f64) -> Vec<f64> {
        (0..N)
            .map(|k| mean + swing * (std::f64::consts::TAU * k as f64 / 200.0).sin())
            .collect()
    }

    /// Deterministic noise of standard deviation `sigma` N·m, low-passed like the residual
    /// (a linear congruential sequence through the stages).
    fn noise(sigma: f64, seed: u64) -> Vec<f64> {
        let mut x = seed;
        let white = (0..N).map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        });
        let low = stages(white, A).1;
        let rms = (low.iter().map(|v| v * v).sum::<f64>() / N as f64).sqrt();
        low.iter().map(|v| v * sigma / rms).collect()
    }

    fn plus(a: &[f64], b: &[f64]) -> Vec<f64> {
        a.iter().zip(b).map(|(x, y)| x + y).collect()
    }

    /// `input` from `onset` on (none: from the first sample), through the stages.
    fn gated(input: &[f64], onset: Option<usize>) -> Vec<f64> {
        let o = onset.unwrap_or(0);
        stages((0..N).map(|k| if k < o { 0.0 } else { input[k] }), A).1
    }

    /// The friction of a joint swinging with the torque's period, N·m: Coulomb 2, viscous 1.
    fn friction() -> Vec<f64> {
        (0..N)
            .map(|k| {
                let v = (std::f64::consts::TAU * k as f64 / 200.0).cos();
                2.0 * v.signum() + v
            })
            .collect()
    }

    fn weigh(r: &[f64], tau: &[f64]) -> Evidence {
        let torque = stages(tau.iter().copied(), A);
        let friction = stages(friction().into_iter(), A);
        let w = Window {
            r,
            torque: [&torque.0, &torque.1],
            friction: [&friction.0, &friction.1],
        };
        Evidence::weigh(w, A)
    }

    #[test]
    fn the_gated_fits_are_those_of_the_regressors_filtered_from_each_onset() {
        // Against the direct sums: every onset's regressor filtered from rest.
        let tau = torque(-60.0, 20.0);
        let r = plus(
            &gated(&tau.iter().map(|t| 0.1 * t).collect::<Vec<_>>(), Some(77)),
            &noise(0.5, 9),
        );
        let (first, second) = stages(tau.iter().copied(), A);
        let fast = best_gated(&r, (&first, &second), A, std::iter::empty());
        let energy: f64 = r.iter().map(|x| x * x).sum();
        let direct = (1..N)
            .map(|o| {
                let g = gated(&tau, Some(o));
                let (gr, gg) = (0..N).fold((0.0, 0.0), |(gr, gg), k| {
                    (gr + g[k] * r[k], gg + g[k] * g[k])
                });
                (energy - gr * gr / gg, o)
            })
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .unwrap();
        assert_eq!(fast.onset, Some(direct.1));
        assert!(
            (fast.misfit - direct.0).abs() <= 1e-9 * energy,
            "{fast:?} {direct:?}"
        );
        assert!((fast.size - 0.1).abs() < 0.01, "{fast:?}");
    }

    #[test]
    fn a_gain_change_is_the_drive_and_its_size_is_found() {
        let tau = torque(-60.0, 10.0);
        // −25 % from sample 100 on, and from before the window; 0.5 N·m of noise.
        for onset in [Some(100), None] {
            let delta: Vec<f64> = tau.iter().map(|t| -0.25 * t).collect();
            for seed in 1..=5 {
                let r = plus(&gated(&delta, onset), &noise(0.5, seed));
                let e = weigh(&r, &tau);
                assert!(e.is_drive(0.5) && !e.is_contact(0.5), "{onset:?}: {e:?}");
                assert!((e.gain_change + 0.25).abs() <= 0.02, "{onset:?}: {e:?}");
            }
        }
    }

    #[test]
    fn a_torque_step_is_a_contact_whatever_the_current_does() {
        let tau = torque(-60.0, 10.0);
        for (size, onset) in [(-15.0, 100), (15.0, 250), (40.0, 280)] {
            for seed in 1..=5 {
                let r = plus(&gated(&vec![size; N], Some(onset)), &noise(0.5, seed));
                let e = weigh(&r, &tau);
                assert!(!e.is_drive(0.5), "{size} at {onset}: {e:?}");
                let near = e.step_onset.is_some_and(|o| o.abs_diff(onset) <= 5);
                assert!(near, "{size} at {onset}: {e:?}");
            }
        }
        // A contact struck before the window, its response still rising in it, against a
        // torque the controller lowered to answer it.
        let rising = stages(std::iter::repeat_n(40.0, N + 150), A).1[150..].to_vec();
        let answered: Vec<f64> = tau.iter().map(|t| t - 40.0).collect();
        let e = weigh(&plus(&rising, &noise(0.5, 5)), &answered);
        assert!(!e.is_drive(0.5) && e.is_contact(0.5), "{e:?}");
        // The controller answers a contact with current against it, which then follows the
        // contact's torque (r ≈ −τ_m): still a contact.
        let answering: Vec<f64> = (0..N)
            .map(|k| 5.0 + 25.0 * (1.0 - (-((k.max(200) - 200) as f64) / 30.0).exp()))
            .collect();
        let r = plus(&gated(&vec![-25.0; N], Some(200)), &noise(0.5, 7));
        let e = weigh(&r, &answering);
        assert!(!e.is_drive(0.5) && e.is_contact(0.5), "{e:?}");
    }

    #[test]
    fn a_gain_change_under_a_steady_torque_is_neither_told() {
        // 60 N·m held: δ·τ_m is a step like a contact's. Neither is clearly the better.
        let tau = torque(-60.0, 0.0);
        let r = plus(&gated(&vec![15.0; N], Some(100)), &noise(0.5, 3));
        let e = weigh(&r, &tau);
        assert!(!e.is_drive(0.5) && !e.is_contact(0.5), "{e:?}");
        assert!((e.gain_change + 0.25).abs() < 0.01, "{e:?}");
    }

    #[test]
    fn noise_alone_a_gain_too_large_or_an_empty_window_is_no_drive() {
        let tau = torque(-60.0, 10.0);
        let e = weigh(&noise(0.5, 1), &tau);
        assert!(!e.is_drive(0.5), "{e:?}");
        // The residual follows the torque, at −0.8 times it: no weak drive does that.
        let delta: Vec<f64> = tau.iter().map(|t| -0.8 * t).collect();
        let r = plus(&gated(&delta, None), &noise(0.5, 2));
        let e = weigh(&r, &tau);
        assert!(
            !e.is_drive(0.5) && (e.gain_change + 0.8).abs() < 0.01,
            "{e:?}"
        );
        let e = weigh(&[], &tau);
        assert!(!e.is_drive(0.5) && !e.is_contact(0.5), "{e:?}");
    }
}

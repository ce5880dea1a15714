//! Zero-phase low-pass filtering and differentiation of sampled signals.
//!
//! A second-order Butterworth section (bilinear transform) run forward and then backward:
//! zero phase, fourth-order magnitude roll-off, the cut-off's gain 1/2 (two passes of
//! 1/√2). Edges are padded by odd reflection and the filter starts in its steady state, so
//! a run that starts and ends at rest has no edge transient.

/// A second-order low-pass section y = b·x − a·y (a0 = 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Butterworth {
    b: [f64; 3],
    a: [f64; 2],
}

impl Butterworth {
    /// A low-pass with cut-off `cutoff_hz` at sample rate `rate_hz` (0 < cutoff < rate/2).
    pub fn low_pass(cutoff_hz: f64, rate_hz: f64) -> Option<Butterworth> {
        if !(cutoff_hz > 0.0 && rate_hz > 0.0 && cutoff_hz < rate_hz / 2.0) {
            return None;
        }
        let k = (std::f64::consts::PI * cutoff_hz / rate_hz).tan();
        let s2 = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + s2 * k + k * k);
        let b0 = k * k * norm;
        Some(Butterworth {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - s2 * k + k * k) * norm],
        })
    }

    /// One pass (direct form II transposed) starting in the steady state of `x[0]`.
    fn pass(&self, x: &mut [f64]) {
        let Some(&x0) = x.first() else { return };
        let (b, a) = (self.b, self.a);
        let mut z1 = (b[1] + b[2] - a[0] - a[1]) * x0;
        let mut z2 = (b[2] - a[1]) * x0;
        for v in x.iter_mut() {
            let input = *v;
            let y = b[0] * input + z1;
            z1 = b[1] * input - a[0] * y + z2;
            z2 = b[2] * input - a[1] * y;
            *v = y;
        }
    }

    /// Forward–backward filtering of `x` with `pad` samples of odd reflection each side.
    pub fn filtfilt(&self, x: &[f64], pad: usize) -> Vec<f64> {
        let n = x.len();
        if n < 2 {
            return x.to_vec();
        }
        let pad = pad.min(n - 1);
        let mut ext = Vec::with_capacity(n + 2 * pad);
        ext.extend((1..=pad).rev().map(|i| 2.0 * x[0] - x[i]));
        ext.extend_from_slice(x);
        ext.extend((1..=pad).map(|i| 2.0 * x[n - 1] - x[n - 1 - i]));
        self.pass(&mut ext);
        ext.reverse();
        self.pass(&mut ext);
        ext.reverse();
        ext[pad..pad + n].to_vec()
    }
}

/// Equivalent noise bandwidth of [`Butterworth::filtfilt`] at cut-off `cutoff_hz`, Hz: the
/// two passes give |H|⁴ = 1/(1 + (f/f_c)⁴)², whose integral over f is 3π/(8√2)·f_c.
pub fn noise_bandwidth(cutoff_hz: f64) -> f64 {
    3.0 * std::f64::consts::PI / (8.0 * std::f64::consts::SQRT_2) * cutoff_hz
}

/// Central first and second differences of `x` sampled every `dt` (one-sided at the ends).
pub fn derivatives(x: &[f64], dt: f64) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let mut d1 = vec![0.0; n];
    let mut d2 = vec![0.0; n];
    if n < 3 {
        return (d1, d2);
    }
    for i in 1..n - 1 {
        d1[i] = (x[i + 1] - x[i - 1]) / (2.0 * dt);
        d2[i] = (x[i + 1] - 2.0 * x[i] + x[i - 1]) / (dt * dt);
    }
    (d1[0], d2[0]) = (d1[1], d2[1]);
    (d1[n - 1], d2[n - 1]) = (d1[n - 2], d2[n - 2]);
    (d1, d2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passes_slow_signals_and_removes_fast_ones() {
        let f = Butterworth::low_pass(10.0, 1000.0).unwrap();
        let t: Vec<f64> = (0..4000).map(|i| i as f64 * 1e-3).collect();
        let slow: Vec<f64> = t
            .iter()
            .map(|t| (std::f64::consts::TAU * t).sin())
            .collect();
        let fast: Vec<f64> = t
            .iter()
            .map(|t| (std::f64::consts::TAU * 200.0 * t).sin())
            .collect();
        let mixed: Vec<f64> = slow.iter().zip(&fast).map(|(a, b)| a + b).collect();
        let out = f.filtfilt(&mixed, 300);
        // Zero phase: the 1 Hz sine comes through with no lag and a gain of 1 − 1e-4.
        let err = out[500..3500]
            .iter()
            .zip(&slow[500..3500])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-3, "{err}");
        // A constant stays exactly constant (steady-state start, odd reflection).
        let flat = f.filtfilt(&[2.5; 100], 50);
        assert!(flat.iter().all(|v| (v - 2.5).abs() < 1e-12));
        assert!(Butterworth::low_pass(600.0, 1000.0).is_none());
    }

    #[test]
    fn differences_of_a_parabola_are_exact() {
        let x: Vec<f64> = (0..10).map(|i| 3.0 * (i as f64 * 0.1).powi(2)).collect();
        let (d1, d2) = derivatives(&x, 0.1);
        assert!((d1[5] - 6.0 * 0.5).abs() < 1e-9);
        assert!(d2[1..9].iter().all(|a| (a - 6.0).abs() < 1e-9));
    }
}

//! The two-variable problems of one stage, solved exactly without an LP solver.
//!
//! With x fixed every row α·u + β·x ≤ γ bounds u from one side: u ≤ (γ − β·x)/α for α > 0,
//! u ≥ (γ − β·x)/α for α < 0. So the admissible u is [L(x), U(x)], U the minimum of the
//! upper lines (concave), L the maximum of the lower ones (convex), and the admissible x form
//! the interval {x : φ(x) = U(x) − L(x) ≥ 0} (φ concave).

use crate::stage::Row;

/// A line u = p − r·x.
#[derive(Clone, Copy, Debug)]
struct Line {
    p: f64,
    r: f64,
}

impl Line {
    fn at(self, x: f64) -> f64 {
        self.p - self.r * x
    }
}

/// The u-bounds and x-bounds of one stage.
#[derive(Clone, Debug, Default)]
pub(crate) struct StageLp {
    upper: Vec<Line>,
    lower: Vec<Line>,
    x_lo: f64,
    x_hi: f64,
}

impl StageLp {
    /// Empties the problem and sets the x range [0, x_hi].
    pub fn reset(&mut self, x_hi: f64) {
        self.upper.clear();
        self.lower.clear();
        self.x_lo = 0.0;
        self.x_hi = x_hi;
    }

    /// Adds α·u + β·x ≤ γ.
    pub fn add(&mut self, row: Row) {
        let Row { alpha, beta, gamma } = row;
        if alpha == 0.0 {
            // A bound on x alone: β·x ≤ γ.
            if beta > 0.0 {
                self.x_hi = self.x_hi.min(gamma / beta);
            } else if beta < 0.0 {
                self.x_lo = self.x_lo.max(gamma / beta);
            } else if gamma < 0.0 {
                self.x_hi = f64::NEG_INFINITY;
            }
            return;
        }
        let line = Line {
            p: gamma / alpha,
            r: beta / alpha,
        };
        if alpha > 0.0 {
            self.upper.push(line);
        } else {
            self.lower.push(line);
        }
    }

    /// Adds lo ≤ x + 2Δ·u ≤ hi: the next state must lie in [lo, hi].
    pub fn add_next(&mut self, two_delta: f64, (lo, hi): (f64, f64)) {
        let r = 1.0 / two_delta;
        self.upper.push(Line { p: hi * r, r });
        self.lower.push(Line { p: lo * r, r });
    }

    /// U(x) and the slope dU/dx of its active line.
    fn u_max_slope(&self, x: f64) -> (f64, f64) {
        self.upper.iter().fold((f64::INFINITY, 0.0), |(v, s), l| {
            let w = l.at(x);
            if w < v { (w, -l.r) } else { (v, s) }
        })
    }

    /// L(x) and the slope dL/dx of its active line.
    fn u_min_slope(&self, x: f64) -> (f64, f64) {
        self.lower
            .iter()
            .fold((f64::NEG_INFINITY, 0.0), |(v, s), l| {
                let w = l.at(x);
                if w > v { (w, -l.r) } else { (v, s) }
            })
    }

    /// The admissible u interval [L(x), U(x)] at x as (U, L); U is the greedy control.
    pub fn u_bounds(&self, x: f64) -> (f64, f64) {
        (self.u_max_slope(x).0, self.u_min_slope(x).0)
    }

    /// φ(x) = U(x) − L(x) and a supergradient.
    fn phi(&self, x: f64) -> (f64, f64) {
        let (u, su) = self.u_max_slope(x);
        let (l, sl) = self.u_min_slope(x);
        (u - l, su - sl)
    }

    /// The admissible x interval, `None` if empty.
    pub fn x_range(&self) -> Option<(f64, f64)> {
        let (lo, hi) = (self.x_lo, self.x_hi);
        if lo.is_nan() || hi.is_nan() || lo > hi {
            return None;
        }
        if self.phi(lo).0 < 0.0 {
            return self.x_range_pairwise();
        }
        if self.phi(hi).0 >= 0.0 {
            return Some((lo, hi));
        }
        Some((lo, self.right_root(lo, hi)))
    }

    /// The root of φ in (feasible, infeasible): Newton from the infeasible side, which for a
    /// concave φ stays on that side (the tangent lies above φ) and ends on the root's linear
    /// piece in finitely many steps; bisection when a step leaves the bracket.
    fn right_root(&self, mut feasible: f64, mut infeasible: f64) -> f64 {
        for _ in 0..200 {
            let (v, slope) = self.phi(infeasible);
            let newton = infeasible - v / slope;
            if slope < 0.0 && infeasible - newton <= 1e-12 * infeasible {
                // Newton has reached the root up to rounding: step just inside it.
                let inside = infeasible * (1.0 - 1e-12);
                if inside > feasible && self.phi(inside).0 >= 0.0 {
                    return inside;
                }
            }
            let from_newton = slope < 0.0 && newton > feasible && newton < infeasible;
            let next = if from_newton {
                newton
            } else {
                0.5 * (feasible + infeasible)
            };
            if self.phi(next).0 >= 0.0 {
                feasible = next;
                if from_newton {
                    break;
                }
            } else {
                infeasible = next;
            }
            if infeasible - feasible <= 1e-13 * infeasible.abs() {
                break;
            }
        }
        feasible
    }

    /// Exact interval by pairs: L_p(x) ≤ U_q(x) for every lower p and upper q.
    fn x_range_pairwise(&self) -> Option<(f64, f64)> {
        let (mut lo, mut hi) = (self.x_lo, self.x_hi);
        for up in &self.upper {
            for low in &self.lower {
                // p_l − r_l x ≤ p_u − r_u x  ⇔  (r_u − r_l)·x ≤ p_u − p_l.
                let (d, e) = (up.r - low.r, up.p - low.p);
                if d > 0.0 {
                    hi = hi.min(e / d);
                } else if d < 0.0 {
                    lo = lo.max(e / d);
                } else if e < 0.0 {
                    return None;
                }
            }
        }
        (lo <= hi).then_some((lo, hi))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::{Rng, SeedableRng};

    #[test]
    fn newton_interval_matches_the_pairwise_enumeration_and_a_dense_scan() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut unit = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let mut checked = 0;
        for _ in 0..2000 {
            let mut lp = StageLp::default();
            lp.reset(10.0);
            // Rows feasible at (u, x) = (0, 0) (γ > 0), like a stage that can hold still.
            for _ in 0..12 {
                lp.add(Row {
                    alpha: 4.0 * unit() - 2.0,
                    beta: 4.0 * unit() - 2.0,
                    gamma: 0.1 + 3.0 * unit(),
                });
            }
            lp.add_next(0.2, (0.0, 5.0 * unit()));
            let Some((lo, hi)) = lp.x_range() else {
                panic!("(0, 0) is admissible")
            };
            let (plo, phi) = lp.x_range_pairwise().expect("same problem");
            assert!(
                (lo - plo).abs() < 1e-9 && (hi - phi).abs() < 1e-9,
                "{lo} {hi} vs {plo} {phi}"
            );
            for k in 0..=200 {
                let x = 10.0 * k as f64 / 200.0;
                let (u, l) = lp.u_bounds(x);
                let inside = x >= lo && x <= hi;
                if (x - hi).abs() > 1e-6 {
                    assert_eq!(u >= l, inside, "x = {x}, K = [{lo}, {hi}]");
                }
            }
            checked += usize::from(hi < 10.0);
        }
        assert!(checked > 100, "the upper end binds often enough: {checked}");
    }
}

//! Weighted linear least squares with faer: y ≈ A·x with rows in groups (one group per
//! joint) of unknown noise level.
//!
//! Two passes: ordinary least squares gives each group's residual σ_g; the rows are then
//! weighted by 1/σ_g and solved again. Each solve scales A's columns to unit norm and takes
//! the thin SVD: x = V·Σ⁻¹·Uᵀ·y, covariance σ²·V·Σ⁻²·Vᵀ (σ² the weighted residual variance,
//! ≈ 1), rank = singular values above max(n, p)·ε·σ_max, condition number σ_max/σ_min of
//! the scaled, weighted matrix.

use anyhow::{bail, ensure};
use faer::Mat;

/// Condition number above which the problem is refused as numerically rank deficient.
pub const MAX_CONDITION: f64 = 1e8;

/// A solved least-squares problem.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// Estimates.
    pub x: Vec<f64>,
    /// Standard errors of the estimates.
    pub std_err: Vec<f64>,
    /// Covariance of the estimates, row-major p × p (its diagonal is `std_err`²).
    pub covariance: Vec<f64>,
    /// Numerical rank of the scaled, weighted matrix.
    pub rank: usize,
    /// Its condition number.
    pub condition: f64,
    /// Residual RMS per group after the weighted fit (in the units of y).
    pub group_rms: Vec<f64>,
    /// Rows per group.
    pub group_rows: Vec<usize>,
}

/// The least-squares problem: rows of A (each `cols` long), y, and each row's group.
#[derive(Clone, Debug, Default)]
pub struct Problem {
    cols: usize,
    a: Vec<f64>,
    y: Vec<f64>,
    group: Vec<usize>,
}

impl Problem {
    /// An empty problem with `cols` unknowns.
    pub fn new(cols: usize) -> Problem {
        Problem {
            cols,
            ..Problem::default()
        }
    }

    /// Adds one row.
    pub fn push(&mut self, row: &[f64], y: f64, group: usize) {
        debug_assert_eq!(row.len(), self.cols);
        self.a.extend_from_slice(row);
        self.y.push(y);
        self.group.push(group);
    }

    /// RMS of each column over the rows (the torque one unit of the parameter makes).
    pub fn column_rms(&self) -> Vec<f64> {
        let n = self.rows().max(1) as f64;
        let mut ss = vec![0.0; self.cols];
        for row in self.a.chunks_exact(self.cols.max(1)) {
            for (s, v) in ss.iter_mut().zip(row) {
                *s += v * v;
            }
        }
        ss.iter().map(|s| (s / n).sqrt()).collect()
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.y.len()
    }

    /// The two-pass weighted solve. `names` label the columns in errors.
    pub fn solve(&self, names: &[String]) -> anyhow::Result<Solution> {
        let (n, p) = (self.rows(), self.cols);
        ensure!(
            n >= 2 * p,
            "{n} usable samples for {p} parameters: the runs are too short or too slow"
        );
        let groups = self.group.iter().copied().max().map_or(0, |g| g + 1);
        let ols = self.weighted(&vec![1.0; groups], names)?;
        let sigma: Vec<f64> = ols
            .group_rms
            .iter()
            .map(|s| if *s > 0.0 { *s } else { 1.0 })
            .collect();
        let weights: Vec<f64> = sigma.iter().map(|s| 1.0 / s).collect();
        self.weighted(&weights, names)
    }

    fn weighted(&self, weights: &[f64], names: &[String]) -> anyhow::Result<Solution> {
        let (n, p) = (self.rows(), self.cols);
        let w = |i: usize| weights[self.group[i]];
        let mut scale = vec![0.0; p];
        for i in 0..n {
            for (c, s) in scale.iter_mut().enumerate() {
                *s += (w(i) * self.a[i * p + c]).powi(2);
            }
        }
        for (c, s) in scale.iter_mut().enumerate() {
            *s = s.sqrt();
            if !(s.is_finite() && *s > 0.0) {
                bail!(
                    "parameter {} is not excited by the runs (its regressor column is zero)",
                    names.get(c).map_or("?", |s| s.as_str())
                );
            }
        }
        let a = Mat::from_fn(n, p, |i, c| w(i) * self.a[i * p + c] / scale[c]);
        let svd = a
            .thin_svd()
            .map_err(|e| anyhow::anyhow!("SVD did not converge: {e:?}"))?;
        let (u, v) = (svd.U(), svd.V());
        let s: Vec<f64> = (0..p).map(|k| svd.S().column_vector()[k]).collect();
        let smax = s.iter().copied().fold(0.0, f64::max);
        let tol = n.max(p) as f64 * f64::EPSILON * smax;
        let rank = s.iter().filter(|x| **x > tol).count();
        let smin = s.iter().copied().fold(f64::INFINITY, f64::min);
        let condition = if smin > 0.0 {
            smax / smin
        } else {
            f64::INFINITY
        };
        refuse_deficient(&s, v, names, rank, condition)?;
        // x_scaled = V Σ⁻¹ Uᵀ (w·y).
        let mut uty = vec![0.0; p];
        for i in 0..n {
            let wy = w(i) * self.y[i];
            for (k, acc) in uty.iter_mut().enumerate() {
                *acc += u[(i, k)] * wy;
            }
        }
        let xs: Vec<f64> = (0..p)
            .map(|c| (0..p).map(|k| v[(c, k)] * uty[k] / s[k]).sum())
            .collect();
        let x: Vec<f64> = xs.iter().zip(&scale).map(|(x, s)| x / s).collect();
        let groups = weights.len();
        let (mut rss_w, mut group_ss, mut group_rows) = (0.0, vec![0.0; groups], vec![0; groups]);
        for i in 0..n {
            let pred: f64 = (0..p).map(|c| self.a[i * p + c] * x[c]).sum();
            let r = self.y[i] - pred;
            rss_w += (w(i) * r).powi(2);
            group_ss[self.group[i]] += r * r;
            group_rows[self.group[i]] += 1;
        }
        let sigma2 = rss_w / (n - p) as f64;
        // σ²·V·Σ⁻²·Vᵀ in the scaled unknowns, then back to the unscaled ones.
        let mut covariance = vec![0.0; p * p];
        for c in 0..p {
            for d in 0..p {
                let vsv: f64 = (0..p).map(|k| v[(c, k)] * v[(d, k)] / (s[k] * s[k])).sum();
                covariance[c * p + d] = sigma2 * vsv / (scale[c] * scale[d]);
            }
        }
        let std_err = (0..p).map(|c| covariance[c * p + c].sqrt()).collect();
        let group_rms = group_ss
            .iter()
            .zip(&group_rows)
            .map(|(ss, m)| if *m > 0 { (ss / *m as f64).sqrt() } else { 0.0 })
            .collect();
        Ok(Solution {
            x,
            std_err,
            covariance,
            rank,
            condition,
            group_rms,
            group_rows,
        })
    }
}

/// Refuses a rank-deficient or badly conditioned problem, naming the parameters of its
/// weakest direction.
fn refuse_deficient(
    s: &[f64],
    v: faer::MatRef<'_, f64>,
    names: &[String],
    rank: usize,
    condition: f64,
) -> anyhow::Result<()> {
    let p = s.len();
    if rank < p || condition > MAX_CONDITION {
        let k = (0..p).min_by(|&i, &j| s[i].total_cmp(&s[j])).unwrap_or(0);
        let mut involved: Vec<(f64, usize)> = (0..p).map(|c| (v[(c, k)].abs(), c)).collect();
        involved.sort_by(|x, y| y.0.total_cmp(&x.0));
        let list: Vec<&str> = involved
            .iter()
            .take(3)
            .map(|(_, c)| names.get(*c).map_or("?", |s| s.as_str()))
            .collect();
        bail!(
            "rank deficient: rank {rank} of {p}, condition number {condition:.3e}; the runs \
             do not separate {}",
            list.join(", ")
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(p: usize) -> Vec<String> {
        (0..p).map(|i| format!("x{i}")).collect()
    }

    #[test]
    fn recovers_known_parameters_with_honest_errors() {
        // y = 2·a − 3·b + 0.5·c over badly scaled columns, two groups with noise 0.01 and 0.1.
        let truth = [2.0, -3.0, 0.5];
        let mut prob = Problem::new(3);
        let mut seed = 1u64;
        let mut noise = || {
            // Sum of uniforms: roughly normal, σ = 1.
            (0..12)
                .map(|_| {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (seed >> 11) as f64 / (1u64 << 53) as f64
                })
                .sum::<f64>()
                - 6.0
        };
        for i in 0..4000 {
            let t = i as f64 * 0.01;
            let row = [t.sin() * 1e3, t.cos(), (3.0 * t).sin() * 1e-2];
            let g = i % 2;
            let sigma = [0.01, 0.1][g];
            let y: f64 = row.iter().zip(truth).map(|(a, b)| a * b).sum::<f64>() + sigma * noise();
            prob.push(&row, y, g);
        }
        let sol = prob.solve(&names(3)).unwrap();
        assert_eq!(sol.rank, 3);
        for c in 0..3 {
            let z = (sol.x[c] - truth[c]) / sol.std_err[c];
            assert!(z.abs() < 4.0, "x{c} = {} ± {}", sol.x[c], sol.std_err[c]);
        }
        assert!(
            (sol.group_rms[0] - 0.01).abs() < 0.002,
            "{:?}",
            sol.group_rms
        );
        assert!((sol.group_rms[1] - 0.1).abs() < 0.02, "{:?}", sol.group_rms);
        assert!(sol.condition.is_finite());
    }

    #[test]
    fn covariance_is_the_scaled_inverse_normal_matrix() {
        // Two correlated columns, one group: the correlation of the estimates is that of
        // (AᵀA)⁻¹ whatever the noise level, and the diagonal is the squared standard errors.
        let mut prob = Problem::new(2);
        let mut ata = nalgebra::Matrix2::zeros();
        for i in 0..500 {
            let t = i as f64 * 0.02;
            let row = [t.sin(), t.sin() + 0.3 * (2.0 * t).cos()];
            let wobble = 0.01 * (7.3 * t).sin();
            prob.push(&row, row[0] - 2.0 * row[1] + wobble, 0);
            let r = nalgebra::Vector2::new(row[0], row[1]);
            ata += r * r.transpose();
        }
        let sol = prob.solve(&names(2)).unwrap();
        let inv = ata.try_inverse().unwrap();
        let want = inv[(0, 1)] / (inv[(0, 0)] * inv[(1, 1)]).sqrt();
        let got = sol.covariance[1] / (sol.std_err[0] * sol.std_err[1]);
        assert!((got - want).abs() < 1e-9, "correlation {got} vs {want}");
        assert!(want.abs() > 0.5, "the columns are correlated: {want}");
        assert_eq!(sol.covariance[1], sol.covariance[2]);
        for c in 0..2 {
            assert!((sol.covariance[c * 3] - sol.std_err[c].powi(2)).abs() < 1e-15);
        }
    }

    #[test]
    fn refuses_dependent_or_missing_columns() {
        let mut prob = Problem::new(3);
        for i in 0..100 {
            let t = i as f64;
            prob.push(&[t, 2.0 * t, 1.0], t, 0);
        }
        let err = prob.solve(&names(3)).unwrap_err().to_string();
        assert!(err.contains("rank deficient"), "{err}");
        assert!(err.contains("x0") && err.contains("x1"), "{err}");
        let mut zero = Problem::new(2);
        for i in 0..100 {
            zero.push(&[i as f64, 0.0], 1.0, 0);
        }
        assert!(
            zero.solve(&names(2))
                .unwrap_err()
                .to_string()
                .contains("x1")
        );
        let mut short = Problem::new(2);
        short.push(&[1.0, 0.0], 1.0, 0);
        assert!(
            short
                .solve(&names(2))
                .unwrap_err()
                .to_string()
                .contains("too short")
        );
    }
}

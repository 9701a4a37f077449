//! SR_W and SR (Wang et al. 2020): correct a reward to `phi[label]` with
//! `phi = C^-1 R`, where `C` is the confusion matrix between true and observed
//! bins and `R` the value of each bin. SR_W is given `C`; SR estimates it by
//! majority vote over discretized state-action keys.

use std::collections::HashMap;

use super::labels::Discretization;
use super::linalg::solve_in_place;
use crate::critic::config::BinValue;
use crate::critic::error::{invalid, InvalidArgument};

/// Checks that `c` is `n x n`, finite, non-negative, rows summing to 1, invertible.
pub(crate) fn validate_matrix(c: &[Vec<f64>], n: usize) -> Result<(), InvalidArgument> {
    const TOL: f64 = 1e-6;
    if c.len() != n {
        return Err(invalid("confusion_matrix", format!("expected {n} rows (n_bins), got {}", c.len())));
    }
    for (i, row) in c.iter().enumerate() {
        if row.len() != n {
            return Err(invalid(format!("confusion_matrix[{i}]"), format!("expected {n} entries, got {}", row.len())));
        }
        if let Some(j) = row.iter().position(|v| !v.is_finite() || *v < -TOL) {
            return Err(invalid(
                format!("confusion_matrix[{i}][{j}]"),
                format!("entries must be finite and >= 0, got {}", row[j]),
            ));
        }
        let sum: f64 = row.iter().sum();
        if (sum - 1.0).abs() > TOL {
            return Err(invalid(format!("confusion_matrix[{i}]"), format!("row must sum to 1 (row-stochastic), sums to {sum}")));
        }
    }
    if invert(c).is_none() {
        return Err(invalid("confusion_matrix", "matrix is singular (not invertible)"));
    }
    Ok(())
}

/// The inverse of `c`; `None` if it is singular (a pivot below 1e-10).
fn invert(c: &[Vec<f64>]) -> Option<Vec<Vec<f64>>> {
    let n = c.len();
    let mut inv: Vec<f64> = (0..n * n).map(|i| if i / n == i % n { 1.0 } else { 0.0 }).collect();
    solve_in_place(c.iter().flatten().copied().collect(), n, &mut inv, n, 1e-10)
        .then(|| inv.chunks(n).map(<[f64]>::to_vec).collect())
}

/// `phi = C^-1 R`, or `None` when `C` is singular.
fn phi(c: &[Vec<f64>], disc: &Discretization, value: BinValue) -> Option<Vec<f64>> {
    let inv = invert(c)?;
    let r: Vec<f64> = (0..disc.n)
        .map(|k| match value {
            BinValue::Center => disc.center(k),
            BinValue::UpperEdge => disc.upper_edge(k),
        })
        .collect();
    Some(inv.iter().map(|row| row.iter().zip(&r).map(|(a, b)| a * b).sum()).collect())
}

/// The corrector of SR_W and SR.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfusionCorrector {
    pub(crate) disc: Discretization,
    pub(crate) bin_value: BinValue,
    /// SR: the grid step of the keys, and label counts per key.
    pub(crate) estimate: Option<KeyCounts>,
    /// The matrix in use (given, or the latest estimate).
    pub(crate) matrix: Vec<Vec<f64>>,
    pub(crate) phi: Vec<f64>,
}

/// SR's majority-vote data: observed label counts per discretized key.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyCounts {
    pub step: f32,
    pub counts: HashMap<Vec<i64>, Vec<u64>>,
}

impl ConfusionCorrector {
    /// SR_W with a validated matrix.
    pub fn known(disc: Discretization, matrix: Vec<Vec<f64>>, bin_value: BinValue) -> Self {
        let phi = phi(&matrix, &disc, bin_value).expect("validated matrix is invertible");
        ConfusionCorrector { disc, bin_value, estimate: None, matrix, phi }
    }

    /// SR: starts from the identity matrix until data arrives.
    pub fn estimated(disc: Discretization, key_step: f32, bin_value: BinValue) -> Self {
        let n = disc.n as usize;
        let identity = (0..n).map(|i| (0..n).map(|j| if i == j { 1.0 } else { 0.0 }).collect()).collect();
        let mut c = ConfusionCorrector::known(disc, identity, bin_value);
        c.estimate = Some(KeyCounts { step: key_step, counts: HashMap::new() });
        c
    }

    /// A training round: SR adds the samples to its counts and re-estimates `C`.
    /// (SR_W has nothing to learn.)
    pub fn fit(&mut self, x: &[f32], rewards: &[f32]) {
        let Some(est) = &mut self.estimate else { return };
        let n = self.disc.n as usize;
        let d = x.len() / rewards.len();
        for (row, &r) in x.chunks_exact(d).zip(rewards) {
            let key: Vec<i64> = row.iter().map(|v| (v / est.step).round() as i64).collect();
            est.counts.entry(key).or_insert_with(|| vec![0; n])[self.disc.target(r) as usize] += 1;
        }
        let mut c = vec![vec![0.0f64; n]; n];
        for counts in est.counts.values() {
            // The most frequent label of a key is taken as its true bin (lowest on ties).
            let truth = (0..n).fold(0, |best, j| if counts[j] > counts[best] { j } else { best });
            for (j, &k) in counts.iter().enumerate() {
                c[truth][j] += k as f64;
            }
        }
        for (i, row) in c.iter_mut().enumerate() {
            let sum: f64 = row.iter().sum();
            if sum == 0.0 {
                row[i] = 1.0; // no key has bin i as its mode: assume no confusion
            } else {
                row.iter_mut().for_each(|v| *v /= sum);
            }
        }
        // A singular estimate keeps the previous phi (it cannot be inverted).
        if let Some(phi) = phi(&c, &self.disc, self.bin_value) {
            self.phi = phi;
            self.matrix = c;
        }
    }

    pub fn correct(&self, rewards: &[f32]) -> Vec<f32> {
        rewards.iter().map(|&r| self.phi[self.disc.target(r) as usize] as f32).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_matrices() {
        let ok = vec![vec![0.9, 0.1], vec![0.2, 0.8]];
        assert!(validate_matrix(&ok, 2).is_ok());
        assert_eq!(validate_matrix(&ok, 3).unwrap_err().field, "confusion_matrix");
        let not_stochastic = vec![vec![0.9, 0.2], vec![0.2, 0.8]];
        assert_eq!(validate_matrix(&not_stochastic, 2).unwrap_err().field, "confusion_matrix[0]");
        let negative = vec![vec![1.1, -0.1], vec![0.2, 0.8]];
        assert_eq!(validate_matrix(&negative, 2).unwrap_err().field, "confusion_matrix[0][1]");
        let singular = vec![vec![0.5, 0.5], vec![0.5, 0.5]];
        let e = validate_matrix(&singular, 2).unwrap_err();
        assert!(e.reason.contains("singular"), "{e}");
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn inverse_is_inverse() {
        let c = vec![vec![0.7, 0.2, 0.1], vec![0.1, 0.8, 0.1], vec![0.3, 0.0, 0.7]];
        let inv = invert(&c).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| c[i][k] * inv[k][j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }
}

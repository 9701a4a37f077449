//! Discretization of rewards into bins and the label-shift correction.

use serde::{Deserialize, Serialize};

/// `(lo, hi, n)`: `n` bins of width `(hi - lo) / n`. The range is closed at the
/// top: `r = hi` belongs to the last bin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Discretization {
    pub lo: f32,
    pub hi: f32,
    pub n: u32,
}

impl Discretization {
    pub fn new(lo: f32, hi: f32, n: u32) -> Self {
        debug_assert!(lo < hi && n >= 1);
        Discretization { lo, hi, n }
    }

    /// Bin width `l`, in f64 so labels of f32 rewards are exact where they can be.
    pub fn width(&self) -> f64 {
        (self.hi as f64 - self.lo as f64) / self.n as f64
    }

    /// Unclipped label `floor((r - lo) / l)`, with `r = hi` in bin `n - 1`.
    pub fn label(&self, r: f32) -> i64 {
        if r == self.hi {
            return self.n as i64 - 1;
        }
        ((r as f64 - self.lo as f64) / self.width()).floor() as i64
    }

    /// The training target: the label clipped to `[0, n - 1]`.
    pub fn target(&self, r: f32) -> u32 {
        self.label(r).clamp(0, self.n as i64 - 1) as u32
    }

    /// Moves `r` to bin `predicted` at the same offset inside the bin:
    /// `r + l * (predicted - label(r))`. Outliers beyond the range come back inside.
    pub fn shift(&self, r: f32, predicted: u32) -> f32 {
        self.shift_from(r, self.label(r), predicted)
    }

    /// Moves `r`, taken to be in bin `from`, to bin `to`: `r + l * (to - from)`.
    pub fn shift_from(&self, r: f32, from: i64, to: u32) -> f32 {
        let delta = to as i64 - from;
        (r as f64 + self.width() * delta as f64) as f32
    }

    /// Centre of bin `k`.
    pub fn center(&self, k: u32) -> f64 {
        self.lo as f64 + self.width() * (k as f64 + 0.5)
    }

    /// Upper edge of bin `k`.
    pub fn upper_edge(&self, k: u32) -> f64 {
        self.lo as f64 + self.width() * (k as f64 + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_outliers_and_two_bins() {
        let d = Discretization::new(-1.0, 1.0, 4); // width 0.5
        assert_eq!(d.label(-1.0), 0);
        assert_eq!(d.label(-0.5), 1);
        assert_eq!(d.label(0.99), 3);
        assert_eq!(d.label(1.0), 3, "hi is in the last bin");
        assert_eq!(d.label(1.2), 4, "above hi is unclipped");
        assert_eq!(d.target(1.2), 3);
        assert_eq!(d.label(-1.1), -1);
        assert_eq!(d.target(-1.1), 0);
        assert_eq!(d.label(-101.0), -200);
        assert_eq!(d.target(-101.0), 0);
        // A far outlier shifted to bin 2 lands at its in-bin offset inside bin 2.
        let r = d.shift(-101.2, 2);
        assert!((r - 0.3).abs() < 1e-4, "{r}");
        assert!((d.shift(1.0, 0) - (-0.5)).abs() < 1e-6);

        // CartPole {-1, +1} on (-2, 2) with n = 2: each value in its own bin, and
        // a flipped reward shifts back exactly.
        let c = Discretization::new(-2.0, 2.0, 2);
        assert_eq!(c.target(-1.0), 0);
        assert_eq!(c.target(1.0), 1);
        assert_eq!(c.shift(-1.0, 1), 1.0);
        assert_eq!(c.center(0), -1.0);
        assert_eq!(c.center(1), 1.0);
    }
}

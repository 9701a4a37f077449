//! GDRC's range estimate: low/high percentiles of a sliding window of the most
//! recent observed rewards.

use std::collections::VecDeque;

use crate::critic::config::RangeEstimate;

#[derive(Clone, Debug, PartialEq)]
pub struct RangeWindow {
    capacity: usize,
    rewards: VecDeque<f32>,
}

impl RangeWindow {
    pub fn new(capacity: usize) -> Self {
        RangeWindow { capacity, rewards: VecDeque::with_capacity(capacity.min(1 << 20)) }
    }

    pub fn from_rewards(capacity: usize, rewards: &[f32]) -> Self {
        let mut w = RangeWindow::new(capacity);
        w.push(rewards);
        w
    }

    /// Appends rewards, dropping the oldest beyond capacity.
    pub fn push(&mut self, rewards: &[f32]) {
        let keep = &rewards[rewards.len().saturating_sub(self.capacity)..];
        let overflow = (self.rewards.len() + keep.len()).saturating_sub(self.capacity);
        self.rewards.drain(..overflow);
        self.rewards.extend(keep);
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    pub fn rewards(&self) -> impl Iterator<Item = f32> + '_ {
        self.rewards.iter().copied()
    }

    /// `(lo, hi)` at percentiles `p_lo`, `p_hi` (0..100, numpy's linear
    /// interpolation). A window whose percentiles coincide (e.g. a constant
    /// reward) gets a unit-wide range above `lo`, so bins stay well defined.
    /// `None` while empty.
    pub fn range(&self, p_lo: f64, p_hi: f64) -> Option<(f32, f32)> {
        self.estimate(RangeEstimate::Percentile, p_lo, p_hi)
    }

    /// `(lo, hi)` by `how` (see [`RangeEstimate`]) from percentiles `p_lo`, `p_hi`.
    pub fn estimate(&self, how: RangeEstimate, p_lo: f64, p_hi: f64) -> Option<(f32, f32)> {
        if self.rewards.is_empty() {
            return None;
        }
        let mut sorted: Vec<f32> = self.rewards.iter().copied().collect();
        sorted.sort_unstable_by(f32::total_cmp);
        let at = |p: f64| percentile(&sorted, p) as f64;
        let (lo, hi) = match how {
            RangeEstimate::Percentile => (at(p_lo), at(p_hi)),
            RangeEstimate::Edge => (2.0 * at(p_lo) - at(2.0 * p_lo), 2.0 * at(p_hi) - at(100.0 - 2.0 * (100.0 - p_hi))),
        };
        let (lo, hi) = (lo as f32, hi as f32);
        Some(if hi > lo { (lo, hi) } else { (lo, lo + 1.0) })
    }
}

fn percentile(sorted: &[f32], p: f64) -> f32 {
    let pos = p / 100.0 * (sorted.len() - 1) as f64;
    let below = pos.floor() as usize;
    let above = (below + 1).min(sorted.len() - 1);
    let frac = pos - below as f64;
    (sorted[below] as f64 * (1.0 - frac) + sorted[above] as f64 * frac) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_match_numpy_and_window_slides() {
        let r: Vec<f32> = (0..=100).map(|v| v as f32).collect();
        let w = RangeWindow::from_rewards(1000, &r);
        assert_eq!(w.range(1.0, 99.0), Some((1.0, 99.0)));
        // numpy.percentile([0, 1, 2, 3], 50) == 1.5
        assert_eq!(RangeWindow::from_rewards(10, &[3.0, 0.0, 2.0, 1.0]).range(50.0, 100.0), Some((1.5, 3.0)));

        let mut w = RangeWindow::new(4);
        w.push(&[100.0, 100.0, 100.0]);
        w.push(&[1.0, 2.0, 3.0]);
        assert_eq!(w.len(), 4);
        assert_eq!(w.range(0.0, 100.0), Some((1.0, 100.0)));
        w.push(&[5.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!(w.range(0.0, 100.0), Some((6.0, 9.0)));
        assert_eq!(RangeWindow::from_rewards(3, &[2.0; 3]).range(1.0, 99.0), Some((2.0, 3.0)));
        assert_eq!(RangeWindow::new(3).range(1.0, 99.0), None);

        // Uniform on [0, 100]: the 1st/99th percentiles sit 1 inside; extrapolated, the edges.
        let r: Vec<f32> = (0..=10_000).map(|v| v as f32 / 100.0).collect();
        let w = RangeWindow::from_rewards(20_000, &r);
        assert_eq!(w.estimate(RangeEstimate::Percentile, 1.0, 99.0), Some((1.0, 99.0)));
        let (lo, hi) = w.estimate(RangeEstimate::Edge, 1.0, 99.0).unwrap();
        assert!(lo.abs() < 1e-3 && (hi - 100.0).abs() < 1e-3, "{lo} {hi}");
    }
}

//! Trusted anchors: rewards the user marked as known to be right (a verifier run on
//! a sample, a human check, a calibrated sensor read now and then).
//!
//! From noisy labels alone a critic learns `p(k~ | s, a)`, the distribution of the
//! observed bin, which is row `y` of the confusion matrix `C` at a state whose true
//! bin is `y`. The mode names `y` only while that row peaks on its diagonal; where it
//! does not, no amount of noisy data breaks the tie (any relabelling of the true
//! bins fits the observations as well). An anchor breaks it: the critic's predicted
//! distribution at an anchor of true bin `y` estimates row `y`. So the session keeps
//! its anchors (features and true reward, the most recent [`MAX_ANCHORS`]), never
//! trains the critic on them as noisy labels, and after each round estimates the
//! rows of `C` from the critic's predictions at all of them; corrections then decode
//! by likelihood (`argmax_y sum_k p_k ln C[y][k]`, `drc_w`'s decoder) with those rows.
//!
//! A bin with few anchors falls back toward today's default: each row is shrunk
//! toward the symmetric row (diagonal `1 - omega`, the rest `omega / (n - 1)`, omega
//! the self-check's) with the weight of [`ANCHOR_PRIOR`] anchors, and with symmetric
//! rows alone the likelihood decoder is exactly the mode.

/// Anchors kept at most (the oldest are dropped first).
pub const MAX_ANCHORS: usize = 10_000;
/// Pseudo-anchors of the symmetric row each estimated row is shrunk toward.
pub const ANCHOR_PRIOR: f64 = 2.0;
/// The symmetric row's noise before the critic has a self-check.
const PRIOR_NOISE: f64 = 0.5;

/// The session's anchors: critic features `[rows, width]` and true rewards.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Anchors {
    pub(crate) x: Vec<f32>,
    pub(crate) rewards: Vec<f32>,
}

impl Anchors {
    /// Restores anchors saved as their features and rewards.
    pub fn from_parts(x: Vec<f32>, rewards: Vec<f32>) -> Self {
        Anchors { x, rewards }
    }

    /// Adds anchors (features `[rows, width]`), dropping the oldest past [`MAX_ANCHORS`].
    pub fn push(&mut self, x: &[f32], rewards: &[f32]) {
        self.x.extend_from_slice(x);
        self.rewards.extend_from_slice(rewards);
        let drop = self.rewards.len().saturating_sub(MAX_ANCHORS);
        if drop > 0 {
            let width = self.x.len() / self.rewards.len();
            self.rewards.drain(..drop);
            self.x.drain(..drop * width);
        }
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    pub fn memory_bytes(&self) -> usize {
        4 * (self.x.len() + self.rewards.len())
    }

    /// The most this many features wide can hold, for the memory bound.
    pub fn memory_bound(width: usize) -> u64 {
        4 * (MAX_ANCHORS as u64) * (width as u64 + 1)
    }
}

/// The confusion-matrix rows a critic's predictions at the anchors give its bins.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct AnchorRows {
    /// Anchors per true bin.
    pub counts: Vec<u64>,
    /// The estimated `C` (rows: true bin), each row shrunk toward the symmetric one.
    pub matrix: Vec<Vec<f64>>,
}

impl AnchorRows {
    /// Rows from a critic's logits at the anchors (`[rows, n]`) and their true bins;
    /// `noise` is the symmetric row's omega (`None`: [`PRIOR_NOISE`]).
    pub fn estimate(logits: &[f32], bins: &[u32], n: usize, noise: Option<f64>) -> AnchorRows {
        let mut counts = vec![0u64; n];
        let mut sums = vec![vec![0.0f64; n]; n];
        let mut probs = vec![0.0f32; n];
        for (row, &y) in logits.chunks_exact(n).zip(bins) {
            let y = (y as usize).min(n - 1);
            super::classifier::softmax(row, &mut probs);
            counts[y] += 1;
            sums[y].iter_mut().zip(&probs).for_each(|(s, &p)| *s += p as f64);
        }
        let omega = noise.unwrap_or(PRIOR_NOISE).clamp(0.0, 1.0 - 1.0 / n as f64);
        let off = if n > 1 { omega / (n - 1) as f64 } else { 0.0 };
        let matrix = sums
            .into_iter()
            .enumerate()
            .map(|(y, sum)| {
                let weight = counts[y] as f64 + ANCHOR_PRIOR;
                sum.iter()
                    .enumerate()
                    .map(|(k, s)| (s + ANCHOR_PRIOR * if k == y { 1.0 - omega } else { off }) / weight)
                    .collect()
            })
            .collect();
        AnchorRows { counts, matrix }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_follow_the_anchors_and_fall_back_to_the_symmetric_row() {
        // Two bins: anchors of true bin 0 whose critic names bin 1 (a row off its
        // diagonal), none of true bin 1.
        let logits: Vec<f32> = [[0.0f32, 2.0]; 50].iter().flatten().copied().collect();
        let rows = AnchorRows::estimate(&logits, &[0; 50], 2, Some(0.2));
        assert_eq!(rows.counts, vec![50, 0]);
        let p1 = 2.0f64.exp() / (1.0 + 2.0f64.exp());
        assert!((rows.matrix[0][1] - (50.0 * p1 + 2.0 * 0.2) / 52.0).abs() < 1e-6, "{:?}", rows.matrix);
        assert!((rows.matrix[1][1] - 0.8).abs() < 1e-12, "no anchors: the symmetric row");
        for row in &rows.matrix {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn the_oldest_anchors_go_first() {
        let mut a = Anchors::default();
        let x: Vec<f32> = (0..2 * MAX_ANCHORS).map(|i| i as f32).collect();
        let r: Vec<f32> = (0..MAX_ANCHORS).map(|i| i as f32).collect();
        a.push(&x, &r);
        a.push(&[-1.0, -2.0], &[-1.0]);
        assert_eq!(a.len(), MAX_ANCHORS);
        assert_eq!((a.rewards[0], a.x[0], a.x[1]), (1.0, 2.0, 3.0));
        assert_eq!(a.rewards.last(), Some(&-1.0));
    }
}

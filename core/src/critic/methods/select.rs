//! GDRC's choice of bin count: a per-round selector over the candidates'
//! cross-entropies, and discounted votes across rounds.

use serde::{Deserialize, Serialize};

use crate::critic::config::Selector;

/// The candidate index a selector picks from cross-entropies `ce` of candidates
/// in increasing bin count.
pub fn select(selector: Selector, ce: &[f64]) -> usize {
    match selector {
        Selector::Paper => paper_rule(ce),
        Selector::Knee => knee_rule(ce),
    }
}

/// The paper's rule as `docs/algorithms.md` fixes it: walk `d_i = H_i - H_{i-1}`
/// keeping `m`, the smallest difference so far (starting at `H_0`, as the
/// reference code does); at the first `d_i > m` choose `i - 1`; if the
/// differences never rise, choose the last candidate.
pub fn paper_rule(ce: &[f64]) -> usize {
    let Some(&first) = ce.first() else { return 0 };
    let mut smallest = first;
    for i in 1..ce.len() {
        let d = ce[i] - ce[i - 1];
        if d > smallest {
            return i - 1;
        }
        smallest = smallest.min(d);
    }
    ce.len() - 1
}

/// The plateau after the knee of the curve, entered at its first candidate,
/// then the lowest cross-entropy from there on.
///
/// Why: with a perfect critic the cross-entropy rises with `n_o` up to `n_r` and
/// is flat after it (Theorem 2); a trained critic's curve creeps up after `n_r`
/// (misaligned bins are harder to learn) and dips at multiples of `n_r` (aligned
/// bins are easy). So: split the curve into two line segments with the least
/// squared error (the L-method, Salvador & Chan 2004); if the right one is not
/// clearly flatter, the curve never levels off and the largest candidate is the
/// best guess. Otherwise the plateau's level is the median after the split; the
/// first candidate within [`PLATEAU_TOLERANCE`] of the curve's span below that
/// level enters the plateau (`n_r`, when it is a candidate), and the lowest
/// cross-entropy from there on is taken (a dip at a multiple of `n_r` beats a
/// misaligned entry).
pub fn knee_rule(ce: &[f64]) -> usize {
    let k = ce.len();
    if k < 3 {
        return k.saturating_sub(1);
    }
    let fit = |j: usize| (line_fit(&ce[..=j], 0), line_fit(&ce[j..], j));
    let cost = |j: usize| {
        let ((left, _), (right, _)) = fit(j);
        left + right
    };
    let knee = (1..k - 1).min_by(|&a, &b| cost(a).total_cmp(&cost(b))).expect("k >= 3");
    let ((_, rise), (_, creep)) = fit(knee);
    if creep.is_nan() || creep >= 0.5 * rise {
        return k - 1;
    }
    let mut after: Vec<f64> = ce[knee..].to_vec();
    after.sort_by(f64::total_cmp);
    let level = after[after.len() / 2];
    let span = ce.iter().copied().fold(f64::NEG_INFINITY, f64::max) - ce.iter().copied().fold(f64::INFINITY, f64::min);
    let entry = ce.iter().position(|&c| c >= level - PLATEAU_TOLERANCE * span).unwrap_or(knee);
    (entry..k).fold(entry, |best, i| if ce[i] < ce[best] { i } else { best })
}

/// How far below the plateau's level (as a share of the curve's span) a
/// candidate may sit and still be on the plateau.
pub const PLATEAU_TOLERANCE: f64 = 0.1;

/// Squared error and slope of the least-squares line through `(offset + i, y_i)`.
fn line_fit(y: &[f64], offset: usize) -> (f64, f64) {
    let n = y.len() as f64;
    if y.len() < 2 {
        return (0.0, 0.0);
    }
    let xs: Vec<f64> = (0..y.len()).map(|i| (offset + i) as f64).collect();
    let (mx, my) = (xs.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    let sxy: f64 = xs.iter().zip(y).map(|(x, y)| (x - mx) * (y - my)).sum();
    let slope = sxy / sxx;
    (xs.iter().zip(y).map(|(x, y)| (y - (my + slope * (x - mx))).powi(2)).sum(), slope)
}

/// Votes for each candidate, decayed before each round's vote.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Votes {
    pub decay: f64,
    pub votes: Vec<f64>,
}

impl Votes {
    pub fn new(candidates: usize, decay: f64) -> Self {
        Votes { decay, votes: vec![0.0; candidates] }
    }

    /// Decays every vote, then adds one to `choice`.
    pub fn vote(&mut self, choice: usize) {
        for v in &mut self.votes {
            *v *= self.decay;
        }
        self.votes[choice] += 1.0;
    }

    /// The most-voted candidate (the smallest index on a tie).
    pub fn leader(&self) -> usize {
        let mut best = 0;
        for (i, &v) in self.votes.iter().enumerate() {
            if v > self.votes[best] {
                best = i;
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_rule_on_recorded_curve_votes_six() {
        // docs/algorithms.md: plain CE for n_o = 2..18 on an n_r = 8 task; the paper's rule voted 6.
        let ce = [0.49, 0.96, 1.11, 1.29, 1.34, 1.34, 1.37, 1.32, 1.38];
        assert_eq!(paper_rule(&ce), 2);
    }

    #[test]
    fn paper_rule_edges() {
        // Differences never rise: the last candidate.
        assert_eq!(paper_rule(&[1.0, 1.5, 1.8, 2.0, 2.1]), 4);
        // First difference exceeds H_0 already: candidate 0.
        assert_eq!(paper_rule(&[0.1, 0.5, 0.6]), 0);
        // A steep rise then flat: the elbow.
        assert_eq!(paper_rule(&[0.5, 0.9, 1.2, 1.2, 1.21, 1.22]), 3);
        assert_eq!(paper_rule(&[0.7]), 0);
    }

    #[test]
    fn knee_rule_finds_n_r_and_its_dips() {
        // The recorded n_r = 8 curve (candidates 2..18): the paper voted 6, the knee finds 8.
        let ce = [0.49, 0.96, 1.11, 1.29, 1.34, 1.34, 1.37, 1.32, 1.38];
        assert_eq!(knee_rule(&ce), 3);
        // A suite curve (n_r = 8, 100 repeated keys): concave rise, flat from 8.
        let ce = [0.458, 0.831, 0.984, 1.098, 1.123, 1.125, 1.127, 1.130, 1.128];
        assert_eq!(knee_rule(&ce), 3);
        // n_r = 5 (not a candidate): steep to 6, creeping after, a dip at the multiple 10.
        let ce = [0.40, 0.90, 1.20, 1.23, 1.15, 1.27, 1.29, 1.31, 1.30];
        assert_eq!(knee_rule(&ce), 4);
        // Still rising everywhere: the last candidate.
        assert_eq!(knee_rule(&[0.1, 0.4, 0.7, 1.0, 1.3]), 4);
        assert_eq!(knee_rule(&[0.3, 0.9]), 1);
        assert_eq!(select(Selector::Knee, &[0.5]), 0);
    }

    #[test]
    fn votes_decay_and_lead() {
        let mut v = Votes::new(3, 0.9);
        v.vote(2);
        v.vote(1);
        assert_eq!(v.votes, vec![0.0, 1.0, 0.9]);
        assert_eq!(v.leader(), 1);
        v.vote(2);
        assert!((v.votes[2] - 1.81).abs() < 1e-12 && (v.votes[1] - 0.9).abs() < 1e-12);
        assert_eq!(v.leader(), 2);
        assert_eq!(Votes::new(4, 0.9).leader(), 0);
    }
}

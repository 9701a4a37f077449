//! GDRC's choice of bin count: a per-round selector over the candidates'
//! cross-entropies, and discounted votes across rounds.

use serde::{Deserialize, Serialize};

use super::config::Selector;

/// The candidate index a selector picks from cross-entropies `ce` of candidates
/// in increasing bin count.
pub fn select(selector: Selector, ce: &[f64]) -> usize {
    match selector {
        Selector::Paper => paper_rule(ce),
    }
}

/// The paper's rule as ALGORITHMS.md fixes it: walk `d_i = H_i - H_{i-1}`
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
        // ALGORITHMS.md: plain CE for n_o = 2..18 on an n_r = 8 task; the paper's rule voted 6.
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

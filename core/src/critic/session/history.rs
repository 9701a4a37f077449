//! A session's per-round record: what each training round saw, chose and did,
//! bounded so that a run of any length keeps its whole curve.
//!
//! The bound: at [`HISTORY_LIMIT`] records, every other record is dropped (the
//! first round is kept), and new rounds append at full resolution. The whole
//! run stays covered, densest where it is recent (resolution halves with each
//! doubling of age), and every record keeps its round number, so plots over
//! rounds stay right.

use serde::{Deserialize, Serialize};

use crate::critic::{Lattice, Regime, SelfCheck, Stats};

/// Records kept at most per session (about 300 bytes each in memory).
pub const HISTORY_LIMIT: usize = 1000;

/// One training round.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoundRecord {
    /// The round's number (1 for the first).
    pub round: u64,
    /// Samples the round trained on.
    pub samples: u64,
    /// Samples seen by the session after this round.
    pub samples_seen: u64,
    /// Wall time of the round's training and correction, in seconds.
    pub seconds: f64,
    /// Seconds since the Unix epoch when the round ended.
    pub unix_time: f64,
    /// The range in use after the round.
    pub reward_range: Option<(f32, f32)>,
    /// Candidate bin counts and each one's cross-entropy on the round's samples.
    pub candidates: Vec<u32>,
    pub cross_entropy: Vec<f64>,
    /// GDRC's accumulated votes per candidate.
    pub votes: Vec<f64>,
    /// The bin count that corrects after this round, and the round's own choice.
    pub chosen_bins: Option<u32>,
    pub round_choice: Option<u32>,
    /// Share of the round's rewards the correction changed, and the mean |change|.
    pub changed: f64,
    pub mean_abs_change: f64,
    /// RE: MSE on the round's samples.
    pub train_loss: Option<f64>,
    /// GDRC on a lattice: what the round concluded and the spacing found.
    pub regime: Option<Regime>,
    pub lattice: Option<Lattice>,
    /// DRC/GDRC: the self-check after the round (`Stats::self_check`).
    #[serde(default)]
    pub self_check: Option<SelfCheck>,
    /// Trusted anchors the session kept after the round.
    #[serde(default)]
    pub anchors: u64,
    /// The round's corrections passed the rewards through (`Stats::gated`).
    #[serde(default)]
    pub gated: bool,
}

/// A corrected reward further than this from the observed one counts as changed (the
/// Python hooks' `changed` counters use the same tolerance).
pub const CHANGED_TOLERANCE: f64 = 1e-6;

impl RoundRecord {
    /// The record of a round that just ended: `stats` after it, the batch's
    /// observed rewards and what the correction returned.
    pub(crate) fn new(stats: &Stats, observed: &[f32], corrected: &[f32], seconds: f64) -> Self {
        let n = observed.len().max(1) as f64;
        let diffs = observed.iter().zip(corrected).map(|(o, c)| f64::from((o - c).abs()));
        let (changed, total) = diffs.fold((0usize, 0.0f64), |(k, s), d| (k + usize::from(d > CHANGED_TOLERANCE), s + d));
        let unix_time = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
        RoundRecord {
            round: stats.rounds,
            samples: observed.len() as u64,
            samples_seen: stats.samples_seen,
            seconds,
            unix_time,
            reward_range: stats.reward_range,
            candidates: stats.candidates.clone(),
            cross_entropy: stats.cross_entropy.clone(),
            votes: stats.votes.clone(),
            chosen_bins: stats.chosen_bins,
            round_choice: stats.round_choice,
            changed: changed as f64 / n,
            mean_abs_change: total / n,
            train_loss: stats.train_loss,
            regime: stats.regime,
            lattice: stats.lattice,
            self_check: stats.self_check,
            anchors: stats.anchors,
            gated: stats.gated,
        }
    }
}

/// The bounded record, oldest first.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct History {
    records: Vec<RoundRecord>,
}

impl History {
    pub fn push(&mut self, record: RoundRecord) {
        if self.records.len() >= HISTORY_LIMIT {
            let mut k = 0;
            self.records.retain(|_| {
                k += 1;
                k % 2 == 1
            });
        }
        self.records.push(record);
    }

    pub fn len(&self) -> usize {
        self.records.len()
    }

    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// Up to `limit` records of rounds after `after_round`, oldest first, and
    /// whether more follow.
    pub fn page(&self, after_round: u64, limit: usize) -> (&[RoundRecord], bool) {
        let start = self.records.partition_point(|r| r.round <= after_round);
        let end = (start + limit).min(self.records.len());
        (&self.records[start..end], end < self.records.len())
    }

    pub fn last(&self) -> Option<&RoundRecord> {
        self.records.last()
    }

    /// Approximate bytes held.
    pub fn memory_bytes(&self) -> usize {
        self.records.iter().map(|r| std::mem::size_of::<RoundRecord>() + 12 * r.candidates.len() + 16 * r.votes.len()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(round: u64) -> RoundRecord {
        RoundRecord {
            round,
            samples: 10,
            samples_seen: 10 * round,
            seconds: 0.1,
            unix_time: 0.0,
            reward_range: None,
            candidates: vec![],
            cross_entropy: vec![],
            votes: vec![],
            chosen_bins: None,
            round_choice: None,
            changed: 0.0,
            mean_abs_change: 0.0,
            train_loss: None,
            regime: None,
            lattice: None,
            self_check: None,
            anchors: 0,
            gated: false,
        }
    }

    #[test]
    fn the_bound_holds_and_the_whole_run_stays_covered() {
        let mut h = History::default();
        for round in 1..=5000 {
            h.push(record(round));
            assert!(h.len() <= HISTORY_LIMIT);
        }
        let rounds: Vec<u64> = h.records.iter().map(|r| r.round).collect();
        assert_eq!(rounds[0], 1, "the first round is kept");
        assert!(rounds.windows(2).all(|w| w[0] < w[1]), "ordered, no duplicates");
        assert_eq!(*rounds.last().unwrap(), 5000, "the latest round is there");
        // Denser where recent: the last tenth of the run has more records than the first.
        let count = |lo: u64, hi: u64| rounds.iter().filter(|&&r| r > lo && r <= hi).count();
        assert!(count(4500, 5000) > 10 * count(0, 500));
        // Older rounds thin out, but the whole run stays covered: every tenth of it has records.
        for tenth in 0..10u64 {
            assert!(rounds.iter().any(|&r| r > tenth * 500 && r <= (tenth + 1) * 500), "tenth {tenth}: {:?}", &rounds[..20]);
        }
    }

    #[test]
    fn pages_follow_the_round_cursor() {
        let mut h = History::default();
        for round in 1..=25 {
            h.push(record(round));
        }
        let (first, more) = h.page(0, 10);
        assert_eq!((first[0].round, first.len(), more), (1, 10, true));
        let (next, more) = h.page(first.last().unwrap().round, 10);
        assert_eq!((next[0].round, more), (11, true));
        let (last, more) = h.page(20, 10);
        assert_eq!((last.len(), more), (5, false));
        assert!(h.page(25, 10).0.is_empty());
    }

    #[test]
    fn a_record_measures_what_the_correction_changed() {
        let stats = Stats {
            method: crate::critic::Method::Drc,
            samples_seen: 4,
            rounds: 1,
            reward_range: Some((0.0, 2.0)),
            candidates: vec![2],
            chosen_bins: Some(2),
            round_choice: None,
            votes: vec![],
            cross_entropy: vec![0.5],
            train_loss: None,
            memory_bytes: 0,
            lattice: None,
            regime: None,
            self_check: None,
            anchors: 0,
            anchor_rows: None,
            gated: false,
        };
        let r = RoundRecord::new(&stats, &[0.5, 1.5, 0.5, 1.5], &[0.5, 0.5, 0.5, 0.5], 0.25);
        assert_eq!((r.changed, r.mean_abs_change, r.samples, r.round), (0.5, 0.5, 4, 1));
    }
}

//! When a session trains: the correction semantics of `docs/architecture.md`, on top
//! of a [`Critic`].
//!
//! - Round per call (no `round_size`): a `train = true` call is one training
//!   round on exactly its samples, which the fresh critic then corrects.
//! - Streaming (`round_size`): `train = true` samples accumulate; once
//!   `round_size` new ones have arrived a round runs on the most recent
//!   `replay` samples (default: the round's own). Each call's samples are then
//!   corrected by the current critic.
//! - `train = false`: inference only; nothing is stored.

use crate::critic::{Batch, Checked, Correction, Critic, CriticConfig, Feature, History, InvalidArgument, RoundRecord};

/// Owned samples, row-major, oldest first.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Samples {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    /// Kept only when the session's features use it.
    pub next_obs: Option<Vec<f32>>,
    pub rewards: Vec<f32>,
    /// Trusted rows ([`Batch::trusted`]): empty when no flags were given (the streaming
    /// buffer: while none of its rows is trusted), else one flag per reward.
    pub trusted: Vec<bool>,
}

impl Samples {
    fn empty(config: &CriticConfig) -> Self {
        Samples { next_obs: config.features.contains(&Feature::NextObs).then(Vec::new), ..Default::default() }
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// All the samples as a batch (unchecked: see [`Samples::check`]).
    pub fn as_batch(&self) -> Batch<'_> {
        Batch {
            obs: &self.obs,
            actions: &self.actions,
            rewards: &self.rewards,
            next_obs: self.next_obs.as_deref(),
            trusted: (!self.trusted.is_empty()).then_some(&self.trusted[..]),
        }
    }

    fn push(&mut self, b: &Batch) {
        self.obs.extend_from_slice(b.obs);
        self.actions.extend_from_slice(b.actions);
        if let (Some(mine), Some(theirs)) = (&mut self.next_obs, b.next_obs) {
            mine.extend_from_slice(theirs);
        }
        match b.trusted.filter(|_| b.any_trusted()) {
            Some(t) => {
                // The first trusted rows: the rows before them were not.
                self.trusted.resize(self.rewards.len(), false);
                self.trusted.extend_from_slice(t);
            }
            None if !self.trusted.is_empty() => self.trusted.resize(self.rewards.len() + b.len(), false),
            None => {}
        }
        self.rewards.extend_from_slice(b.rewards);
    }

    /// Drops all but the `n` most recent samples.
    fn keep_last(&mut self, n: usize) {
        let drop = self.len().saturating_sub(n);
        if drop == 0 {
            return;
        }
        let rows = self.len();
        let cut = |v: &mut Vec<f32>| {
            let width = v.len() / rows;
            v.drain(..drop * width);
        };
        cut(&mut self.obs);
        cut(&mut self.actions);
        if let Some(next) = &mut self.next_obs {
            cut(next);
        }
        self.rewards.drain(..drop);
        if !self.trusted.is_empty() {
            self.trusted.drain(..drop);
            if !self.trusted.iter().any(|&t| t) {
                self.trusted.clear();
            }
        }
    }

    /// The `n` most recent samples as a batch (each was checked when it arrived).
    fn tail(&self, n: usize) -> Checked<'_> {
        let (rows, from) = (self.len(), self.len() - n.min(self.len()));
        let rows_of = |v: &'_ [f32]| -> usize { v.len().checked_div(rows).unwrap_or(0) };
        let (ow, aw) = (rows_of(&self.obs), rows_of(&self.actions));
        Checked::prechecked(Batch {
            obs: &self.obs[from * ow..],
            actions: &self.actions[from * aw..],
            next_obs: self.next_obs.as_deref().map(|v| &v[from * rows_of(v)..]),
            rewards: &self.rewards[from..],
            trusted: (!self.trusted.is_empty()).then(|| &self.trusted[from..]),
        })
    }
}

/// The result of a call.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub correction: Correction,
    /// A training round ran during this call.
    pub trained: bool,
    /// Rounds and chosen bin count of the critic that corrected (read with the
    /// correction, so they describe that critic even if another round lands after).
    pub rounds: u64,
    pub chosen_bins: Option<u32>,
}

/// A critic and its session's round semantics.
#[derive(Clone, Debug)]
pub struct Rounds {
    critic: Critic,
    /// Streaming: the recent train samples (the pending ones and the replay window).
    buffer: Samples,
    /// Streaming: train samples since the last round.
    pending: usize,
    /// Streaming: train samples taken since the session began (the sample
    /// log's sequence: a logged batch at or past this count is not in the state).
    received: u64,
    /// One record per training round, bounded. Kept here, not in the critic, so
    /// that a critic's state stays a function of its samples (no wall times).
    history: History,
}

impl Rounds {
    /// # Errors
    /// When the config is invalid.
    pub fn new(config: CriticConfig) -> Result<Self, InvalidArgument> {
        let critic = Critic::new(config)?;
        let buffer = Samples::empty(critic.config());
        Ok(Rounds { critic, buffer, pending: 0, received: 0, history: History::default() })
    }

    /// Rebuilds from saved parts (see [`Rounds::parts`] and [`Rounds::received`]);
    /// the history is set with [`Rounds::with_history`].
    pub fn from_parts(critic: Critic, buffer: Samples, pending: usize, received: u64) -> Self {
        Rounds { critic, buffer, pending, received, history: History::default() }
    }

    #[must_use]
    pub fn with_history(mut self, history: History) -> Self {
        self.history = history;
        self
    }

    /// The per-round record, oldest first.
    pub fn history(&self) -> &History {
        &self.history
    }

    /// Streaming: train samples taken so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// The critic, its streaming buffer and the pending count, for persistence.
    pub fn parts(&self) -> (&Critic, &Samples, usize) {
        (&self.critic, &self.buffer, self.pending)
    }

    pub fn critic(&self) -> &Critic {
        &self.critic
    }

    pub fn pending(&self) -> usize {
        self.pending
    }

    /// Bytes held by the streaming buffer and the history.
    pub fn buffer_bytes(&self) -> usize {
        4 * (self.buffer.obs.len()
            + self.buffer.actions.len()
            + self.buffer.rewards.len()
            + self.buffer.next_obs.as_ref().map_or(0, Vec::len))
            + self.buffer.trusted.len()
            + self.history.memory_bytes()
    }

    /// Whether a `train = true` call with `rows` samples runs a round.
    pub fn trains_on(&self, rows: usize) -> bool {
        self.critic.config().round_size.is_none_or(|size| self.pending + rows >= size)
    }

    fn outcome(&self, correction: Correction, trained: bool) -> Outcome {
        Outcome { correction, trained, rounds: self.critic.rounds(), chosen_bins: self.critic.chosen_bins() }
    }

    /// Inference only (`train = false`), through a shared reference.
    pub fn submit_readonly(&self, batch: &Checked) -> Outcome {
        self.outcome(self.critic.correct_checked(batch), false)
    }

    /// Checks a batch and corrects it, training first as the session's semantics
    /// say. A rejected batch changes nothing.
    ///
    /// # Errors
    /// When the batch does not fit the config.
    pub fn submit(&mut self, batch: &Batch, train: bool) -> Result<Outcome, InvalidArgument> {
        let checked = batch.check(self.critic.config())?;
        Ok(self.submit_until(&checked, train, &|| false).expect("never stopped"))
    }

    /// [`Rounds::submit`] of a checked batch, whose round gives up once `stop()`
    /// says so (`None`); the state is then partly updated: submit to a copy and
    /// drop it.
    pub fn submit_until(&mut self, batch: &Checked, train: bool, stop: &dyn Fn() -> bool) -> Option<Outcome> {
        if !train {
            return Some(self.submit_readonly(batch));
        }
        let config = self.critic.config();
        let Some(round_size) = config.round_size else {
            let correction = recorded_round(&mut self.critic, &mut self.history, batch, batch.len(), stop)?;
            return Some(self.outcome(correction, true));
        };
        let replay = config.replay;
        self.buffer.push(batch.batch());
        self.pending += batch.len();
        self.received += batch.len() as u64;
        let mut trained = false;
        if self.pending >= round_size {
            let window = replay.unwrap_or(self.pending);
            // The replayed samples were counted by earlier rounds; the pending ones are new.
            let fresh = self.pending.min(window);
            recorded_round(&mut self.critic, &mut self.history, &self.buffer.tail(window), fresh, stop)?;
            self.pending = 0;
            trained = true;
        }
        self.buffer.keep_last(replay.unwrap_or(0).max(self.pending));
        Some(self.outcome(self.critic.correct_checked(batch), trained))
    }
}

impl Rounds {
    /// Streaming: takes `train = true` samples short of a round into the buffer,
    /// correcting nothing (the caller corrects them with [`Rounds::submit_readonly`]
    /// first, under a read lock: no round runs, so the critic is the same).
    ///
    /// # Panics
    /// When the samples would run a round ([`Rounds::trains_on`]): those go through
    /// [`Rounds::submit_until`].
    pub fn append_pending(&mut self, batch: &Checked) {
        assert!(
            self.critic.config().round_size.is_some() && !self.trains_on(batch.len()),
            "append_pending takes samples short of a streaming round"
        );
        self.buffer.push(batch.batch());
        self.pending += batch.len();
        self.received += batch.len() as u64;
        self.buffer.keep_last(self.critic.config().replay.unwrap_or(0).max(self.pending));
    }
}

/// One training round on `batch` (its last `fresh` samples new), recorded in
/// `history` when it completes.
fn recorded_round(
    critic: &mut Critic,
    history: &mut History,
    batch: &Checked,
    fresh: usize,
    stop: &dyn Fn() -> bool,
) -> Option<Correction> {
    let started = std::time::Instant::now();
    let correction = critic.train_round_on(batch, fresh, stop)?;
    history.push(RoundRecord::new(&critic.stats(), batch.batch().rewards, &correction.rewards, started.elapsed().as_secs_f64()));
    Some(correction)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::critic::{BinsKind, FlatConfig, Method, MethodConfig};

    fn config(round_size: Option<usize>, replay: Option<usize>) -> CriticConfig {
        let mut c = CriticConfig::new(MethodConfig::Re, 1, 1);
        c.hidden = Some(vec![4]);
        c.train_steps = Some(1);
        c.round_size = round_size;
        c.replay = replay;
        c
    }

    fn submit(r: &mut Rounds, rows: usize, train: bool) -> Outcome {
        let v: Vec<f32> = (0..rows).map(|i| i as f32 / 10.0).collect();
        r.submit(&Batch { obs: &v, actions: &v, rewards: &v, next_obs: None, trusted: None }, train).unwrap()
    }

    #[test]
    fn round_per_call() {
        let mut r = Rounds::new(config(None, None)).unwrap();
        assert!(!submit(&mut r, 5, false).correction.corrected);
        let out = submit(&mut r, 5, true);
        assert!(out.trained && out.correction.corrected);
        assert_eq!(r.critic().stats().samples_seen, 5);
        assert!(!submit(&mut r, 5, false).trained);
        assert_eq!(r.critic().stats().rounds, 1);
        // The outcome describes the critic that corrected: round 1, then round 2.
        assert_eq!(submit(&mut r, 5, false).rounds, 1);
        assert_eq!(submit(&mut r, 5, true).rounds, 2);
    }

    #[test]
    fn replayed_samples_count_once() {
        // Issue 15, defect 3: with replay each reward entered GDRC's range window and SR's
        // counts once per round it was replayed (4x at round 1000, replay 4000).
        let streaming = |method: Method| {
            let mut c = FlatConfig::from(&config(Some(10), Some(40)));
            c.method = method;
            c.n_bins = Some(2);
            c.reward_range = (method == Method::Sr).then_some((0.0, 2.0));
            c.candidates = vec![2, 3];
            c.bins = BinsKind::Candidates;
            let mut r = Rounds::new(c.try_into().unwrap()).unwrap();
            for _ in 0..10 {
                submit(&mut r, 10, true); // a round per call, each on the latest 40 samples
            }
            r
        };
        let gdrc = streaming(Method::Gdrc);
        assert_eq!((gdrc.critic().stats().samples_seen, gdrc.critic().stats().rounds), (100, 10));
        let crate::critic::Model::Classifier(c) = &gdrc.critic().model else { panic!("candidates GDRC") };
        let crate::critic::methods::classifier::RangeSource::Estimated { window, .. } = &c.range_source else {
            panic!("estimated range")
        };
        assert_eq!(window.len(), 100, "each reward once in the range window");
        let sr = streaming(Method::Sr);
        let crate::critic::Model::Confusion(c) = &sr.critic().model else { panic!("SR") };
        let counted: u64 = c.estimate.as_ref().unwrap().counts.values().flatten().sum();
        assert_eq!(counted, 100, "each sample once in SR's counts");
    }

    #[test]
    fn each_round_leaves_a_record_and_inference_none() {
        let mut r = Rounds::new(config(Some(4), Some(8))).unwrap();
        for _ in 0..5 {
            submit(&mut r, 2, true); // a round every second call, on the latest 8 samples
        }
        submit(&mut r, 3, false);
        let (records, more) = r.history().page(0, 10);
        assert!(!more);
        assert_eq!(records.iter().map(|x| (x.round, x.samples)).collect::<Vec<_>>(), vec![(1, 4), (2, 8)]);
    }

    #[test]
    fn streaming_rounds_and_replay() {
        let mut r = Rounds::new(config(Some(10), None)).unwrap();
        for _ in 0..3 {
            let out = submit(&mut r, 3, true);
            assert!(!out.trained && !out.correction.corrected);
        }
        assert_eq!(r.pending(), 9);
        let out = submit(&mut r, 3, true); // 12 >= 10: a round on the 12 pending samples
        assert!(out.trained && out.correction.corrected);
        assert_eq!(r.critic().stats().samples_seen, 12);
        assert_eq!((r.pending(), r.parts().1.len()), (0, 0));
        submit(&mut r, 4, false); // inference stores nothing
        assert_eq!(r.pending(), 0);

        let mut r = Rounds::new(config(Some(4), Some(6))).unwrap();
        submit(&mut r, 4, true);
        assert_eq!(r.critic().stats().samples_seen, 4, "replay window not yet full: trains on what it has");
        assert_eq!(r.parts().1.len(), 4);
        submit(&mut r, 4, true);
        // Trains on the 6 most recent; samples seen counts the 4 new ones (defect 3).
        assert_eq!(r.critic().stats().samples_seen, 4 + 4);
        assert_eq!(r.history().last().unwrap().samples, 6, "trains on the 6 most recent");
        assert_eq!(r.parts().1.len(), 6);
        assert_eq!(r.parts().1.rewards, vec![0.2, 0.3, 0.0, 0.1, 0.2, 0.3]);
    }

    #[test]
    fn rejected_batch_leaves_buffer_alone() {
        let mut r = Rounds::new(config(Some(10), None)).unwrap();
        submit(&mut r, 3, true);
        let bad = [f32::NAN];
        assert!(r.submit(&Batch { obs: &bad, actions: &[0.0], rewards: &[0.0], next_obs: None, trusted: None }, true).is_err());
        assert_eq!((r.pending(), r.parts().1.len()), (3, 3));
    }
}

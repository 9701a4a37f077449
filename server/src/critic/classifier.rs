//! DRC and GDRC: an ensemble of classification critics, one per candidate bin
//! count (DRC is the one-candidate, known-range case), trained with full-batch
//! Adam on the round's labels, selected by discounted votes, correcting a reward
//! by moving it to the predicted bin (`Discretization::shift`).

use super::config::{Loss, RangeEstimate, Selector};
use super::labels::Discretization;
use super::range::RangeWindow;
use super::select::{select, Votes};
use crate::nn::{Adam, Ensemble, EnsembleSpec, Workspace};

/// Where the discretization's range comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum RangeSource {
    Known(f32, f32),
    /// Estimated (`how`) from percentiles `(low, high)` of a sliding window of observed rewards.
    Estimated {
        window: RangeWindow,
        percentiles: (f64, f64),
        how: RangeEstimate,
    },
}

#[derive(Clone, Debug)]
pub struct Classifier {
    pub(crate) ensemble: Ensemble,
    pub(crate) adam: Adam,
    pub(crate) candidates: Vec<u32>,
    pub(crate) loss: Loss,
    pub(crate) selector: Selector,
    pub(crate) steps: u32,
    pub(crate) range_source: RangeSource,
    /// The range of the latest round (what corrections use).
    pub(crate) range: Option<(f32, f32)>,
    pub(crate) votes: Votes,
    /// Per-candidate loss on the latest round's samples, after training.
    pub(crate) cross_entropy: Vec<f64>,
    /// The latest round's own choice (before votes).
    pub(crate) round_choice: Option<usize>,
}

impl Classifier {
    pub fn new(
        input: usize,
        hidden: Vec<usize>,
        candidates: Vec<u32>,
        settings: ClassifierSettings,
        range_source: RangeSource,
    ) -> Self {
        let outputs = candidates.iter().map(|&n| n as usize).collect();
        let ensemble = Ensemble::new(EnsembleSpec { input, hidden, outputs }, settings.seed);
        let adam = Adam::new(ensemble.params().len(), settings.lr);
        let k = candidates.len();
        Classifier {
            ensemble,
            adam,
            candidates,
            loss: settings.loss,
            selector: settings.selector,
            steps: settings.steps,
            range_source,
            range: None,
            votes: Votes::new(k, settings.vote_decay),
            cross_entropy: Vec::new(),
            round_choice: None,
        }
    }

    /// The candidate that corrects (most votes).
    pub fn leader(&self) -> usize {
        self.votes.leader()
    }

    fn discretization(&self, k: usize) -> Option<Discretization> {
        self.range.map(|(lo, hi)| Discretization::new(lo, hi, self.candidates[k]))
    }

    /// One training round on `x` (`[rows, input]`) and observed `rewards`; returns
    /// the same rewards corrected by the freshly trained, most-voted critic.
    pub fn fit_round(&mut self, x: &[f32], rewards: &[f32]) -> Vec<f32> {
        let rows = rewards.len();
        self.range = Some(match &mut self.range_source {
            RangeSource::Known(lo, hi) => (*lo, *hi),
            RangeSource::Estimated { window, percentiles, how } => {
                window.push(rewards);
                window.estimate(*how, percentiles.0, percentiles.1).expect("window holds this round")
            }
        });
        let discs: Vec<Discretization> = (0..self.candidates.len()).map(|k| self.discretization(k).unwrap()).collect();
        let targets: Vec<Vec<u32>> = discs.iter().map(|d| rewards.iter().map(|&r| d.target(r)).collect()).collect();

        let ordinal = self.loss == Loss::Ordinal;
        let mut ws = Workspace::default();
        let mut grads = vec![0.0f32; self.ensemble.params().len()];
        for _ in 0..self.steps {
            self.ensemble.forward_backward(x, rows, &mut ws, &mut grads, |k, out, d_out| {
                cross_entropy_grad(out, &targets[k], ordinal, d_out)
            });
            self.adam.step(self.ensemble.params_mut(), &grads);
        }

        self.ensemble.forward(x, rows, 0..self.candidates.len(), &mut ws);
        self.cross_entropy = targets.iter().enumerate().map(|(k, t)| cross_entropy(ws.output(k), t, ordinal)).collect();
        let choice = select(self.selector, &self.cross_entropy);
        self.round_choice = Some(choice);
        self.votes.vote(choice);
        let leader = self.leader();
        correct_rows(ws.output(leader), &discs[leader], rewards)
    }

    /// Corrections by every candidate (diagnostics: which candidate would have
    /// recovered what); `None` before the first round.
    pub fn correct_by_each(&self, x: &[f32], rewards: &[f32]) -> Option<Vec<Vec<f32>>> {
        self.range?;
        let mut ws = Workspace::default();
        self.ensemble.forward(x, rewards.len(), 0..self.candidates.len(), &mut ws);
        Some((0..self.candidates.len()).map(|k| correct_rows(ws.output(k), &self.discretization(k).unwrap(), rewards)).collect())
    }

    /// Corrects `rewards` with the most-voted critic; `None` before the first round.
    pub fn correct(&self, x: &[f32], rewards: &[f32]) -> Option<Vec<f32>> {
        let leader = self.leader();
        let disc = self.discretization(leader)?;
        let mut ws = Workspace::default();
        self.ensemble.forward(x, rewards.len(), leader..leader + 1, &mut ws);
        Some(correct_rows(ws.output(leader), &disc, rewards))
    }
}

/// Hyper-parameters of a classifier, from the session config.
#[derive(Clone, Copy, Debug)]
pub struct ClassifierSettings {
    pub lr: f32,
    pub steps: u32,
    pub loss: Loss,
    pub selector: Selector,
    pub vote_decay: f64,
    pub seed: u64,
}

fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

/// The reference code's ordinal weight `1 + |argmax - y| / (n - 1)` (no gradient).
fn ordinal_weight(logits: &[f32], y: usize) -> f32 {
    let n = logits.len();
    1.0 + (argmax(logits) as f32 - y as f32).abs() / (n as f32 - 1.0).max(1.0)
}

fn softmax(logits: &[f32], out: &mut [f32]) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for (o, &l) in out.iter_mut().zip(logits) {
        *o = (l - max).exp();
        sum += *o;
    }
    out.iter_mut().for_each(|o| *o /= sum);
}

fn log_softmax_at(logits: &[f32], y: usize) -> f64 {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let sum: f64 = logits.iter().map(|&l| (l as f64 - max).exp()).sum();
    logits[y] as f64 - max - sum.ln()
}

/// `d_out = dL/dlogits` of the mean (plain or ordinal) cross-entropy of one
/// critic's logits `out` (`[rows, n]`).
fn cross_entropy_grad(out: &[f32], targets: &[u32], ordinal: bool, d_out: &mut [f32]) {
    let n = out.len() / targets.len();
    let scale = 1.0 / targets.len() as f32;
    for ((logits, g), &y) in out.chunks_exact(n).zip(d_out.chunks_exact_mut(n)).zip(targets) {
        let y = y as usize;
        let weight = if ordinal { ordinal_weight(logits, y) } else { 1.0 };
        softmax(logits, g);
        g[y] -= 1.0;
        g.iter_mut().for_each(|v| *v *= weight * scale);
    }
}

/// Mean (plain or ordinal) cross-entropy of one critic's logits, in f64.
fn cross_entropy(out: &[f32], targets: &[u32], ordinal: bool) -> f64 {
    let n = out.len() / targets.len();
    let total: f64 = out
        .chunks_exact(n)
        .zip(targets)
        .map(|(logits, &y)| {
            let weight = if ordinal { ordinal_weight(logits, y as usize) as f64 } else { 1.0 };
            weight * -log_softmax_at(logits, y as usize)
        })
        .sum();
    total / targets.len() as f64
}

/// Moves each reward to the argmax bin of its row of one critic's logits.
fn correct_rows(out: &[f32], disc: &Discretization, rewards: &[f32]) -> Vec<f32> {
    let n = out.len() / rewards.len();
    out.chunks_exact(n).zip(rewards).map(|(logits, &r)| disc.shift(r, argmax(logits) as u32)).collect()
}

//! DRC and GDRC: an ensemble of classification critics, one per candidate bin
//! count (DRC is the one-candidate, known-range case), trained with full-batch
//! Adam on the round's labels, selected by discounted votes, correcting a reward
//! by moving it to the predicted bin (`Discretization::shift`).

use rayon::prelude::*;

use super::config::{Loss, Selector};
use super::labels::Discretization;
use super::range::RangeWindow;
use super::select::{select, Votes};
use crate::nn::{Adam, Ensemble, EnsembleSpec, Workspace};

/// Where the discretization's range comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum RangeSource {
    Known(f32, f32),
    /// Percentiles `(low, high)` of a sliding window of observed rewards.
    Estimated { window: RangeWindow, percentiles: (f64, f64) },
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

/// Rows per rayon task in the loss head.
const ROWS_PER_TASK: usize = 256;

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
            RangeSource::Estimated { window, percentiles } => {
                window.push(rewards);
                window.range(percentiles.0, percentiles.1).expect("window holds this round")
            }
        });
        let discs: Vec<Discretization> = (0..self.candidates.len()).map(|k| self.discretization(k).unwrap()).collect();
        let targets: Vec<Vec<u32>> = discs.iter().map(|d| rewards.iter().map(|&r| d.target(r)).collect()).collect();

        let members = 0..self.candidates.len();
        let mut ws = Workspace::default();
        let mut grads = vec![0.0f32; self.ensemble.params().len()];
        let mut d_out = Vec::new();
        for _ in 0..self.steps {
            self.ensemble.forward(x, rows, members.clone(), &mut ws);
            self.loss_grad(ws.outputs(), &targets, &mut d_out);
            self.ensemble.backward(x, &d_out, &mut ws, &mut grads);
            self.adam.step(self.ensemble.params_mut(), &grads);
        }

        self.ensemble.forward(x, rows, members.clone(), &mut ws);
        let out = ws.outputs();
        self.cross_entropy = members.clone().map(|k| self.member_loss(out, &members, k, &targets[k])).collect();
        let choice = select(self.selector, &self.cross_entropy);
        self.round_choice = Some(choice);
        self.votes.vote(choice);
        let leader = self.leader();
        let cols = self.ensemble.output_columns(&members, leader);
        correct_rows(out, cols, &discs[leader], rewards)
    }

    /// Corrects `rewards` with the most-voted critic; `None` before the first round.
    pub fn correct(&self, x: &[f32], rewards: &[f32]) -> Option<Vec<f32>> {
        let leader = self.leader();
        let disc = self.discretization(leader)?;
        let mut ws = Workspace::default();
        let members = leader..leader + 1;
        self.ensemble.forward(x, rewards.len(), members.clone(), &mut ws);
        Some(correct_rows(ws.outputs(), self.ensemble.output_columns(&members, leader), &disc, rewards))
    }

    /// `d_out = dL/dlogits` of the mean (weighted) cross-entropy of every member.
    fn loss_grad(&self, out: &[f32], targets: &[Vec<u32>], d_out: &mut Vec<f32>) {
        let members = 0..self.candidates.len();
        let width: usize = self.candidates.iter().map(|&n| n as usize).sum();
        let rows = targets[0].len();
        let cols: Vec<_> = members.clone().map(|k| self.ensemble.output_columns(&members, k)).collect();
        let scale = 1.0 / rows as f32;
        let ordinal = self.loss == Loss::Ordinal;
        d_out.resize(out.len(), 0.0);
        d_out
            .par_chunks_mut(width * ROWS_PER_TASK)
            .zip(out.par_chunks(width * ROWS_PER_TASK))
            .enumerate()
            .for_each(|(t, (grad_block, out_block))| {
                for (r, (g, o)) in grad_block.chunks_exact_mut(width).zip(out_block.chunks_exact(width)).enumerate() {
                    let i = t * ROWS_PER_TASK + r;
                    for (k, c) in cols.iter().enumerate() {
                        let (logits, g) = (&o[c.clone()], &mut g[c.clone()]);
                        let y = targets[k][i] as usize;
                        let weight = if ordinal { ordinal_weight(logits, y) } else { 1.0 };
                        softmax(logits, g);
                        g[y] -= 1.0;
                        g.iter_mut().for_each(|v| *v *= weight * scale);
                    }
                }
            });
    }

    /// Mean loss (the session's: plain or ordinal) of member `k` over the rows, in f64.
    fn member_loss(&self, out: &[f32], members: &std::ops::Range<usize>, k: usize, targets: &[u32]) -> f64 {
        let cols = self.ensemble.output_columns(members, k);
        let width = self.ensemble.output_columns(members, members.end - 1).end;
        let ordinal = self.loss == Loss::Ordinal;
        let total: f64 = out
            .chunks_exact(width)
            .zip(targets)
            .map(|(row, &y)| {
                let logits = &row[cols.clone()];
                let weight = if ordinal { ordinal_weight(logits, y as usize) as f64 } else { 1.0 };
                weight * -log_softmax_at(logits, y as usize)
            })
            .sum();
        total / targets.len() as f64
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

/// Moves each reward to the argmax bin of its row's logits in `cols`.
fn correct_rows(out: &[f32], cols: std::ops::Range<usize>, disc: &Discretization, rewards: &[f32]) -> Vec<f32> {
    let width = out.len() / rewards.len();
    out.chunks_exact(width)
        .zip(rewards)
        .map(|(row, &r)| disc.shift(r, argmax(&row[cols.clone()]) as u32))
        .collect()
}

//! DRC and GDRC: an ensemble of classification critics, one per candidate bin
//! count (DRC is the one-candidate, known-range case), trained with full-batch
//! Adam on the round's labels, selected by discounted votes, correcting a reward
//! by moving it to the predicted bin (`Discretization::shift`).
//!
//! The predicted bin is the mode of the critic's distribution of observed bins
//! (the paper). With a known confusion matrix `C` (DRC only), it is instead the
//! true bin whose row of `C` best explains that distribution: `argmax_y sum_k
//! p_k log C[y][k]`. The mode is right only while every row of `C` peaks on its
//! diagonal; the likelihood needs only distinct rows (the config still asks for
//! an invertible `C`, as for SR_W). The paper's own GCM breaks the first at
//! omega 0.9 with 17 bins (most rows peak off the diagonal).

use super::anchors::{AnchorRows, Anchors};
use super::labels::Discretization;
use super::lattice::{nearest_neighbours, standardised, NEIGHBOUR_ROWS};
use super::posterior::{posterior_bin, SelfCheck};
use super::range::RangeWindow;
use super::select::{select, Votes};
use crate::critic::config::{Decoding, Loss, MatrixDecoder, RangeEstimate, Selector};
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
    /// How a distribution over observed bins becomes a true bin (likelihood:
    /// a one-candidate DRC critic only, whose bins are the matrix's).
    pub(crate) decode: Decode,
    /// Log-probability lead a move needs (`Decoding::Mode`; 0 otherwise).
    pub(crate) margin: f32,
    /// The range is the user's (not estimated): a reward outside it is in the
    /// nearest edge bin, so a right critic leaves it where it is.
    pub(crate) clip_outliers: bool,
    /// How the latest round's fresh samples agreed with the critic before it trained
    /// on them (`critic::posterior`); `None` before the first round.
    pub(crate) check: Option<SelfCheck>,
    /// The confusion rows the session's trusted anchors give the leader's bins, and
    /// the likelihood decoder on them, which then replaces the mode
    /// (`critic::methods::anchors`); `None` without anchors or with another decoder.
    pub(crate) anchor_rows: Option<(AnchorRows, Decode)>,
    /// `decoder = "gated"`: the break-even gate and the first round's left-out fifth.
    pub(crate) gate: bool,
}

/// How a critic's predicted distribution over observed bins picks the true bin.
#[derive(Clone, Debug, PartialEq)]
pub enum Decode {
    /// Its mode (the paper).
    Mode,
    /// The row of a known confusion matrix that explains it best. Holds
    /// `ln C`, `n x n` row-major, entries floored at [`LOG_FLOOR`] so a zero
    /// entry rules a row out without making it `-inf * 0 = NaN`.
    Likelihood(Vec<f32>),
    /// The heaviest true bin of the mixture of rows of a known confusion matrix
    /// that best explains it: `p ~ pi C`, `pi` fitted by EM from uniform
    /// (`pi <- pi * C (p / (pi C))`, which keeps zero entries exact), then its
    /// argmax. Holds `C`, `n x n` row-major.
    Mixture(Vec<f64>),
    /// The Bayes choice given the observed bin, under symmetric noise of the
    /// self-check's strength (`critic::posterior`); the mode where the observed
    /// reward is off the critic's bins.
    Posterior,
}

const LOG_FLOOR: f64 = 1e-9;

/// SQUAREM cycles of [`Decode::Mixture`] at most (three EM steps each), and the
/// length of an EM step that ends it early.
const MIXTURE_CYCLES: usize = 20;
const MIXTURE_TOLERANCE: f64 = 1e-7;
/// The largest SQUAREM step length |alpha|, and how often a step that would zero a
/// weight is halved before the plain EM steps are taken instead.
const MIXTURE_MAX_STEP: f64 = 1e3;
const MIXTURE_HALVINGS: usize = 8;

impl Decode {
    /// Likelihood decoding with the known confusion matrix `c` (rows: true bin).
    pub fn likelihood(c: &[Vec<f64>]) -> Self {
        Decode::Likelihood(c.iter().flatten().map(|&v| v.max(LOG_FLOOR).ln() as f32).collect())
    }

    /// Mixture (EM) decoding with the known confusion matrix `c` (rows: true bin;
    /// the tiny negative entries validation tolerates count as zero).
    pub fn mixture(c: &[Vec<f64>]) -> Self {
        Decode::Mixture(c.iter().flatten().map(|&v| v.max(0.0)).collect())
    }

    /// `decoder` with the known confusion matrix `c`.
    pub fn with_matrix(decoder: MatrixDecoder, c: &[Vec<f64>]) -> Self {
        match decoder {
            MatrixDecoder::Likelihood => Decode::likelihood(c),
            MatrixDecoder::Mixture => Decode::mixture(c),
        }
    }

    /// The matrix-free decoder the settings ask for.
    pub fn of(settings: &ClassifierSettings) -> Self {
        match settings.decoding {
            Decoding::Mode { .. } | Decoding::Gated => Decode::Mode,
            Decoding::Posterior => Decode::Posterior,
        }
    }

    /// The true bin for one row of logits.
    fn bin(&self, logits: &[f32], probs: &mut [f32]) -> usize {
        match self {
            Decode::Mode | Decode::Posterior => argmax(logits),
            Decode::Likelihood(log_c) => {
                softmax(logits, probs);
                let score = |row: &[f32]| -> f32 { row.iter().zip(&*probs).map(|(l, p)| l * p).sum() };
                // argmax over rows without a per-sample allocation (the first best wins, as in `argmax`).
                let mut rows = log_c.chunks_exact(logits.len()).enumerate();
                let (_, first) = rows.next().expect("n >= 2 bins");
                let mut best = (0, score(first));
                for (y, row) in rows {
                    let s = score(row);
                    if s > best.1 {
                        best = (y, s);
                    }
                }
                best.0
            }
            Decode::Mixture(c) => {
                softmax(logits, probs);
                mixture_argmax(c, probs)
            }
        }
    }
}

/// The argmax of the EM estimate of `pi` in `p ~ pi C` (`c`: `n x n` row-major).
/// Plain EM crawls where rows are alike (high omega), so its steps are
/// accelerated by SQUAREM (Varadhan and Roland 2008, scheme S3): two EM steps,
/// an extrapolation along them (its length halved toward the plain steps while
/// it would zero a weight), and one EM step from there, which keeps every
/// iterate a distribution.
fn mixture_argmax(c: &[f64], p: &[f32]) -> usize {
    let n = p.len();
    let mut em = MixtureEm { c, p, q: vec![0.0; n] };
    let mut pi = vec![1.0 / n as f64; n];
    let (mut pi1, mut pi2, mut extrapolated) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for _ in 0..MIXTURE_CYCLES {
        em.step(&pi, &mut pi1);
        em.step(&pi1, &mut pi2);
        let (mut rr, mut vv) = (0.0, 0.0);
        for k in 0..n {
            let r = pi1[k] - pi[k];
            let v = pi2[k] - 2.0 * pi1[k] + pi[k];
            rr += r * r;
            vv += v * v;
        }
        if rr < MIXTURE_TOLERANCE * MIXTURE_TOLERANCE {
            std::mem::swap(&mut pi, &mut pi2);
            break;
        }
        // alpha = -|r| / |v|, capped, and at most -1 (alpha -1 is the plain two EM steps).
        let mut alpha = if vv > 0.0 { (-(rr / vv).sqrt()).clamp(-MIXTURE_MAX_STEP, -1.0) } else { -1.0 };
        // Extrapolate; EM multiplies, so a weight pushed to zero could never come back:
        // halve the step toward the plain one (alpha -1) while it would zero a weight the
        // EM steps kept, and take the plain steps if that does not help.
        let mut inside = false;
        for _ in 0..MIXTURE_HALVINGS {
            inside = true;
            for k in 0..n {
                let r = pi1[k] - pi[k];
                let v = pi2[k] - 2.0 * pi1[k] + pi[k];
                extrapolated[k] = pi[k] - 2.0 * alpha * r + alpha * alpha * v;
                inside &= extrapolated[k].is_finite() && (extrapolated[k] > 0.0 || pi2[k] <= 0.0);
            }
            if inside {
                break;
            }
            alpha = (alpha - 1.0) / 2.0;
        }
        if !inside {
            extrapolated.copy_from_slice(&pi2);
        }
        let total: f64 = extrapolated.iter().map(|x| x.max(0.0)).sum();
        if total > 0.0 {
            extrapolated.iter_mut().for_each(|x| *x = x.max(0.0) / total);
        } else {
            extrapolated.copy_from_slice(&pi2);
        }
        em.step(&extrapolated, &mut pi);
    }
    argmax_f64(&pi)
}

/// One EM step of the mixture weights: `next_y = pi_y * sum_k C[y][k] p_k / (pi C)_k`.
struct MixtureEm<'a> {
    c: &'a [f64],
    p: &'a [f32],
    q: Vec<f64>,
}

impl MixtureEm<'_> {
    fn step(&mut self, pi: &[f64], next: &mut [f64]) {
        let n = self.p.len();
        self.q.iter_mut().for_each(|v| *v = 0.0);
        for (row, &w) in self.c.chunks_exact(n).zip(pi) {
            for (qk, &cyk) in self.q.iter_mut().zip(row) {
                *qk += w * cyk;
            }
        }
        // Bins the mixture gives no mass add nothing (zero entries of C stay exact).
        for ((ny, row), &w) in next.iter_mut().zip(self.c.chunks_exact(n)).zip(pi) {
            let ratio: f64 = row
                .iter()
                .zip(self.p)
                .zip(&self.q)
                .filter(|(_, &qk)| qk > 0.0)
                .map(|((&cyk, &pk), &qk)| cyk * pk as f64 / qk)
                .sum();
            *ny = w * ratio;
        }
        let total: f64 = next.iter().sum();
        if total > 0.0 {
            next.iter_mut().for_each(|v| *v /= total);
        }
    }
}

fn argmax_f64(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

impl Classifier {
    pub fn new(
        input: usize,
        hidden: Vec<usize>,
        candidates: Vec<u32>,
        settings: ClassifierSettings,
        range_source: RangeSource,
        decode: Decode,
    ) -> Self {
        debug_assert!(
            matches!(decode, Decode::Mode | Decode::Posterior) || candidates.len() == 1,
            "matrix decoding is for one (DRC) critic"
        );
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
            decode,
            margin: match settings.decoding {
                Decoding::Mode { margin } => margin,
                Decoding::Posterior | Decoding::Gated => 0.0,
            },
            clip_outliers: settings.clip_outliers,
            check: None,
            anchor_rows: None,
            gate: settings.decoding == Decoding::Gated,
        }
    }

    /// Adds `below` bins under a one-critic classifier's grid and `above` over it,
    /// keeping what the critic learned: old bin `k` becomes bin `k + below` (its head
    /// unit and Adam's moments for it carried over); the new bins start fresh, as its
    /// least likely (`Ensemble::regrow_head`, drawn from `seed`). For GDRC's lattice
    /// critic, whose grid grows with the rewards; the caller moves the range.
    pub(crate) fn extend_bins(&mut self, below: u32, above: u32, seed: u64) {
        assert_eq!(self.candidates.len(), 1, "bins are added to a one-critic classifier");
        let n = self.candidates[0];
        let source: Vec<Option<usize>> =
            (0..below + n + above).map(|j| j.checked_sub(below).filter(|&k| k < n).map(|k| k as usize)).collect();
        let grown = self.ensemble.regrow_head(0, &source, seed);
        let zeros = vec![0.0; grown.params().len()];
        self.adam.m = self.ensemble.carry(&grown, 0, &source, &self.adam.m, &zeros);
        self.adam.v = self.ensemble.carry(&grown, 0, &source, &self.adam.v, &zeros);
        self.ensemble = grown;
        self.candidates[0] = below + n + above;
        // The range grows with the bins, so the self-check before the next round reads
        // the fresh samples in the critic's new bins.
        if let Some((lo, hi)) = self.range {
            let width = (hi - lo) / n as f32;
            self.range = Some((lo - below as f32 * width, hi + above as f32 * width));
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
    /// the same rewards corrected by the freshly trained, most-voted critic, or
    /// `None` when `stop` was set between two steps (the classifier is then
    /// partly trained: the service trains a copy and drops it). Only the last
    /// `fresh` rewards are new: those alone enter the range window.
    pub fn fit_round(
        &mut self,
        x: &[f32],
        rewards: &[f32],
        fresh: usize,
        anchors: &Anchors,
        stop: &dyn Fn() -> bool,
    ) -> Option<Corrected> {
        let rows = rewards.len();
        // The self-check: the committed critic predicts the fresh samples before it trains on them.
        let held_out = self.check_fresh(x, rewards, fresh.min(rows));
        // A new critic has no committed self to check: its first round leaves the last
        // fifth of the fresh samples out of training and checks itself on them.
        let first = self.gate && self.range.is_none();
        let left_out = if first { fresh.min(rows) / FIRST_CHECK_SHARE } else { 0 };
        let trained = rows - left_out;
        self.range = Some(match &mut self.range_source {
            RangeSource::Known(lo, hi) => (*lo, *hi),
            RangeSource::Estimated { window, percentiles, how } => {
                window.push(&rewards[rows - fresh.min(rows)..]);
                window.estimate(*how, percentiles.0, percentiles.1).expect("window holds this round")
            }
        });
        let discs: Vec<Discretization> = (0..self.candidates.len()).map(|k| self.discretization(k).unwrap()).collect();
        let targets: Vec<Vec<u32>> = discs.iter().map(|d| rewards.iter().map(|&r| d.target(r)).collect()).collect();

        let ordinal = self.loss == Loss::Ordinal;
        let mut ws = Workspace::default();
        let mut grads = vec![0.0f32; self.ensemble.params().len()];
        let width = x.len() / rows.max(1);
        for _ in 0..self.steps {
            if stop() {
                return None;
            }
            self.ensemble.forward_backward(&x[..trained * width], trained, &mut ws, &mut grads, |k, block, out, d_out| {
                cross_entropy_grad(out, &targets[k][block], trained, ordinal, d_out)
            });
            self.adam.step(self.ensemble.params_mut(), &grads);
        }

        self.ensemble.forward(x, rows, 0..self.candidates.len(), &mut ws);
        self.cross_entropy = targets.iter().enumerate().map(|(k, t)| cross_entropy(ws.output(k), t, ordinal)).collect();
        let choice = select(self.selector, &self.cross_entropy);
        self.round_choice = Some(choice);
        self.votes.vote(choice);
        let leader = self.leader();
        let n = self.candidates[leader] as usize;
        if first {
            // On the left-out fifth; a first round too small to leave one out checks
            // itself on what it trained on (held_out false: the gate stays shut).
            let from = if left_out > 0 { trained } else { 0 };
            let mut check = SelfCheck::measure(&ws.output(leader)[from * n..], &targets[leader][from..], left_out > 0);
            if let Some(c) = check.as_mut() {
                c.pair_agreement = neighbour_agreement(&x[from * width..], width, &targets[leader][from..]);
            }
            self.check = check;
        } else {
            // Ungated, a new critic's first check is on what it just trained on.
            self.check = held_out.or(self.check).or_else(|| SelfCheck::measure(ws.output(leader), &targets[leader], false));
        }
        self.refresh_anchors(anchors);
        Some(correct_rows(
            ws.output(leader),
            &discs[leader],
            self.decoder(),
            self.check,
            self.gated(),
            self.margin,
            self.clip_outliers,
            rewards,
        ))
    }

    /// The mode decoder's corrections keep every reward: the critic has no check on
    /// samples it had not trained on, or that check finds it no more often right than
    /// the observations ([`SelfCheck::beats_observations`]). Decoders that weigh the
    /// observation or a matrix (known, or the anchors') are not gated.
    pub fn gated(&self) -> bool {
        let n = self.candidates[self.leader()] as usize;
        let beats = self.check.is_some_and(|c| c.held_out && c.beats_observations(n));
        self.gate && self.decoder() == &Decode::Mode && !beats
    }

    /// Estimates the leader's confusion rows from the critic's predictions at the
    /// anchors (mode decoding only: a known matrix is the user's truth, and the
    /// posterior decoder weighs the observation its own way).
    pub(crate) fn refresh_anchors(&mut self, anchors: &Anchors) {
        self.anchor_rows = None;
        let leader = self.leader();
        let Some(disc) = self.discretization(leader).filter(|_| !anchors.is_empty() && self.decode == Decode::Mode) else {
            return;
        };
        let mut ws = Workspace::default();
        self.ensemble.forward(&anchors.x, anchors.len(), leader..leader + 1, &mut ws);
        let bins: Vec<u32> = anchors.rewards.iter().map(|&r| disc.target(r)).collect();
        let n = self.candidates[leader] as usize;
        let rows = AnchorRows::estimate(ws.output(leader), &bins, n, self.check.map(|c| c.noise(n)));
        let decode = Decode::likelihood(&rows.matrix);
        self.anchor_rows = Some((rows, decode));
    }

    /// The decoder corrections use: the anchors' likelihood where there are anchors.
    fn decoder(&self) -> &Decode {
        self.anchor_rows.as_ref().map_or(&self.decode, |(_, d)| d)
    }

    /// The committed critic's check on the last `fresh` samples, in its own bins;
    /// `None` before its first round.
    fn check_fresh(&self, x: &[f32], rewards: &[f32], fresh: usize) -> Option<SelfCheck> {
        let leader = self.leader();
        let disc = self.discretization(leader)?;
        let old = rewards.len() - fresh;
        let width = x.len() / rewards.len().max(1);
        let mut ws = Workspace::default();
        self.ensemble.forward(&x[old * width..], fresh, leader..leader + 1, &mut ws);
        let observed: Vec<u32> = rewards[old..].iter().map(|&r| disc.target(r)).collect();
        let mut check = SelfCheck::measure(ws.output(leader), &observed, true)?;
        // A nearest-neighbour search per round: only the gate reads it.
        if self.gate {
            check.pair_agreement = neighbour_agreement(&x[old * width..], width, &observed);
        }
        Some(check)
    }

    /// Corrections by every candidate (diagnostics: which candidate would have
    /// recovered what); `None` before the first round.
    pub fn correct_by_each(&self, x: &[f32], rewards: &[f32]) -> Option<Vec<Vec<f32>>> {
        self.range?;
        let mut ws = Workspace::default();
        self.ensemble.forward(x, rewards.len(), 0..self.candidates.len(), &mut ws);
        Some(
            (0..self.candidates.len())
                .map(|k| {
                    correct_rows(
                        ws.output(k),
                        &self.discretization(k).unwrap(),
                        &self.decode,
                        self.check,
                        false,
                        self.margin,
                        self.clip_outliers,
                        rewards,
                    )
                    .rewards
                })
                .collect(),
        )
    }

    /// Corrects `rewards` with the most-voted critic; `None` before the first round.
    pub fn correct(&self, x: &[f32], rewards: &[f32]) -> Option<Corrected> {
        self.correct_with(x, rewards, self.decoder())
    }

    /// [`Classifier::correct`] with another decoder (diagnostics; the gate applies to
    /// the mode decoder alone).
    pub fn correct_with(&self, x: &[f32], rewards: &[f32], decode: &Decode) -> Option<Corrected> {
        let leader = self.leader();
        let disc = self.discretization(leader)?;
        let mut ws = Workspace::default();
        self.ensemble.forward(x, rewards.len(), leader..leader + 1, &mut ws);
        let gated = decode == &Decode::Mode && self.gated();
        Some(correct_rows(ws.output(leader), &disc, decode, self.check, gated, self.margin, self.clip_outliers, rewards))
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
    /// The user gave the range: outliers take their edge bin's label (see [`Classifier`]).
    pub clip_outliers: bool,
    /// How a session without a known matrix decodes, with its margin ([`Decoding`]);
    /// with a matrix, the mode without a margin.
    pub decoding: Decoding,
    pub seed: u64,
}

pub(crate) fn argmax(v: &[f32]) -> usize {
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

pub(crate) fn softmax(logits: &[f32], out: &mut [f32]) {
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
/// critic over a batch of `batch_rows` rows, on the logits `out` (`[rows, n]`) of
/// a block of that batch whose labels are `targets`.
fn cross_entropy_grad(out: &[f32], targets: &[u32], batch_rows: usize, ordinal: bool, d_out: &mut [f32]) {
    let n = out.len() / targets.len();
    let scale = 1.0 / batch_rows as f32;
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

/// A new critic's first round leaves `1 / FIRST_CHECK_SHARE` of its fresh samples out
/// of training, to check itself on.
const FIRST_CHECK_SHARE: usize = 5;

/// Share of the (latest [`NEIGHBOUR_ROWS`]) rows whose observed bin is their nearest
/// neighbour's, in standardised features.
fn neighbour_agreement(x: &[f32], width: usize, observed: &[u32]) -> f64 {
    let from = observed.len().saturating_sub(NEIGHBOUR_ROWS);
    if observed.len() - from < 2 {
        return 0.0;
    }
    let neighbours = nearest_neighbours(&standardised(&x[from * width..], width), width);
    let same = neighbours.iter().enumerate().filter(|&(i, &j)| observed[from + i] == observed[from + j]).count();
    same as f64 / neighbours.len() as f64
}

/// A moved reward is *unsure* when the critic finds its new bin less than twice as
/// likely as the observed one (ln 2 nats): the share a user should watch, margin or not.
pub const UNSURE_NATS: f32 = std::f32::consts::LN_2;

/// Corrected rewards, how many of them the margin kept as observed, and how many
/// moved with low confidence (below [`UNSURE_NATS`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Corrected {
    pub rewards: Vec<f32>,
    pub held: u64,
    pub unsure: u64,
}

impl Corrected {
    /// Rewards from a method without a margin or a posterior (nothing held or unsure).
    pub fn unheld(rewards: Vec<f32>) -> Self {
        Corrected { rewards, held: 0, unsure: 0 }
    }
}

/// Moves each reward to the bin `decode` picks from its row of one critic's
/// logits, unless that bin's log-probability beats the observed bin's by less
/// than `margin` (then the reward is kept, and counted as held). A moved reward
/// whose lead is below [`UNSURE_NATS`] is counted as unsure. With `clip`, a reward
/// outside the range counts as in its edge bin (the training target) and moves
/// only if the critic names another bin; without, its unclipped bin is off the grid
/// and it always comes back inside (an estimated range: an outlier is suspect).
/// The posterior decoder weighs the observed bin itself (noise and temperature from
/// `check`; without one it decodes by the mode, and with a guessing critic it moves
/// nothing); a reward it keeps where the mode differs is held. `gated` keeps every
/// reward (those the decoder would move are held).
#[allow(clippy::too_many_arguments)]
fn correct_rows(
    out: &[f32],
    disc: &Discretization,
    decode: &Decode,
    check: Option<SelfCheck>,
    gated: bool,
    margin: f32,
    clip: bool,
    rewards: &[f32],
) -> Corrected {
    let n = out.len() / rewards.len();
    let (mut probs, mut scaled) = (vec![0.0f32; n], vec![0.0f32; n]);
    let (mut held, mut unsure) = (0, 0);
    let rewards = out
        .chunks_exact(n)
        .zip(rewards)
        .map(|(logits, &r)| {
            let label = if clip { i64::from(disc.target(r)) } else { disc.label(r) };
            let from = usize::try_from(label).ok().filter(|&f| f < n);
            let to = match (decode, from, check) {
                (Decode::Posterior, Some(f), Some(check)) => {
                    let to = if check.guessing() {
                        f
                    } else {
                        let inv = (1.0 / check.temperature) as f32;
                        scaled.iter_mut().zip(logits).for_each(|(s, &l)| *s = l * inv);
                        softmax(&scaled, &mut probs);
                        posterior_bin(&probs, f, check.noise(n))
                    };
                    if to == f && argmax(logits) != f {
                        held += 1;
                    }
                    to
                }
                _ => decode.bin(logits, &mut probs),
            };
            if gated {
                held += u64::from(from != Some(to));
                return r;
            }
            // ln p(to) - ln p(from) is the logits' difference; an observed bin off the grid
            // has no probability, so its reward always moves.
            let lead = from.filter(|&f| f != to).map(|f| logits[to] - logits[f]);
            match lead {
                // margin 0 is the plain decoder: a likelihood decode may pick a bin of lower probability.
                Some(lead) if margin > 0.0 && lead < margin => {
                    held += 1;
                    return r;
                }
                Some(lead) if lead < UNSURE_NATS => unsure += 1,
                _ => {}
            }
            disc.shift_from(r, label, to as u32)
        })
        .collect();
    Corrected { rewards, held, unsure }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn logits_of(probs: &[f32]) -> Vec<f32> {
        probs.iter().map(|p| p.ln()).collect()
    }

    #[test]
    fn a_batch_trained_in_two_halves_gets_the_whole_batch_cross_entropy_gradient() {
        use rand::{RngExt, SeedableRng};
        // One member trains its batch in two halves; the same member beside a copy of
        // itself trains it whole. Each half's loss gradient must be scaled by the batch.
        let spec = |outputs| EnsembleSpec { input: 3, hidden: vec![8], outputs };
        let one = Ensemble::new(spec(vec![5]), 1);
        let mut pair = Ensemble::new(spec(vec![5, 5]), 2);
        pair.set_params([one.params(), one.params()].concat()).unwrap();
        let rows = 2 * 1024 + 3;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let x: Vec<f32> = (0..rows * 3).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let targets: Vec<u32> = (0..rows).map(|_| rng.random_range(0..5)).collect();
        let gradient = |net: &Ensemble| {
            let (mut ws, mut grads) = (Workspace::default(), vec![0.0f32; net.params().len()]);
            net.forward_backward(&x, rows, &mut ws, &mut grads, |_, block, out, d_out| {
                cross_entropy_grad(out, &targets[block], rows, false, d_out)
            });
            grads
        };
        let (halves, whole) = (gradient(&one), gradient(&pair));
        for (i, (a, b)) in halves.iter().zip(&whole).enumerate() {
            assert!((a - b).abs() <= 1e-6 + 1e-4 * b.abs(), "parameter {i}: halves {a}, whole {b}");
        }
    }

    #[test]
    fn added_bins_keep_what_the_critic_learned_of_the_old_ones() {
        let settings = ClassifierSettings {
            lr: 1e-2,
            steps: 30,
            loss: Loss::Plain,
            selector: Selector::Paper,
            vote_decay: 0.9,
            clip_outliers: false,
            decoding: Decoding::Mode { margin: 0.0 },
            seed: 1,
        };
        let mut c = Classifier::new(2, vec![8], vec![4], settings, RangeSource::Known(0.0, 2.0), Decode::Mode);
        let x: Vec<f32> = (0..200).map(|i| (i as f32 * 0.37).sin()).collect();
        let rewards: Vec<f32> = x.chunks_exact(2).map(|p| (p[0] + 1.0).clamp(0.0, 1.99)).collect();
        c.fit_round(&x, &rewards, rewards.len(), &Anchors::default(), &|| false).unwrap();
        let logits = |c: &Classifier| {
            let mut ws = Workspace::default();
            c.ensemble.forward(&x, rewards.len(), 0..1, &mut ws);
            ws.output(0).to_vec()
        };
        let (before, moments) = (logits(&c), c.adam.m.clone());
        c.extend_bins(2, 1, 7);
        let after = logits(&c);
        assert_eq!(c.candidates, vec![7]);
        assert_eq!(c.range, Some((-1.0, 2.5)), "the range grows by whole bins of 0.5");
        for (old, new) in before.chunks_exact(4).zip(after.chunks_exact(7)) {
            assert_eq!(old, &new[2..6], "old bin k is bin k + 2, its logit unchanged");
        }
        let head_bias = |c: &Classifier, n: usize| c.ensemble.params()[c.ensemble.params().len() - n..].to_vec();
        let bias = head_bias(&c, 7);
        let lowest_kept = bias[2..6].iter().copied().fold(f32::INFINITY, f32::min);
        assert!([0, 1, 6].iter().all(|&j| bias[j] == lowest_kept), "new bins start at the lowest bias: {bias:?}");
        // The hidden layer's moments are carried as they were; the new units' are zero.
        let hidden = 2 * 8 + 8;
        assert_eq!(&c.adam.m[..hidden], &moments[..hidden]);
        assert_eq!(c.adam.m.len(), c.ensemble.params().len());
        assert!(c.adam.m[hidden..hidden + 16].iter().all(|&m| m == 0.0), "units 0-1: fresh");
        assert_eq!(&c.adam.m[hidden + 16..hidden + 48], &moments[hidden..hidden + 32], "units 2-5 are the old 0-3");
        // And it trains on in its new bins.
        assert!(c.fit_round(&x, &rewards, rewards.len(), &Anchors::default(), &|| false).is_some());
        assert_eq!(c.adam.step, 60);
    }

    #[test]
    fn likelihood_decoding_finds_the_row_where_the_mode_does_not() {
        // Row 1 peaks off its diagonal (0.5 on bin 2): its mode names bin 2.
        let c = vec![vec![0.8, 0.1, 0.1], vec![0.2, 0.3, 0.5], vec![0.1, 0.1, 0.8]];
        let likelihood = Decode::likelihood(&c);
        let mut probs = vec![0.0; 3];
        for (y, row) in c.iter().enumerate() {
            let row: Vec<f32> = row.iter().map(|&v| v as f32).collect();
            assert_eq!(likelihood.bin(&logits_of(&row), &mut probs), y, "row {y}");
        }
        assert_eq!(Decode::Mode.bin(&logits_of(&[0.2, 0.3, 0.5]), &mut probs), 2);
    }

    #[test]
    fn mixture_decoding_finds_the_row_where_the_mode_does_not() {
        let c = vec![vec![0.8, 0.1, 0.1], vec![0.2, 0.3, 0.5], vec![0.1, 0.1, 0.8]];
        let mut probs = vec![0.0; 3];
        for (y, row) in c.iter().enumerate() {
            let row: Vec<f32> = row.iter().map(|&v| v as f32).collect();
            assert_eq!(Decode::mixture(&c).bin(&logits_of(&row), &mut probs), y, "row {y}");
        }
    }

    /// A GCM matrix as the synthetic tasks draw it.
    fn gcm(n: usize, omega: f64, seed: u64) -> Vec<Vec<f64>> {
        use rand::SeedableRng;
        reward_critic_synthetic::gcm_matrix(n, omega, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed))
    }

    #[test]
    fn on_blends_of_two_rows_the_mixture_names_the_heavier_and_the_likelihood_may_not() {
        // A critic near a bin edge predicts a blend of two rows: 55% of row a, 45% of row b.
        let c = gcm(17, 0.5, 3);
        let (likelihood, mixture) = (Decode::likelihood(&c), Decode::mixture(&c));
        let mut probs = vec![0.0; 17];
        let (mut by_likelihood, mut by_mixture, mut pairs) = (0, 0, 0);
        for a in 0..17 {
            for b in (0..17).filter(|&b| b != a) {
                let p: Vec<f32> = (0..17).map(|k| (0.55 * c[a][k] + 0.45 * c[b][k]) as f32).collect();
                by_likelihood += usize::from(likelihood.bin(&logits_of(&p), &mut probs) == a);
                by_mixture += usize::from(mixture.bin(&logits_of(&p), &mut probs) == a);
                pairs += 1;
            }
        }
        assert_eq!(by_mixture, pairs, "the mixture named the heavier row in {by_mixture} of {pairs} blends");
        assert!(by_likelihood < pairs, "the likelihood named it in all {pairs} (the case this test documents is gone)");
    }

    #[test]
    fn mixture_decoding_keeps_zero_entries_exact() {
        // CartPole's flip matrix: the likelihood charges bin 0's zero entry 20.7 nats
        // (the floor), so it answers 1 unless p(1) < 0.056; the mixture weighs the rows.
        let c = [vec![1.0, 0.0], vec![0.3, 0.7]];
        let (likelihood, mixture) = (Decode::likelihood(&c), Decode::mixture(&c));
        let mut probs = vec![0.0; 2];
        assert_eq!(mixture.bin(&logits_of(&[0.3, 0.7]), &mut probs), 1);
        assert_eq!(mixture.bin(&logits_of(&[0.99, 0.01]), &mut probs), 0);
        assert_eq!(mixture.bin(&logits_of(&[0.9, 0.1]), &mut probs), 0, "mostly row 0: 0.9 = w + 0.3 (1 - w)");
        assert_eq!(likelihood.bin(&logits_of(&[0.9, 0.1]), &mut probs), 1, "the floor decides");
        assert!(probs.iter().all(|p| p.is_finite()));
    }

    #[test]
    fn likelihood_decoding_handles_zero_entries() {
        // CartPole's flip matrix: bin 0 never is the truth, so row 0 is [1, 0].
        let likelihood = Decode::likelihood(&[vec![1.0, 0.0], vec![0.3, 0.7]]);
        let mut probs = vec![0.0; 2];
        assert_eq!(likelihood.bin(&logits_of(&[0.3, 0.7]), &mut probs), 1);
        assert_eq!(likelihood.bin(&logits_of(&[0.99, 0.01]), &mut probs), 0);
        assert!(probs.iter().all(|p| p.is_finite()));
    }

    #[test]
    fn a_margin_keeps_rewards_where_the_mode_barely_differs() {
        // Two bins on [0, 2): observed rewards 0.5 (bin 0) and 1.5 (bin 1).
        let disc = Discretization::new(0.0, 2.0, 2);
        let rows: Vec<f32> = [[0.45f32, 0.55], [0.1, 0.9], [0.9, 0.1], [0.55, 0.45]].iter().flat_map(|p| logits_of(p)).collect();
        let observed = [0.5f32, 0.5, 1.5, 0.5];
        let mode = correct_rows(&rows, &disc, &Decode::Mode, None, false, 0.0, false, &observed);
        assert_eq!((mode.rewards, mode.held), (vec![1.5, 1.5, 0.5, 0.5], 0));
        assert_eq!(mode.unsure, 1, "row 0 moved on a ln ratio of 0.2");
        // With ln 1.5: row 0 (0.55 against 0.45, ln ratio 0.2) stays; rows 1 and 2 (ln 9) move; row 3 agrees.
        let margined = correct_rows(&rows, &disc, &Decode::Mode, None, false, 1.5f32.ln(), false, &observed);
        assert_eq!((margined.rewards, margined.held, margined.unsure), (vec![0.5, 1.5, 0.5, 0.5], 1, 0));
        // The break-even gate keeps every reward; the three the mode would move are held.
        let kept = correct_rows(&rows, &disc, &Decode::Mode, None, true, 0.0, false, &observed);
        assert_eq!((kept.rewards, kept.held, kept.unsure), (observed.to_vec(), 3, 0));
    }

    #[test]
    fn with_a_known_range_a_right_critic_leaves_outliers_where_they_are() {
        // Hopper's preset range [0.5, 6.5] with 6 bins: 7.3 is in bin 5 clipped, 0.2 in bin 0.
        let disc = Discretization::new(0.5, 6.5, 6);
        let sure = |bin: usize| -> Vec<f32> { (0..6).map(|k| if k == bin { 0.0 } else { -9.0 }).collect() };
        let rows: Vec<f32> = [sure(5), sure(0), sure(1)].concat();
        let observed = [7.3f32, 0.2, 0.2];
        let known = correct_rows(&rows, &disc, &Decode::Mode, None, false, 0.0, true, &observed);
        assert_eq!(known.rewards[..2], [7.3, 0.2], "the critic agrees with the clipped bins: nothing moves");
        assert!((known.rewards[2] - 1.2).abs() < 1e-6, "a real move still moves");
        // An estimated range: the unclipped bin is off the grid, so outliers come back inside.
        let estimated = correct_rows(&rows, &disc, &Decode::Mode, None, false, 0.0, false, &observed);
        assert!(
            (estimated.rewards[0] - 6.3).abs() < 1e-5 && (estimated.rewards[1] - 1.2).abs() < 1e-5,
            "{:?}",
            estimated.rewards
        );
    }
}

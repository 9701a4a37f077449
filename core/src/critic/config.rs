//! The one config type of a critic session, with every setting of
//! `docs/algorithms.md` and its default. `validate` checks it whole; errors name the field.

use serde::{Deserialize, Serialize};

use super::error::{invalid, InvalidArgument};

/// Correction method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Pass-through, for A/B runs through the same code path.
    None,
    /// Regression critic (Romoff et al. 2018).
    Re,
    /// Known confusion matrix (Wang et al. 2020).
    SrW,
    /// Confusion matrix estimated by majority vote over discretized keys.
    Sr,
    /// Distributional reward critic, known discretization.
    Drc,
    /// General DRC: unknown discretization and range.
    Gdrc,
}

impl std::str::FromStr for Method {
    type Err = InvalidArgument;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "none" => Method::None,
            "re" => Method::Re,
            "sr_w" => Method::SrW,
            "sr" => Method::Sr,
            "drc" => Method::Drc,
            "gdrc" => Method::Gdrc,
            other => {
                return Err(invalid("method", format!("unknown method {other:?}; expected none, re, sr_w, sr, drc or gdrc")))
            }
        })
    }
}

/// Which parts of a sample form the critic's input, concatenated in this order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Feature {
    Obs,
    Action,
    NextObs,
}

/// Classification loss of DRC/GDRC critics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    /// Plain cross-entropy (the paper's text and Theorem 1). Default: see `docs/algorithms.md`.
    #[default]
    Plain,
    /// The reference code's `(1 + |argmax p - y| / (n - 1)) * CE`.
    Ordinal,
}

/// How GDRC picks a round's candidate from the per-candidate cross-entropies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Selector {
    /// The paper's rule: the first rise of the CE differences (`docs/algorithms.md`).
    /// Default: with the min/max range it wins the selector suite overall
    /// (`benchmarks/README.md`), most clearly with continuous features.
    #[default]
    Paper,
    /// The plateau after the knee of the CE curve, entered at its first
    /// candidate, then the lowest CE from there (`select::knee_rule`). Better
    /// when states repeat (the suite's finite-key tasks), worse otherwise.
    Knee,
}

/// How GDRC lays out its bins.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Bins {
    /// Estimate the spacing the perturbation moves rewards along and lay one
    /// critic's bins on it; pass rewards through where no lattice shows
    /// (`critic::lattice`). Default: it wins the MuJoCo replay suite
    /// (`benchmarks/README.md`).
    Lattice,
    /// The paper: one critic per candidate bin count over the estimated range,
    /// chosen by `selector` and discounted votes.
    Candidates,
}

/// How GDRC estimates the range of the discretization from observed rewards.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RangeEstimate {
    /// The low/high percentiles of the window, as the paper.
    #[default]
    Percentile,
    /// The percentiles extrapolated to the edge of the support: `lo = 2 p_lo - p_2lo`
    /// (and mirrored at the top). Percentiles sit inside the support by about
    /// `p/100` of the range; a locally flat density puts the edge one more such
    /// step out, so this removes that bias while staying robust to outliers.
    Edge,
}

/// The value each bin stands for in SR / SR_W's `phi = C^-1 R`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BinValue {
    /// The bin's centre. Default: with the centred discrete-reward ranges of
    /// `docs/algorithms.md` (every reward value inside its own bin), the centre is the
    /// reward value itself, so `phi` is unbiased for the true reward.
    #[default]
    Center,
    /// The bin's upper edge, as the paper writes `R` (`docs/algorithms.md`; biased by half a bin
    /// for centred discrete rewards).
    UpperEdge,
}

/// DRC with a known confusion matrix: how the critic's predicted distribution
/// over observed bins names the true bin (`docs/algorithms.md`, "Decoding").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MatrixDecoder {
    /// `argmax_y sum_k p_k ln C[y][k]`. The default: the synthetic suite favours the
    /// mixture on continuous states, but Pendulum in the loop favours this one at 4
    /// seeds (`benchmarks/README.md`), so it stays.
    #[default]
    Likelihood,
    /// The heaviest row of the mixture `p ~ pi C` (`pi` by EM).
    Mixture,
}

/// DRC without a confusion matrix and GDRC: how a reward's true bin is named.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Decoding {
    /// The mode of the critic's distribution of observed bins (the paper).
    #[default]
    Mode,
    /// The Bayes choice given the critic and the observed reward, under symmetric
    /// noise of the strength the held-out self-check estimates
    /// (`critic::posterior`): a critic too weak to trust leaves rewards as observed.
    Posterior,
}

impl MatrixDecoder {
    /// What a stored state without the setting decoded with.
    fn stored_before_the_setting() -> Self {
        MatrixDecoder::Likelihood
    }
}

/// Every setting of a critic session. Optional fields left `None` take the
/// method's default (see the accessors).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CriticConfig {
    pub method: Method,
    pub obs_dim: usize,
    /// Width of the action vector (discrete actions arrive one-hot encoded).
    pub act_dim: usize,
    #[serde(default = "default_features")]
    pub features: Vec<Feature>,
    /// DRC, SR_W, SR: number of bins (required).
    #[serde(default)]
    pub n_bins: Option<u32>,
    /// DRC, SR_W, SR: `(lo, hi)` of the discretization (required). GDRC: when
    /// given, a known range replaces the percentile estimate.
    #[serde(default)]
    pub reward_range: Option<(f32, f32)>,
    /// GDRC: how the bins are laid out. Default `lattice` for new sessions; a
    /// stored config without the field predates it and keeps `candidates`.
    #[serde(default = "stored_bins")]
    pub bins: Bins,
    /// GDRC candidate bin counts, increasing (`bins = candidates`). Default `2, 4, ..., 18`.
    #[serde(default = "default_candidates")]
    pub candidates: Vec<u32>,
    /// SR_W: the known `n_bins x n_bins` confusion matrix, rows sum to 1 (required).
    /// DRC: optional; when given, a reward's true bin is the row of this matrix
    /// that best explains the critic's predicted distribution (likelihood), not
    /// that distribution's mode: right even where rows peak off the diagonal.
    #[serde(default)]
    pub confusion_matrix: Option<Vec<Vec<f64>>>,
    /// Hidden widths. Default 256x256 (DRC/GDRC), 64x64 (RE).
    #[serde(default)]
    pub hidden: Option<Vec<usize>>,
    #[serde(default = "default_lr")]
    pub lr: f32,
    /// Full-batch Adam steps per round. Default 40 (DRC/GDRC), 80 (RE).
    #[serde(default)]
    pub train_steps: Option<u32>,
    #[serde(default)]
    pub loss: Loss,
    #[serde(default)]
    pub selector: Selector,
    /// GDRC: every vote is multiplied by this before each round's vote.
    #[serde(default = "default_vote_decay")]
    pub vote_decay: f64,
    /// GDRC: low and high percentiles (0..100) of the range window. Default 0,
    /// 100 (min and max): under GCM the observed rewards stay inside the
    /// discretization's range, and the paper's 1/99 shrink it by ~1% a side,
    /// which misaligns every bin (`benchmarks/README.md`, selector suite).
    #[serde(default = "default_percentiles")]
    pub range_percentiles: (f64, f64),
    /// GDRC: how the range is estimated from the window.
    #[serde(default)]
    pub range_estimate: RangeEstimate,
    /// GDRC: how many recent rewards the range window holds (20 rounds of 4000).
    #[serde(default = "default_range_window")]
    pub range_window: usize,
    /// SR: grid step of the state-action keys used for majority voting.
    #[serde(default = "default_sr_key_step")]
    pub sr_key_step: f32,
    #[serde(default)]
    pub sr_bin_value: BinValue,
    /// DRC/GDRC: move a reward only where the critic's log-probability for the bin
    /// it moves to beats the observed bin's by at least this much (nats: 0.405 is a
    /// probability ratio of 1.5); elsewhere the observed reward is kept
    /// (`Correction::held`). 0: always the mode (the paper).
    #[serde(default)]
    pub margin: f32,
    /// DRC with a `confusion_matrix`: its decoder (elsewhere ignored, and set to the
    /// default by `Critic::new`). A state stored before the setting existed decoded
    /// by likelihood, and loads so.
    #[serde(default = "MatrixDecoder::stored_before_the_setting")]
    pub decoder: MatrixDecoder,
    /// DRC without a matrix and GDRC: mode (the paper) or posterior.
    #[serde(default)]
    pub decoding: Decoding,
    /// Streaming: run a round once this many new training samples arrived.
    #[serde(default)]
    pub round_size: Option<usize>,
    /// Streaming: train on this many most recent samples (default: the round's own).
    #[serde(default)]
    pub replay: Option<usize>,
    #[serde(default)]
    pub seed: u64,
}

fn default_features() -> Vec<Feature> {
    vec![Feature::Obs, Feature::Action]
}
fn stored_bins() -> Bins {
    Bins::Candidates
}
fn default_candidates() -> Vec<u32> {
    (2..=18).step_by(2).collect()
}
fn default_lr() -> f32 {
    1e-3
}
fn default_vote_decay() -> f64 {
    0.9
}
fn default_percentiles() -> (f64, f64) {
    (0.0, 100.0)
}
fn default_range_window() -> usize {
    80_000
}
fn default_sr_key_step() -> f32 {
    0.1
}

/// Upper bound on any width or bin count, to keep a config from asking for
/// absurd allocations.
const MAX_WIDTH: usize = 1 << 16;

impl CriticConfig {
    /// A config with every default for `method` on `obs_dim` / `act_dim` inputs.
    pub fn new(method: Method, obs_dim: usize, act_dim: usize) -> Self {
        CriticConfig {
            method,
            obs_dim,
            act_dim,
            features: default_features(),
            n_bins: None,
            reward_range: None,
            bins: Bins::Lattice,
            candidates: default_candidates(),
            confusion_matrix: None,
            hidden: None,
            lr: default_lr(),
            train_steps: None,
            loss: Loss::default(),
            selector: Selector::default(),
            vote_decay: default_vote_decay(),
            range_percentiles: default_percentiles(),
            range_estimate: RangeEstimate::default(),
            range_window: default_range_window(),
            sr_key_step: default_sr_key_step(),
            sr_bin_value: BinValue::default(),
            margin: 0.0,
            decoder: MatrixDecoder::default(),
            decoding: Decoding::default(),
            round_size: None,
            replay: None,
            seed: 0,
        }
    }

    /// Hidden widths in effect.
    pub fn hidden_widths(&self) -> Vec<usize> {
        self.hidden.clone().unwrap_or_else(|| if self.method == Method::Re { vec![64, 64] } else { vec![256, 256] })
    }

    /// Adam steps per round in effect.
    pub fn steps_per_round(&self) -> u32 {
        self.train_steps.unwrap_or(if self.method == Method::Re { 80 } else { 40 })
    }

    /// Parameters of every network this config builds (weights and biases), in
    /// u64 so absurd widths do not wrap; the lattice critic counted at its most
    /// bins. For admission limits, before anything is allocated.
    pub fn param_count(&self) -> u64 {
        let mlp = |outputs: u64| -> u64 {
            let mut widths: Vec<u64> = vec![self.feature_dim() as u64];
            widths.extend(self.hidden_widths().iter().map(|&h| h as u64));
            widths.push(outputs);
            widths.windows(2).fold(0u64, |acc, w| acc.saturating_add(w[0].saturating_mul(w[1]).saturating_add(w[1])))
        };
        match self.method {
            Method::None | Method::Sr | Method::SrW => 0,
            Method::Re => mlp(1),
            Method::Drc => mlp(self.n_bins.unwrap_or(2) as u64),
            Method::Gdrc if self.bins == Bins::Lattice => mlp(super::methods::gdrc::MAX_BINS as u64),
            Method::Gdrc => self.candidates.iter().fold(0u64, |acc, &n| acc.saturating_add(mlp(n as u64))),
        }
    }

    /// Whether `decoder` applies: DRC with a known confusion matrix.
    pub fn uses_decoder(&self) -> bool {
        self.method == Method::Drc && self.confusion_matrix.is_some()
    }

    /// Whether decoding costs more than the forward pass: the mixture decoder runs
    /// up to 60 EM steps of `n_bins^2` per reward (~30 us a reward at 17 bins).
    pub fn decodes_slowly(&self) -> bool {
        self.uses_decoder() && self.decoder == MatrixDecoder::Mixture
    }

    /// Width of the critic's input vector.
    pub fn feature_dim(&self) -> usize {
        self.features
            .iter()
            .map(|f| match f {
                Feature::Obs | Feature::NextObs => self.obs_dim,
                Feature::Action => self.act_dim,
            })
            .sum()
    }

    /// Checks the whole config.
    ///
    /// # Errors
    /// The first problem found, naming its field.
    pub fn validate(&self) -> Result<(), InvalidArgument> {
        if self.obs_dim == 0 && self.act_dim == 0 {
            return Err(invalid("obs_dim", "obs_dim and act_dim are both 0"));
        }
        if self.obs_dim > MAX_WIDTH || self.act_dim > MAX_WIDTH {
            return Err(invalid("obs_dim", format!("dims above {MAX_WIDTH}")));
        }
        if self.features.is_empty() {
            return Err(invalid("features", "at least one of obs, action, next_obs"));
        }
        for (i, f) in self.features.iter().enumerate() {
            if self.features[..i].contains(f) {
                return Err(invalid("features", format!("{f:?} listed twice")));
            }
        }
        if self.feature_dim() == 0 {
            return Err(invalid("features", "the chosen features have zero width"));
        }
        let hidden = self.hidden_widths();
        if hidden.is_empty() || hidden.iter().any(|&h| h == 0 || h > MAX_WIDTH) {
            return Err(invalid("hidden", format!("need at least one layer, widths 1..={MAX_WIDTH}")));
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(invalid("lr", "must be a positive finite number"));
        }
        if self.steps_per_round() == 0 {
            return Err(invalid("train_steps", "must be at least 1"));
        }
        if let Some(0) = self.round_size {
            return Err(invalid("round_size", "must be at least 1"));
        }
        if let Some(0) = self.replay {
            return Err(invalid("replay", "must be at least 1"));
        }
        if self.replay.is_some() && self.round_size.is_none() {
            return Err(invalid("replay", "needs round_size (streaming rounds)"));
        }
        let needs_discretization = matches!(self.method, Method::Drc | Method::SrW | Method::Sr);
        if needs_discretization {
            match self.n_bins {
                None => return Err(invalid("n_bins", format!("required for {:?}", self.method))),
                Some(n) if n < 2 => return Err(invalid("n_bins", format!("must be at least 2, got {n}"))),
                Some(n) if n as usize > MAX_WIDTH => return Err(invalid("n_bins", format!("at most {MAX_WIDTH}"))),
                _ => {}
            }
            if self.reward_range.is_none() {
                return Err(invalid("reward_range", format!("required for {:?}", self.method)));
            }
        }
        if let Some((lo, hi)) = self.reward_range {
            if !(lo.is_finite() && hi.is_finite()) {
                return Err(invalid("reward_range", "bounds must be finite"));
            }
            if lo >= hi {
                return Err(invalid("reward_range", format!("lo ({lo}) must be below hi ({hi})")));
            }
        }
        if self.method == Method::Gdrc {
            if self.candidates.is_empty() {
                return Err(invalid("candidates", "at least one candidate bin count"));
            }
            for (i, &c) in self.candidates.iter().enumerate() {
                if c < 2 || c as usize > MAX_WIDTH {
                    return Err(invalid(format!("candidates[{i}]"), format!("must be in 2..={MAX_WIDTH}, got {c}")));
                }
                if i > 0 && c <= self.candidates[i - 1] {
                    return Err(invalid("candidates", "must be strictly increasing"));
                }
            }
            if !(self.vote_decay.is_finite() && self.vote_decay > 0.0 && self.vote_decay <= 1.0) {
                return Err(invalid("vote_decay", "must be in (0, 1]"));
            }
            let (p_lo, p_hi) = self.range_percentiles;
            if !(0.0..=100.0).contains(&p_lo) || !(0.0..=100.0).contains(&p_hi) || p_lo >= p_hi {
                return Err(invalid("range_percentiles", "need 0 <= low < high <= 100"));
            }
            if self.range_estimate == RangeEstimate::Edge
                && (2.0 * p_lo >= 100.0 - 2.0 * (100.0 - p_hi) || p_lo <= 0.0 || p_hi >= 100.0)
            {
                return Err(invalid("range_percentiles", "edge estimate needs 0 < 2 low and 2 (100 - high) < 100 - 2 low"));
            }
            if self.range_window == 0 {
                return Err(invalid("range_window", "must be at least 1"));
            }
        }
        if self.method == Method::Sr && !(self.sr_key_step.is_finite() && self.sr_key_step > 0.0) {
            return Err(invalid("sr_key_step", "must be a positive finite number"));
        }
        match (self.method, &self.confusion_matrix) {
            (Method::SrW, None) => return Err(invalid("confusion_matrix", "required for sr_w")),
            (Method::SrW | Method::Drc, Some(c)) => {
                super::methods::confusion::validate_matrix(c, self.n_bins.unwrap_or(0) as usize)?
            }
            (_, Some(_)) => return Err(invalid("confusion_matrix", "only used by sr_w and drc")),
            _ => {}
        }
        if self.margin != 0.0 {
            if !matches!(self.method, Method::Drc | Method::Gdrc) {
                return Err(invalid("margin", "only used by drc and gdrc"));
            }
            if !(self.margin.is_finite() && self.margin >= 0.0) {
                return Err(invalid("margin", "must be a non-negative number (nats)"));
            }
            if self.confusion_matrix.is_some() {
                return Err(invalid("margin", "decoding with a confusion_matrix has no margin"));
            }
        }
        if self.decoding == Decoding::Posterior {
            if !matches!(self.method, Method::Drc | Method::Gdrc) || self.confusion_matrix.is_some() {
                return Err(invalid("decoder", "posterior is for drc without a confusion_matrix and gdrc"));
            }
            if self.margin != 0.0 {
                return Err(invalid("margin", "the posterior decoder weighs the observed reward itself: no margin"));
            }
        }
        Ok(())
    }
}

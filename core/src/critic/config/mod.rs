//! The config of a critic session, in two shapes.
//!
//! [`CriticConfig`] is what a critic runs on: the settings every method shares, and the
//! method's own in [`MethodConfig`], so a setting exists only where it means something
//! (a margin only where a critic decodes, a confusion matrix only for SR_W and DRC).
//! [`FlatConfig`] holds the same settings in one flat struct, as the wire message and the
//! stored state carry them; `CriticConfig::try_from(flat)` checks the cross-field rules
//! ([`FlatConfig::validate`]) and keeps what the method uses. The stored shape and its
//! migrations live on `FlatConfig` alone (`flat.rs`), versioned with the state.

mod flat;

use serde::{Deserialize, Serialize};

pub use flat::{BinsKind, DecodingKind, FlatConfig, DEFAULT_LATTICE_HOLD, MAX_RANGE_WINDOW};

use super::error::InvalidArgument;
use super::methods::labels::Discretization;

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

impl Method {
    /// The method's name in the API (`"drc"`), for messages a user reads.
    pub fn name(self) -> &'static str {
        match self {
            Method::None => "none",
            Method::Re => "re",
            Method::SrW => "sr_w",
            Method::Sr => "sr",
            Method::Drc => "drc",
            Method::Gdrc => "gdrc",
        }
    }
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
                return Err(super::error::invalid(
                    "method",
                    format!("unknown method {other:?}; expected none, re, sr_w, sr, drc or gdrc"),
                ))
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
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decoding {
    /// The mode of the critic's distribution of observed bins (the paper). A reward
    /// moves only where the mode's log-probability beats the observed bin's by at least
    /// `margin` nats (0.405: a probability ratio of 1.5); elsewhere it is kept
    /// (`Correction::held`). Margin 0: always the mode.
    Mode { margin: f32 },
    /// The Bayes choice given the critic and the observed reward, under symmetric
    /// noise of the strength the held-out self-check estimates
    /// (`critic::posterior`): a critic too weak to trust leaves rewards as observed.
    Posterior,
    /// The mode, behind the break-even gate (`SelfCheck::break_even`): the critic
    /// corrects only while its check on samples it had not trained on shows it more
    /// often right than the observations; a new critic leaves a fifth of its first
    /// round out of training to check itself on. Opt-in.
    Gated,
}

impl Default for Decoding {
    fn default() -> Self {
        Decoding::Mode { margin: 0.0 }
    }
}

/// DRC: how a reward's true bin is named.
#[derive(Clone, Debug, PartialEq)]
pub enum DrcDecoding {
    /// From the critic's distribution alone, or with the observed reward.
    Critic(Decoding),
    /// The row of the known `n_bins x n_bins` confusion matrix (rows: true bin, rows
    /// sum to 1) that best explains the critic's predicted distribution, not that
    /// distribution's mode: right even where rows peak off the diagonal.
    Matrix { confusion_matrix: Vec<Vec<f64>>, decoder: MatrixDecoder },
}

/// DRC: the paper's distributional critic on a known discretization.
#[derive(Clone, Debug, PartialEq)]
pub struct DrcConfig {
    pub discretization: Discretization,
    pub loss: Loss,
    pub decoding: DrcDecoding,
}

/// GDRC: one critic per candidate bin count, the paper's general form.
#[derive(Clone, Debug, PartialEq)]
pub struct CandidateBins {
    /// Candidate bin counts, increasing. Default `2, 4, ..., 18`.
    pub counts: Vec<u32>,
    pub selector: Selector,
    /// Every vote is multiplied by this before each round's vote.
    pub vote_decay: f64,
    /// Low and high percentiles (0..100) of the range window. Default 0, 100 (min and
    /// max): under GCM the observed rewards stay inside the discretization's range, and
    /// the paper's 1/99 shrink it by ~1% a side, which misaligns every bin
    /// (`benchmarks/README.md`, selector suite).
    pub range_percentiles: (f64, f64),
    pub range_estimate: RangeEstimate,
}

impl Default for CandidateBins {
    fn default() -> Self {
        CandidateBins {
            counts: flat::default_candidates(),
            selector: Selector::default(),
            vote_decay: flat::default_vote_decay(),
            range_percentiles: flat::default_percentiles(),
            range_estimate: RangeEstimate::default(),
        }
    }
}

/// GDRC: how the bins are laid out.
#[derive(Clone, Debug, PartialEq)]
pub enum Bins {
    /// Estimate the spacing the perturbation moves rewards along and lay one
    /// critic's bins on it; pass rewards through where no lattice shows
    /// (`critic::lattice`). Default: it wins the MuJoCo replay suite
    /// (`benchmarks/README.md`).
    Lattice {
        /// Rounds in a row that may find no lattice while the critic of the last one
        /// found keeps training and correcting (`Regime::Held`); 0: rewards pass
        /// through from the first such round.
        hold: u32,
    },
    /// The paper: one critic per candidate bin count over the estimated range,
    /// chosen by `selector` and discounted votes.
    Candidates(CandidateBins),
}

/// GDRC: the critic that knows neither the discretization nor the noise.
#[derive(Clone, Debug, PartialEq)]
pub struct GdrcConfig {
    pub bins: Bins,
    /// When given, a known range replaces the estimate from observed rewards.
    pub reward_range: Option<(f32, f32)>,
    /// How many recent rewards the range window holds (20 rounds of 4000).
    pub range_window: usize,
    pub loss: Loss,
    pub decoding: Decoding,
}

impl Default for GdrcConfig {
    fn default() -> Self {
        GdrcConfig {
            bins: Bins::Lattice { hold: flat::DEFAULT_LATTICE_HOLD },
            reward_range: None,
            range_window: flat::default_range_window(),
            loss: Loss::default(),
            decoding: Decoding::default(),
        }
    }
}

/// A method and the settings that belong to it.
#[derive(Clone, Debug, PartialEq)]
pub enum MethodConfig {
    None,
    Re,
    /// SR_W: the confusion matrix is known (`n_bins x n_bins`, rows sum to 1).
    SrW {
        discretization: Discretization,
        confusion_matrix: Vec<Vec<f64>>,
        bin_value: BinValue,
    },
    /// SR: the matrix is estimated by majority vote over state-action keys on a grid of
    /// `key_step`.
    Sr {
        discretization: Discretization,
        key_step: f32,
        bin_value: BinValue,
    },
    Drc(DrcConfig),
    Gdrc(GdrcConfig),
}

impl MethodConfig {
    pub fn method(&self) -> Method {
        match self {
            MethodConfig::None => Method::None,
            MethodConfig::Re => Method::Re,
            MethodConfig::SrW { .. } => Method::SrW,
            MethodConfig::Sr { .. } => Method::Sr,
            MethodConfig::Drc(_) => Method::Drc,
            MethodConfig::Gdrc(_) => Method::Gdrc,
        }
    }

    /// DRC with every default on `discretization`.
    pub fn drc(discretization: Discretization) -> Self {
        MethodConfig::Drc(DrcConfig { discretization, loss: Loss::default(), decoding: DrcDecoding::Critic(Decoding::default()) })
    }

    /// GDRC with every default.
    pub fn gdrc() -> Self {
        MethodConfig::Gdrc(GdrcConfig::default())
    }
}

/// Every setting of a critic session: what every method shares, and the method's
/// own. Optional fields left `None` take the method's default (see the accessors).
#[derive(Clone, Debug, PartialEq)]
pub struct CriticConfig {
    pub method: MethodConfig,
    pub obs_dim: usize,
    /// Width of the action vector (discrete actions arrive one-hot encoded).
    pub act_dim: usize,
    pub features: Vec<Feature>,
    /// Hidden widths. Default 128x128 (GDRC on the lattice), 256x256 (DRC, GDRC's
    /// candidates), 64x64 (RE).
    pub hidden: Option<Vec<usize>>,
    /// Adam's learning rate. Default 2e-3 (GDRC on the lattice), 1e-3 otherwise.
    pub lr: Option<f32>,
    /// Full-batch Adam steps per round. Default 40 (DRC/GDRC), 80 (RE).
    pub train_steps: Option<u32>,
    /// Streaming: run a round once this many new training samples arrived.
    pub round_size: Option<usize>,
    /// Streaming: train on this many most recent samples (default: the round's own).
    pub replay: Option<usize>,
    pub seed: u64,
}

impl TryFrom<FlatConfig> for CriticConfig {
    type Error = InvalidArgument;

    /// The flat settings checked as a whole ([`FlatConfig::validate`]); what the method
    /// does not use is dropped.
    fn try_from(flat: FlatConfig) -> Result<Self, InvalidArgument> {
        flat.validate()?;
        Ok(flat.into_typed())
    }
}

impl CriticConfig {
    /// A config with every shared default for `method` on `obs_dim` / `act_dim` inputs.
    pub fn new(method: MethodConfig, obs_dim: usize, act_dim: usize) -> Self {
        CriticConfig {
            method,
            obs_dim,
            act_dim,
            features: flat::default_features(),
            hidden: None,
            lr: None,
            train_steps: None,
            round_size: None,
            replay: None,
            seed: 0,
        }
    }

    /// The method, without its settings.
    pub fn method(&self) -> Method {
        self.method.method()
    }

    /// Checks the whole config (the rules of [`FlatConfig::validate`]).
    ///
    /// # Errors
    /// The first problem found, naming its field.
    pub fn validate(&self) -> Result<(), InvalidArgument> {
        FlatConfig::from(self).validate()
    }

    /// Hidden widths in effect.
    pub fn hidden_widths(&self) -> Vec<usize> {
        hidden_in_effect(self.method(), self.on_lattice(), self.hidden.as_deref())
    }

    /// Adam's learning rate in effect.
    pub fn learning_rate(&self) -> f32 {
        lr_in_effect(self.on_lattice(), self.lr)
    }

    /// GDRC on the lattice (its critic's defaults are its own).
    fn on_lattice(&self) -> bool {
        matches!(self.method, MethodConfig::Gdrc(GdrcConfig { bins: Bins::Lattice { .. }, .. }))
    }

    /// Adam steps per round in effect.
    pub fn steps_per_round(&self) -> u32 {
        steps_in_effect(self.method(), self.train_steps)
    }

    /// The range the user gave: the discretization's (SR_W, SR, DRC) or GDRC's known one.
    pub fn known_range(&self) -> Option<(f32, f32)> {
        match &self.method {
            MethodConfig::SrW { discretization: d, .. } | MethodConfig::Sr { discretization: d, .. } => Some((d.lo, d.hi)),
            MethodConfig::Drc(drc) => Some((drc.discretization.lo, drc.discretization.hi)),
            MethodConfig::Gdrc(g) => g.reward_range,
            MethodConfig::None | MethodConfig::Re => None,
        }
    }

    /// DRC with a known confusion matrix: the matrix and its decoder.
    pub fn matrix_decoding(&self) -> Option<(&[Vec<f64>], MatrixDecoder)> {
        match &self.method {
            MethodConfig::Drc(DrcConfig { decoding: DrcDecoding::Matrix { confusion_matrix, decoder }, .. }) => {
                Some((confusion_matrix, *decoder))
            }
            _ => None,
        }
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
        match &self.method {
            MethodConfig::None | MethodConfig::Sr { .. } | MethodConfig::SrW { .. } => 0,
            MethodConfig::Re => mlp(1),
            MethodConfig::Drc(drc) => mlp(drc.discretization.n as u64),
            MethodConfig::Gdrc(GdrcConfig { bins: Bins::Lattice { .. }, .. }) => mlp(super::methods::gdrc::MAX_BINS as u64),
            MethodConfig::Gdrc(GdrcConfig { bins: Bins::Candidates(c), .. }) => {
                c.counts.iter().fold(0u64, |acc, &n| acc.saturating_add(mlp(n as u64)))
            }
        }
    }

    /// The most memory, in bytes, a session of this config keeps between calls, from
    /// its config alone: what the memory limits charge it at create, so that sessions
    /// admitted under a total cannot grow past it however they are fed.
    ///
    /// Counted: parameters with Adam's two moments; the streaming buffer at its largest
    /// (the replay window, or a round's pending samples); GDRC's reward and pair windows;
    /// the round history. Not counted: the working memory of a call in progress (its
    /// batch, and for a round the copy it trains and its activations), which lasts only
    /// while it runs and is bounded by `--max-concurrent-rounds` and `--max-batch-samples`.
    pub fn memory_bound(&self) -> u64 {
        const F32: u64 = 4;
        let params = self.param_count().saturating_mul(3 * F32);
        let next = if self.features.contains(&Feature::NextObs) { self.obs_dim as u64 } else { 0 };
        // A buffered row: its floats and its trusted flag.
        let row = F32 * (self.obs_dim as u64 + next + self.act_dim as u64 + 1) + 1;
        let kept = self.replay.unwrap_or(0).max(self.round_size.unwrap_or(0)) as u64;
        let buffer = kept.saturating_mul(row);
        let windows = match &self.method {
            MethodConfig::Gdrc(g) => F32 * (g.range_window as u64 + super::methods::gdrc::PAIR_WINDOW_VALUES as u64),
            _ => 0,
        };
        // A round record with every per-candidate list (9 candidates) is under 1 KiB.
        let history = (crate::critic::HISTORY_LIMIT as u64) * 1024;
        let anchors = crate::critic::methods::anchors::Anchors::memory_bound(self.feature_dim());
        params.saturating_add(buffer).saturating_add(windows).saturating_add(history).saturating_add(anchors)
    }

    /// Whether decoding costs more than the forward pass: the mixture decoder runs
    /// up to 60 EM steps of `n_bins^2` per reward (~30 us a reward at 17 bins).
    pub fn decodes_slowly(&self) -> bool {
        matches!(self.matrix_decoding(), Some((_, MatrixDecoder::Mixture)))
    }

    /// Width of the critic's input vector.
    pub fn feature_dim(&self) -> usize {
        feature_width(&self.features, self.obs_dim, self.act_dim)
    }
}

/// Hidden widths in effect for `method` (`lattice`: GDRC on the lattice); both config
/// shapes resolve them here.
///
/// The lattice critic's defaults, 128x128 at a learning rate of 2e-3, train a round in
/// under a third of 256x256's multiply-adds and recover at least as many rewards on
/// the replay suite: 256x256 at 1e-3 had not converged in 40 steps a round
/// (`benchmarks/README.md`, "A round at a third of the compute").
fn hidden_in_effect(method: Method, lattice: bool, hidden: Option<&[usize]>) -> Vec<usize> {
    let default = match method {
        Method::Re => vec![64, 64],
        _ if lattice => vec![128, 128],
        _ => vec![256, 256],
    };
    hidden.map_or(default, <[usize]>::to_vec)
}

/// Adam's learning rate in effect (`lattice`: GDRC on the lattice; see [`hidden_in_effect`]).
fn lr_in_effect(lattice: bool, lr: Option<f32>) -> f32 {
    lr.unwrap_or(if lattice { 2e-3 } else { 1e-3 })
}

/// Adam steps per round in effect for `method`.
fn steps_in_effect(method: Method, train_steps: Option<u32>) -> u32 {
    train_steps.unwrap_or(if method == Method::Re { 80 } else { 40 })
}

/// Width of the critic's input: the chosen features' widths added up.
fn feature_width(features: &[Feature], obs_dim: usize, act_dim: usize) -> usize {
    features
        .iter()
        .map(|f| match f {
            Feature::Obs | Feature::NextObs => obs_dim,
            Feature::Action => act_dim,
        })
        .sum()
}

//! The flat shape of a config: every setting in one struct, as the wire message and the
//! stored state (version 1) carry it. Its serde defaults are the stored state's
//! migrations: a field a state written before the setting existed lacks takes the value
//! that state ran with. Changing a field's meaning here needs a new state version.

use serde::{Deserialize, Serialize};

use super::{
    BinValue, Bins, CandidateBins, CriticConfig, Decoding, DrcConfig, DrcDecoding, Feature, GdrcConfig, Loss, MatrixDecoder,
    Method, MethodConfig, RangeEstimate, Selector,
};
use crate::critic::error::{invalid, InvalidArgument};
use crate::critic::methods::labels::Discretization;

/// GDRC's bin layout, by name (the settings of each are in [`Bins`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BinsKind {
    Lattice,
    Candidates,
}

/// DRC without a matrix and GDRC: the decoding, by name ([`Decoding`]; its margin is
/// [`FlatConfig::margin`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DecodingKind {
    #[default]
    Mode,
    Posterior,
    Gated,
}

/// What a stored state without the setting decoded with.
fn stored_decoder() -> MatrixDecoder {
    MatrixDecoder::Likelihood
}

/// Every setting of a critic session in one flat struct; which apply depends on
/// `method` ([`CriticConfig`] says it by its shape). Optional fields left `None` take
/// the method's default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlatConfig {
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
    pub bins: BinsKind,
    /// GDRC candidate bin counts, increasing (`bins = candidates`). Default `2, 4, ..., 18`.
    #[serde(default = "default_candidates")]
    pub candidates: Vec<u32>,
    /// SR_W: the known `n_bins x n_bins` confusion matrix, rows sum to 1 (required).
    /// DRC: optional; when given, a reward's true bin is the row of this matrix
    /// that best explains the critic's predicted distribution (likelihood), not
    /// that distribution's mode: right even where rows peak off the diagonal.
    #[serde(default)]
    pub confusion_matrix: Option<Vec<Vec<f64>>>,
    /// Hidden widths. Default 128x128 (GDRC on the lattice), 256x256 (DRC, GDRC's
    /// candidates), 64x64 (RE).
    #[serde(default)]
    pub hidden: Option<Vec<usize>>,
    /// Adam's learning rate. Default 2e-3 (GDRC on the lattice), 1e-3 otherwise. A
    /// state stored before it had a default of its own trained at 1e-3, and loads so.
    #[serde(default = "stored_lr")]
    pub lr: Option<f32>,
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
    /// GDRC on the lattice: rounds in a row without a lattice through which the
    /// last one found keeps correcting. A state stored before the setting existed
    /// passed rewards through at once, and loads so.
    #[serde(default)]
    pub lattice_hold: u32,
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
    /// DRC with a `confusion_matrix`: its decoder (elsewhere ignored: the typed config
    /// has no place for it, so it comes back at the default). A state stored before the setting existed decoded
    /// by likelihood, and loads so.
    #[serde(default = "stored_decoder")]
    pub decoder: MatrixDecoder,
    /// DRC without a matrix and GDRC: mode (the paper) or posterior.
    #[serde(default)]
    pub decoding: DecodingKind,
    /// Streaming: run a round once this many new training samples arrived.
    #[serde(default)]
    pub round_size: Option<usize>,
    /// Streaming: train on this many most recent samples (default: the round's own).
    #[serde(default)]
    pub replay: Option<usize>,
    #[serde(default)]
    pub seed: u64,
}

pub(super) fn default_features() -> Vec<Feature> {
    vec![Feature::Obs, Feature::Action]
}
fn stored_bins() -> BinsKind {
    BinsKind::Candidates
}
pub(super) fn default_candidates() -> Vec<u32> {
    (2..=18).step_by(2).collect()
}
fn stored_lr() -> Option<f32> {
    Some(1e-3)
}
pub(super) fn default_vote_decay() -> f64 {
    0.9
}
pub(super) fn default_percentiles() -> (f64, f64) {
    (0.0, 100.0)
}
/// Rounds a lattice is held through rounds that find none (`Bins::Lattice`).
pub const DEFAULT_LATTICE_HOLD: u32 = 0;
pub(super) fn default_range_window() -> usize {
    80_000
}
fn default_sr_key_step() -> f32 {
    0.1
}

/// Upper bound on any width or bin count, to keep a config from asking for
/// absurd allocations.
const MAX_WIDTH: usize = 1 << 16;
/// The most rewards a GDRC range window may hold (12.5 times the default): the window is
/// kept and sorted every round, so it must be bounded like every other buffer.
pub const MAX_RANGE_WINDOW: usize = 1_000_000;

impl FlatConfig {
    /// A config with every default of a new session for `method` on `obs_dim` /
    /// `act_dim` inputs.
    pub fn new(method: Method, obs_dim: usize, act_dim: usize) -> Self {
        FlatConfig {
            method,
            obs_dim,
            act_dim,
            features: default_features(),
            n_bins: None,
            reward_range: None,
            bins: BinsKind::Lattice,
            candidates: default_candidates(),
            confusion_matrix: None,
            hidden: None,
            lr: None,
            train_steps: None,
            loss: Loss::default(),
            selector: Selector::default(),
            vote_decay: default_vote_decay(),
            range_percentiles: default_percentiles(),
            range_estimate: RangeEstimate::default(),
            range_window: default_range_window(),
            lattice_hold: DEFAULT_LATTICE_HOLD,
            sr_key_step: default_sr_key_step(),
            sr_bin_value: BinValue::default(),
            margin: 0.0,
            decoder: MatrixDecoder::default(),
            decoding: DecodingKind::default(),
            round_size: None,
            replay: None,
            seed: 0,
        }
    }

    /// Hidden widths in effect.
    pub fn hidden_widths(&self) -> Vec<usize> {
        super::hidden_in_effect(self.method, self.on_lattice(), self.hidden.as_deref())
    }

    /// Adam's learning rate in effect.
    pub fn learning_rate(&self) -> f32 {
        super::lr_in_effect(self.on_lattice(), self.lr)
    }

    /// GDRC on the lattice (its critic's defaults are its own).
    fn on_lattice(&self) -> bool {
        self.method == Method::Gdrc && self.bins == BinsKind::Lattice
    }

    /// Adam steps per round in effect.
    pub fn steps_per_round(&self) -> u32 {
        super::steps_in_effect(self.method, self.train_steps)
    }

    /// Whether `decoder` applies: DRC with a known confusion matrix.
    pub fn uses_decoder(&self) -> bool {
        self.method == Method::Drc && self.confusion_matrix.is_some()
    }

    /// Width of the critic's input vector.
    pub fn feature_dim(&self) -> usize {
        super::feature_width(&self.features, self.obs_dim, self.act_dim)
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
        let lr = self.learning_rate();
        if !(lr.is_finite() && lr > 0.0) {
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
                None => {
                    return Err(invalid(
                        "n_bins",
                        format!("required for method \"{}\" (its number of reward bins)", self.method.name()),
                    ))
                }
                Some(n) if n < 2 => return Err(invalid("n_bins", format!("must be at least 2, got {n}"))),
                Some(n) if n as usize > MAX_WIDTH => return Err(invalid("n_bins", format!("at most {MAX_WIDTH}"))),
                _ => {}
            }
            if self.reward_range.is_none() {
                return Err(invalid("reward_range", format!("required for method \"{}\" (lo, hi)", self.method.name())));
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
            if self.range_window > MAX_RANGE_WINDOW {
                return Err(invalid("range_window", format!("at most {MAX_RANGE_WINDOW} rewards")));
            }
        }
        if self.method == Method::Sr && !(self.sr_key_step.is_finite() && self.sr_key_step > 0.0) {
            return Err(invalid("sr_key_step", "must be a positive finite number"));
        }
        match (self.method, &self.confusion_matrix) {
            (Method::SrW, None) => return Err(invalid("confusion_matrix", "required for sr_w")),
            (Method::SrW | Method::Drc, Some(c)) => {
                crate::critic::methods::confusion::validate_matrix(c, self.n_bins.unwrap_or(0) as usize)?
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
        if self.decoding == DecodingKind::Posterior {
            if !matches!(self.method, Method::Drc | Method::Gdrc) || self.confusion_matrix.is_some() {
                return Err(invalid("decoder", "posterior is for drc without a confusion_matrix and gdrc"));
            }
            if self.margin != 0.0 {
                return Err(invalid("margin", "the posterior decoder weighs the observed reward itself: no margin"));
            }
        }
        if self.decoding == DecodingKind::Gated {
            if !matches!(self.method, Method::Drc | Method::Gdrc) || self.confusion_matrix.is_some() {
                return Err(invalid("decoder", "gated is for drc without a confusion_matrix and gdrc"));
            }
            if self.margin != 0.0 {
                return Err(invalid("margin", "the gated decoder has no margin"));
            }
        }
        Ok(())
    }

    /// The typed config: the method's settings in its variant, the rest dropped.
    ///
    /// # Panics
    /// When a setting the method requires is missing: call [`FlatConfig::validate`] first.
    pub(super) fn into_typed(self) -> CriticConfig {
        let discretization = || {
            let (lo, hi) = self.reward_range.expect("validated");
            Discretization::new(lo, hi, self.n_bins.expect("validated"))
        };
        let decoding = match self.decoding {
            DecodingKind::Mode => Decoding::Mode { margin: self.margin },
            DecodingKind::Posterior => Decoding::Posterior,
            DecodingKind::Gated => Decoding::Gated,
        };
        let method = match self.method {
            Method::None => MethodConfig::None,
            Method::Re => MethodConfig::Re,
            Method::SrW => MethodConfig::SrW {
                discretization: discretization(),
                confusion_matrix: self.confusion_matrix.clone().expect("validated"),
                bin_value: self.sr_bin_value,
            },
            Method::Sr => {
                MethodConfig::Sr { discretization: discretization(), key_step: self.sr_key_step, bin_value: self.sr_bin_value }
            }
            Method::Drc => MethodConfig::Drc(DrcConfig {
                discretization: discretization(),
                loss: self.loss,
                decoding: match self.confusion_matrix.clone() {
                    Some(confusion_matrix) => DrcDecoding::Matrix { confusion_matrix, decoder: self.decoder },
                    None => DrcDecoding::Critic(decoding),
                },
            }),
            Method::Gdrc => MethodConfig::Gdrc(GdrcConfig {
                bins: match self.bins {
                    BinsKind::Lattice => Bins::Lattice { hold: self.lattice_hold },
                    BinsKind::Candidates => Bins::Candidates(CandidateBins {
                        counts: self.candidates.clone(),
                        selector: self.selector,
                        vote_decay: self.vote_decay,
                        range_percentiles: self.range_percentiles,
                        range_estimate: self.range_estimate,
                    }),
                },
                reward_range: self.reward_range,
                range_window: self.range_window,
                loss: self.loss,
                decoding,
            }),
        };
        CriticConfig {
            method,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            features: self.features,
            hidden: self.hidden,
            lr: self.lr,
            train_steps: self.train_steps,
            round_size: self.round_size,
            replay: self.replay,
            seed: self.seed,
        }
    }
}

impl From<&CriticConfig> for FlatConfig {
    /// The flat form: the method's settings in their fields, every other field at its
    /// default, so that equal configs have equal flat forms.
    fn from(c: &CriticConfig) -> Self {
        let mut flat = FlatConfig::new(c.method(), c.obs_dim, c.act_dim);
        flat.features = c.features.clone();
        flat.hidden = c.hidden.clone();
        flat.lr = c.lr;
        flat.train_steps = c.train_steps;
        flat.round_size = c.round_size;
        flat.replay = c.replay;
        flat.seed = c.seed;
        fn known(flat: &mut FlatConfig, d: &Discretization) {
            flat.n_bins = Some(d.n);
            flat.reward_range = Some((d.lo, d.hi));
        }
        fn decoding(flat: &mut FlatConfig, d: &Decoding) {
            match *d {
                Decoding::Mode { margin } => flat.margin = margin,
                Decoding::Posterior => flat.decoding = DecodingKind::Posterior,
                Decoding::Gated => flat.decoding = DecodingKind::Gated,
            }
        }
        match &c.method {
            MethodConfig::None | MethodConfig::Re => {}
            MethodConfig::SrW { discretization, confusion_matrix, bin_value } => {
                known(&mut flat, discretization);
                flat.confusion_matrix = Some(confusion_matrix.clone());
                flat.sr_bin_value = *bin_value;
            }
            MethodConfig::Sr { discretization, key_step, bin_value } => {
                known(&mut flat, discretization);
                flat.sr_key_step = *key_step;
                flat.sr_bin_value = *bin_value;
            }
            MethodConfig::Drc(drc) => {
                known(&mut flat, &drc.discretization);
                flat.loss = drc.loss;
                match &drc.decoding {
                    DrcDecoding::Critic(d) => decoding(&mut flat, d),
                    DrcDecoding::Matrix { confusion_matrix, decoder } => {
                        flat.confusion_matrix = Some(confusion_matrix.clone());
                        flat.decoder = *decoder;
                    }
                }
            }
            MethodConfig::Gdrc(g) => {
                flat.reward_range = g.reward_range;
                flat.range_window = g.range_window;
                flat.loss = g.loss;
                decoding(&mut flat, &g.decoding);
                match &g.bins {
                    Bins::Lattice { hold } => {
                        flat.bins = BinsKind::Lattice;
                        flat.lattice_hold = *hold;
                    }
                    Bins::Candidates(cb) => {
                        flat.bins = BinsKind::Candidates;
                        flat.candidates = cb.counts.clone();
                        flat.selector = cb.selector;
                        flat.vote_decay = cb.vote_decay;
                        flat.range_percentiles = cb.range_percentiles;
                        flat.range_estimate = cb.range_estimate;
                    }
                }
            }
        }
        flat
    }
}

//! The critic core: every correction method behind one type, [`Critic`], with
//! one round of training per call (`train_round`), inference (`correct`), live
//! statistics, and a full state that saves to bytes and back.
//!
//! Nothing here knows about gRPC; the service wraps a `Critic` per session.

mod config;
mod error;
mod methods;
mod session;
mod state;

pub use methods::{lattice, select};

pub use config::{
    BinValue, Bins, BinsKind, CandidateBins, CriticConfig, Decoding, DecodingKind, DrcConfig, DrcDecoding, Feature, FlatConfig,
    GdrcConfig, Loss, MatrixDecoder, Method, MethodConfig, RangeEstimate, Selector, DEFAULT_LATTICE_HOLD, MAX_RANGE_WINDOW,
};
pub use error::{InvalidArgument, StateError};
pub use methods::anchors::{AnchorRows, MAX_ANCHORS};
pub use methods::gdrc::{Grid, Regime};
pub use methods::labels::Discretization;
pub use methods::lattice::{Lattice, PairSource};
pub use methods::posterior::SelfCheck;
pub use methods::range::RangeWindow;
#[cfg(feature = "check-count")]
pub use session::batch::checks_run;
pub use session::batch::{Batch, Checked, CheckedSamples};
pub use session::history::{History, RoundRecord, HISTORY_LIMIT};
pub use session::rounds::{Outcome, Rounds, Samples};
pub use state::{f32_bytes, StateParts, TensorSource};

use methods::anchors::Anchors;
use methods::classifier::{Classifier, ClassifierSettings, Corrected, Decode, RangeSource};
use methods::confusion::ConfusionCorrector;
use methods::gdrc::LatticeGdrc;
use methods::regression::Regressor;
use serde::Serialize;

/// The result of a correction.
#[derive(Clone, Debug, PartialEq)]
pub struct Correction {
    pub rewards: Vec<f32>,
    /// False while the critic has not trained yet: `rewards` are the observed ones.
    pub corrected: bool,
    /// Rewards the margin kept as observed although the critic's mode differed
    /// (DRC/GDRC with `margin > 0`; 0 otherwise).
    pub held: u64,
    /// Rewards moved although the critic found the new bin less than twice as
    /// likely as the observed one (DRC/GDRC; 0 otherwise).
    pub unsure: u64,
    /// Trusted rows, returned as given.
    pub trusted: u64,
}

/// Live statistics of a critic.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Stats {
    pub method: Method,
    pub samples_seen: u64,
    pub rounds: u64,
    /// The range in use (known, or GDRC's latest estimate).
    pub reward_range: Option<(f32, f32)>,
    /// Candidate bin counts (DRC: its one `n_bins`).
    pub candidates: Vec<u32>,
    /// The bin count that corrects now (DRC/GDRC).
    pub chosen_bins: Option<u32>,
    /// The latest round's own choice, before votes (GDRC).
    pub round_choice: Option<u32>,
    pub votes: Vec<f64>,
    /// Per-candidate loss on the latest round's samples, after training.
    pub cross_entropy: Vec<f64>,
    /// RE: MSE on the latest round's samples.
    pub train_loss: Option<f64>,
    /// Bytes held by parameters, optimiser state and windows.
    pub memory_bytes: usize,
    /// GDRC on a lattice: the spacing found (`None`: none found or not looked for).
    pub lattice: Option<Lattice>,
    /// GDRC on a lattice: what the latest round concluded (`None` before it).
    pub regime: Option<Regime>,
    /// DRC/GDRC: how the latest round's fresh samples agreed with the critic
    /// before it trained on them (`None` before a round, and for other methods).
    pub self_check: Option<SelfCheck>,
    /// Trusted anchors the session keeps.
    pub anchors: u64,
    /// DRC/GDRC with anchors: the confusion rows they give the critic's bins
    /// (anchors per true bin, and the estimated matrix); `None` otherwise.
    pub anchor_rows: Option<AnchorRows>,
    /// DRC/GDRC with the mode decoder: corrections pass the rewards through, the
    /// critic not being shown to beat the observations (`Classifier::gated`).
    pub gated: bool,
}

#[derive(Clone, Debug)]
pub(crate) enum Model {
    None,
    Re(Regressor),
    Confusion(ConfusionCorrector),
    Classifier(Box<Classifier>),
    Lattice(Box<LatticeGdrc>),
}

/// One session's critic.
#[derive(Clone, Debug)]
pub struct Critic {
    pub(crate) config: CriticConfig,
    pub(crate) model: Model,
    /// The trusted rows seen so far (the most recent [`MAX_ANCHORS`]).
    pub(crate) anchors: Anchors,
    pub(crate) samples_seen: u64,
    pub(crate) rounds: u64,
}

impl Critic {
    /// A fresh critic.
    ///
    /// # Errors
    /// When the config is invalid (the error names the field).
    pub fn new(mut config: CriticConfig) -> Result<Self, InvalidArgument> {
        config.validate()?;
        // Store the resolved network settings, not "unset": a later change of a default
        // must not change a restored session.
        if matches!(config.method(), Method::Re | Method::Drc | Method::Gdrc) {
            config.hidden = Some(config.hidden_widths());
            config.lr = Some(config.learning_rate());
            config.train_steps = Some(config.steps_per_round());
        }
        let input = config.feature_dim();
        let settings =
            |loss: Loss, decoding: Decoding, candidates: Option<&CandidateBins>, known_range: bool| ClassifierSettings {
                lr: config.learning_rate(),
                steps: config.steps_per_round(),
                loss,
                selector: candidates.map_or(Selector::default(), |c| c.selector),
                vote_decay: candidates.map_or(CandidateBins::default().vote_decay, |c| c.vote_decay),
                decoding,
                // A range the user gave is the truth's: outliers are real rewards. Estimated
                // ranges (GDRC without one) keep pulling outliers inside.
                clip_outliers: known_range,
                seed: config.seed,
            };
        let model = match &config.method {
            MethodConfig::None => Model::None,
            MethodConfig::Re => Model::Re(Regressor::new(
                input,
                config.hidden_widths(),
                config.learning_rate(),
                config.steps_per_round(),
                config.seed,
            )),
            MethodConfig::SrW { discretization, confusion_matrix, bin_value } => {
                Model::Confusion(ConfusionCorrector::known(*discretization, confusion_matrix.clone(), *bin_value))
            }
            MethodConfig::Sr { discretization, key_step, bin_value } => {
                Model::Confusion(ConfusionCorrector::estimated(*discretization, *key_step, *bin_value))
            }
            MethodConfig::Drc(drc) => {
                let d = drc.discretization;
                let (settings, decode) = match &drc.decoding {
                    DrcDecoding::Critic(decoding) => {
                        let s = settings(drc.loss, *decoding, None, true);
                        (s, Decode::of(&s))
                    }
                    DrcDecoding::Matrix { confusion_matrix, decoder } => {
                        (settings(drc.loss, Decoding::default(), None, true), Decode::with_matrix(*decoder, confusion_matrix))
                    }
                };
                Model::Classifier(Box::new(Classifier::new(
                    input,
                    config.hidden_widths(),
                    vec![d.n],
                    settings,
                    RangeSource::Known(d.lo, d.hi),
                    decode,
                )))
            }
            MethodConfig::Gdrc(g) => match &g.bins {
                Bins::Lattice { hold } => Model::Lattice(Box::new(LatticeGdrc::new(
                    input,
                    config.hidden_widths(),
                    settings(g.loss, g.decoding, None, g.reward_range.is_some()),
                    g.range_window,
                    g.reward_range,
                    *hold,
                ))),
                Bins::Candidates(c) => {
                    let range = match g.reward_range {
                        Some((lo, hi)) => RangeSource::Known(lo, hi),
                        None => RangeSource::Estimated {
                            window: RangeWindow::new(g.range_window),
                            percentiles: c.range_percentiles,
                            how: c.range_estimate,
                        },
                    };
                    let s = settings(g.loss, g.decoding, Some(c), g.reward_range.is_some());
                    Model::Classifier(Box::new(Classifier::new(
                        input,
                        config.hidden_widths(),
                        c.counts.clone(),
                        s,
                        range,
                        Decode::of(&s),
                    )))
                }
            },
        };
        Ok(Critic { config, model, anchors: Anchors::default(), samples_seen: 0, rounds: 0 })
    }

    pub fn config(&self) -> &CriticConfig {
        &self.config
    }

    /// One training round on exactly this batch; returns the batch's rewards
    /// corrected by the freshly trained critic. A rejected batch changes nothing.
    ///
    /// # Errors
    /// When the batch does not fit the config (shapes, NaN/Inf, empty).
    pub fn train_round(&mut self, batch: &Batch) -> Result<Correction, InvalidArgument> {
        Ok(self.train_round_until(batch, &|| false)?.expect("never stopped"))
    }

    /// [`Critic::train_round`] that gives up between two training steps once
    /// `stop()` says so, returning `Ok(None)`. A stopped round leaves the critic
    /// partly trained: train a copy and drop it (the service does).
    ///
    /// # Errors
    /// When the batch does not fit the config.
    pub fn train_round_until(&mut self, batch: &Batch, stop: &dyn Fn() -> bool) -> Result<Option<Correction>, InvalidArgument> {
        let checked = batch.check(&self.config)?;
        Ok(self.train_round_on(&checked, checked.len(), stop))
    }

    /// A training round on a checked batch, of which only the last `fresh`
    /// samples are new (streaming with `replay` trains on older ones again). The
    /// network trains on the whole batch; what accumulates across rounds (samples
    /// seen, GDRC's range window and lattice pairs, SR's label counts) takes each
    /// sample once. `None` when `stop()` ended the round.
    ///
    /// # Panics
    /// When `checked` was checked against a config of other shapes.
    pub fn train_round_on(&mut self, checked: &Checked, fresh: usize, stop: &dyn Fn() -> bool) -> Option<Correction> {
        assert!(checked.fits(&self.config), "a batch checked against another config");
        let batch = checked.batch();
        let fresh = fresh.min(batch.len());
        let new_samples = fresh as u64;
        let x = batch.features(&self.config);
        // Trusted rows are anchors (the fresh ones), not noisy labels: the model trains
        // and corrects on the others only.
        let noisy = Noisy::split(batch, &x, self.config.feature_dim(), Some(fresh));
        if let Some(split) = &noisy {
            self.anchors.push(&split.anchor_x, &split.anchor_rewards);
        }
        let (x, rewards, fresh) = match &noisy {
            Some(split) => (&split.x[..], &split.rewards[..], split.fresh),
            None => (&x[..], batch.rewards, fresh),
        };
        if rewards.is_empty() {
            // Only trusted rows: nothing to train on; the anchors still refine the rows.
            self.refresh_anchors();
            self.samples_seen += new_samples;
            let (rewards, corrected, trusted) = (batch.rewards.to_vec(), self.rounds > 0, batch.trusted_count());
            return Some(Correction { rewards, corrected, held: 0, unsure: 0, trusted });
        }
        let anchors = &self.anchors;
        let corrected = match &mut self.model {
            Model::None => Some(Corrected::unheld(rewards.to_vec())),
            Model::Re(re) => re.fit_round(x, rewards, stop).map(Corrected::unheld),
            Model::Confusion(c) => {
                let old = rewards.len() - fresh;
                let width = x.len() / rewards.len();
                c.fit(&x[old * width..], &rewards[old..]);
                Some(Corrected::unheld(c.correct(rewards)))
            }
            Model::Classifier(c) => c.fit_round(x, rewards, fresh, anchors, stop),
            Model::Lattice(g) => g.fit_round(x, rewards, fresh, anchors, stop),
        };
        let Corrected { rewards, held, unsure } = corrected?;
        self.samples_seen += new_samples;
        self.rounds += 1;
        Some(Correction { rewards: Noisy::merge(batch, rewards), corrected: true, held, unsure, trusted: batch.trusted_count() })
    }

    /// Re-estimates the anchors' confusion rows with the current critic (DRC/GDRC).
    pub(crate) fn refresh_anchors(&mut self) {
        match &mut self.model {
            Model::Classifier(c) if self.rounds > 0 => c.refresh_anchors(&self.anchors),
            Model::Lattice(g) => {
                if let Some(c) = g.critic.as_mut() {
                    c.refresh_anchors(&self.anchors);
                }
            }
            _ => {}
        }
    }

    /// Inference only with the current critic; nothing is stored. Before the
    /// first round the observed rewards come back with `corrected == false`.
    ///
    /// # Errors
    /// When the batch does not fit the config.
    pub fn correct(&self, batch: &Batch) -> Result<Correction, InvalidArgument> {
        Ok(self.correct_checked(&batch.check(&self.config)?))
    }

    /// [`Critic::correct`] of a checked batch.
    ///
    /// # Panics
    /// When `checked` was checked against a config of other shapes.
    pub fn correct_checked(&self, checked: &Checked) -> Correction {
        assert!(checked.fits(&self.config), "a batch checked against another config");
        let batch = checked.batch();
        let trusted = batch.trusted_count();
        if self.rounds == 0 {
            return Correction { rewards: batch.rewards.to_vec(), corrected: false, held: 0, unsure: 0, trusted };
        }
        let x = batch.features(&self.config);
        let noisy = Noisy::split(batch, &x, self.config.feature_dim(), None);
        let (x, rewards) = match &noisy {
            Some(split) => (&split.x[..], &split.rewards[..]),
            None => (&x[..], batch.rewards),
        };
        if rewards.is_empty() {
            return Correction { rewards: batch.rewards.to_vec(), corrected: true, held: 0, unsure: 0, trusted };
        }
        let Corrected { rewards, held, unsure } = match &self.model {
            Model::None => Corrected::unheld(rewards.to_vec()),
            Model::Re(re) => Corrected::unheld(re.predict(x, rewards.len())),
            Model::Confusion(c) => Corrected::unheld(c.correct(rewards)),
            Model::Classifier(c) => c.correct(x, rewards).expect("a round has run"),
            Model::Lattice(g) => g.correct(x, rewards),
        };
        Correction { rewards: Noisy::merge(batch, rewards), corrected: true, held, unsure, trusted }
    }

    /// DRC with a known confusion matrix, diagnostics: the batch corrected as
    /// [`Critic::correct`] would with `decoder` instead of the config's (`None`
    /// decoder: the mode; `None` result for other methods, without a matrix, or
    /// before the first round).
    ///
    /// # Errors
    /// When the batch does not fit the config.
    #[doc(hidden)]
    pub fn correct_decoded(&self, batch: &Batch, decoder: Option<MatrixDecoder>) -> Result<Option<Vec<f32>>, InvalidArgument> {
        batch.check(&self.config)?;
        let (Model::Classifier(c), Some((matrix, _))) = (&self.model, self.config.matrix_decoding()) else { return Ok(None) };
        let decode = decoder.map_or(Decode::Mode, |d| Decode::with_matrix(d, matrix));
        Ok(c.correct_with(&batch.features(&self.config), batch.rewards, &decode).map(|c| c.rewards))
    }

    /// DRC/GDRC diagnostics: the batch corrected by every candidate critic, in
    /// candidate order (`None` for other methods or before the first round).
    ///
    /// # Errors
    /// When the batch does not fit the config.
    pub fn correct_by_each_candidate(&self, batch: &Batch) -> Result<Option<Vec<Vec<f32>>>, InvalidArgument> {
        batch.check(&self.config)?;
        Ok(match &self.model {
            Model::Classifier(c) => c.correct_by_each(&batch.features(&self.config), batch.rewards),
            Model::Lattice(g) => (self.rounds > 0).then(|| vec![g.correct(&batch.features(&self.config), batch.rewards).rewards]),
            _ => None,
        })
    }

    /// Training rounds so far.
    pub fn rounds(&self) -> u64 {
        self.rounds
    }

    /// The bin count that corrects now (DRC/GDRC; `None` before a round, and for GDRC
    /// when no lattice was found), without building [`Stats`].
    pub fn chosen_bins(&self) -> Option<u32> {
        match &self.model {
            Model::Classifier(c) => (self.rounds > 0).then(|| c.candidates[c.leader()]),
            Model::Lattice(g) => match (g.grid, &g.critic) {
                (Some(grid), Some(_)) if matches!(g.regime, Some(Regime::Lattice | Regime::Held)) => Some(grid.n),
                _ => None,
            },
            _ => None,
        }
    }

    pub fn stats(&self) -> Stats {
        let mut s = Stats {
            method: self.config.method(),
            samples_seen: self.samples_seen,
            rounds: self.rounds,
            reward_range: self.config.known_range(),
            candidates: Vec::new(),
            chosen_bins: None,
            round_choice: None,
            votes: Vec::new(),
            cross_entropy: Vec::new(),
            train_loss: None,
            memory_bytes: 0,
            lattice: None,
            regime: None,
            self_check: None,
            anchors: self.anchors.len() as u64,
            anchor_rows: None,
            gated: false,
        };
        match &self.model {
            Model::None => {}
            Model::Re(re) => {
                s.train_loss = re.loss;
                s.memory_bytes = 3 * 4 * re.net.params().len();
            }
            Model::Confusion(c) => {
                s.candidates = vec![c.disc.n];
                s.memory_bytes = c
                    .estimate
                    .as_ref()
                    .map_or(0, |e| e.counts.len() * (c.disc.n as usize * 8 + self.config.feature_dim() * 8 + 64));
            }
            Model::Classifier(c) => {
                s.reward_range = c.range.or(s.reward_range);
                s.candidates = c.candidates.clone();
                s.chosen_bins = self.chosen_bins();
                s.round_choice = c.round_choice.map(|k| c.candidates[k]);
                s.votes = c.votes.votes.clone();
                s.cross_entropy = c.cross_entropy.clone();
                s.self_check = c.check;
                let window = match &c.range_source {
                    RangeSource::Estimated { window, .. } => window.len() * 4,
                    RangeSource::Known(..) => 0,
                };
                s.memory_bytes = 3 * 4 * c.ensemble.params().len() + window;
                s.anchor_rows = c.anchor_rows.as_ref().map(|(rows, _)| rows.clone());
                s.gated = c.range.is_some() && c.gated();
            }
            Model::Lattice(g) => {
                s.lattice = g.lattice;
                s.regime = g.regime;
                s.memory_bytes = g.memory_bytes();
                if let (Some(grid), Some(c)) = (g.grid, &g.critic) {
                    s.reward_range = Some((grid.lo as f32, (grid.lo + grid.n as f64 * grid.spacing) as f32));
                    s.candidates = vec![grid.n];
                    s.chosen_bins = self.chosen_bins();
                    s.cross_entropy = c.cross_entropy.clone();
                    s.self_check = c.check;
                    s.anchor_rows = c.anchor_rows.as_ref().map(|(rows, _)| rows.clone());
                    s.gated = g.regime != Some(Regime::NoLattice) && c.gated();
                }
            }
        }
        s.memory_bytes += self.anchors.memory_bytes();
        s
    }
}

/// A batch's untrusted rows (features and rewards), split from its trusted ones.
struct Noisy {
    x: Vec<f32>,
    rewards: Vec<f32>,
    /// Untrusted rows among the batch's fresh ones.
    fresh: usize,
    /// The fresh trusted rows: the anchors this batch adds.
    anchor_x: Vec<f32>,
    anchor_rewards: Vec<f32>,
}

impl Noisy {
    /// `None` when no row is trusted. `fresh`: the last rows that are new (anchors
    /// are taken from those; `None`: inference, which takes none).
    fn split(batch: &Batch, x: &[f32], width: usize, fresh: Option<usize>) -> Option<Noisy> {
        if !batch.any_trusted() {
            return None;
        }
        let first_fresh = fresh.map_or(usize::MAX, |f| batch.len() - f);
        let mut n = Noisy { x: Vec::new(), rewards: Vec::new(), fresh: 0, anchor_x: Vec::new(), anchor_rewards: Vec::new() };
        for (i, (row, &r)) in x.chunks_exact(width).zip(batch.rewards).enumerate() {
            if batch.is_trusted(i) {
                if i >= first_fresh {
                    n.anchor_x.extend_from_slice(row);
                    n.anchor_rewards.push(r);
                }
            } else {
                n.x.extend_from_slice(row);
                n.rewards.push(r);
                n.fresh += usize::from(i >= first_fresh);
            }
        }
        Some(n)
    }

    /// The batch's rewards with the untrusted ones replaced by their corrections, in
    /// order (the trusted ones as given).
    fn merge(batch: &Batch, corrected: Vec<f32>) -> Vec<f32> {
        let Some(mask) = batch.trusted.filter(|_| batch.any_trusted()) else { return corrected };
        let mut corrected = corrected.into_iter();
        batch
            .rewards
            .iter()
            .zip(mask)
            .map(|(&given, &trusted)| if trusted { given } else { corrected.next().expect("one correction per untrusted row") })
            .collect()
    }
}

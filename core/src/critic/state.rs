//! A critic's full state: named float32 tensors (the parameters, Adam's moments,
//! the range window, the lattice pairs) and one JSON document (the config,
//! counters, votes and the rest). [`Critic::to_bytes`] writes them as a
//! safetensors buffer of their own, with the document as metadata entry
//! `reward_critic.state`; a container such as the server's session file writes
//! them under a prefix beside its own ([`Critic::to_parts`],
//! [`Critic::from_parts`]). Restoring gives a critic whose corrections and next
//! training step are bit-identical to the original's.

use std::borrow::Cow;
use std::collections::HashMap;

use safetensors::{tensor::TensorView, Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

#[cfg(not(target_endian = "little"))]
compile_error!("states are stored as little-endian float32 by a plain cast: little-endian targets only");

use super::error::StateError;
use super::methods::anchors::Anchors;
use super::methods::classifier::RangeSource;
use super::{Critic, FlatConfig, Grid, Lattice, MethodConfig, Model, RangeWindow, Regime, SelfCheck};
use crate::nn::{Adam, Ensemble};

const META_KEY: &str = "reward_critic.state";
const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Meta {
    version: u32,
    config: FlatConfig,
    samples_seen: u64,
    rounds: u64,
    #[serde(default)]
    adam_step: u64,
    #[serde(default)]
    range: Option<(f32, f32)>,
    #[serde(default)]
    votes: Vec<f64>,
    #[serde(default)]
    cross_entropy: Vec<f64>,
    #[serde(default)]
    round_choice: Option<usize>,
    #[serde(default)]
    train_loss: Option<f64>,
    /// SR: label counts per key, sorted by key.
    #[serde(default)]
    sr_counts: Vec<(Vec<i64>, Vec<u64>)>,
    #[serde(default)]
    sr_matrix: Option<Vec<Vec<f64>>>,
    #[serde(default)]
    sr_phi: Vec<f64>,
    /// GDRC on a lattice: the estimate, the critic's grid and the regime.
    #[serde(default)]
    lattice: Option<Lattice>,
    #[serde(default)]
    grid: Option<Grid>,
    #[serde(default)]
    regime: Option<Regime>,
    /// GDRC on a lattice: rounds in a row that found none.
    #[serde(default)]
    missed_lattice: u32,
    /// DRC/GDRC: the critic's latest self-check (the posterior decoder's noise).
    #[serde(default)]
    self_check: Option<SelfCheck>,
}

/// Tensor names of the lattice pair windows, by source.
/// `pairs.fit_residual` came later: files without it load with that window empty.
const PAIR_TENSORS: [&str; 4] = ["pairs.consecutive", "pairs.neighbour", "pairs.fit_order", "pairs.fit_residual"];

/// A state's parts: the JSON document and the named float32 tensors (the
/// networks' borrowed from the critic, so a store writes them without copying).
pub struct StateParts<'a> {
    pub meta: serde_json::Value,
    pub tensors: Vec<(&'static str, Cow<'a, [f32]>)>,
}

/// A safetensors buffer's float32 tensors under a name prefix (`""` for none).
pub struct TensorSource<'a, 'data> {
    st: &'a SafeTensors<'data>,
    prefix: &'a str,
}

impl<'a, 'data> TensorSource<'a, 'data> {
    pub fn new(st: &'a SafeTensors<'data>, prefix: &'a str) -> Self {
        TensorSource { st, prefix }
    }

    /// The tensor `name` (under the prefix) as float32; `None` when absent.
    ///
    /// # Errors
    /// A tensor of another dtype.
    pub fn get(&self, name: &str) -> Result<Option<Vec<f32>>, StateError> {
        let full = format!("{}{name}", self.prefix);
        let Ok(view) = self.st.tensor(&full) else { return Ok(None) };
        if view.dtype() != Dtype::F32 {
            return Err(StateError::Format(format!("tensor {full} is {:?}, expected F32", view.dtype())));
        }
        // pod_collect_to_vec copies, so the buffer's alignment does not matter.
        Ok(Some(bytemuck::pod_collect_to_vec(view.data())))
    }

    /// [`TensorSource::get`] of a tensor that must be there.
    ///
    /// # Errors
    /// A missing tensor, or one of another dtype.
    pub fn require(&self, name: &str) -> Result<Vec<f32>, StateError> {
        self.get(name)?.ok_or_else(|| StateError::Format(format!("tensor {}{name} missing", self.prefix)))
    }
}

/// Float32 values as the little-endian bytes a safetensors F32 tensor holds.
pub fn f32_bytes(v: &[f32]) -> &[u8] {
    bytemuck::cast_slice(v)
}

fn save_net<'a>(tensors: &mut Vec<(&'static str, Cow<'a, [f32]>)>, net: &'a Ensemble, adam: &'a Adam) {
    tensors.push(("params", Cow::Borrowed(net.params())));
    tensors.push(("adam.m", Cow::Borrowed(&adam.m)));
    tensors.push(("adam.v", Cow::Borrowed(&adam.v)));
}

fn load_net(st: &TensorSource, net: &mut Ensemble, adam: &mut Adam, step: u64) -> Result<(), StateError> {
    let get = |name: &str| st.require(name);
    net.set_params(get("params")?).map_err(|e| StateError::Format(e.to_string()))?;
    let (m, v) = (get("adam.m")?, get("adam.v")?);
    if m.len() != adam.m.len() || v.len() != adam.v.len() {
        return Err(StateError::Format("optimiser state has the wrong size".into()));
    }
    adam.m = m;
    adam.v = v;
    adam.step = step;
    Ok(())
}

impl Critic {
    /// The full state as a safetensors buffer.
    pub fn to_bytes(&self) -> Vec<u8> {
        let parts = self.to_parts();
        let views: Vec<(&str, TensorView)> = parts
            .tensors
            .iter()
            .map(|(name, v)| (*name, TensorView::new(Dtype::F32, vec![v.len()], f32_bytes(v)).expect("sizes match")))
            .collect();
        let info = HashMap::from([(META_KEY.to_string(), parts.meta.to_string())]);
        safetensors::serialize(views, Some(info)).expect("state serialises")
    }

    /// Restores a critic saved by [`Critic::to_bytes`].
    ///
    /// # Errors
    /// A buffer that is not a state of this format (truncated, corrupt, other
    /// version) or whose tensors do not fit its config.
    pub fn from_bytes(bytes: &[u8]) -> Result<Critic, StateError> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| StateError::Format(e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| StateError::Format(e.to_string()))?;
        let json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(META_KEY))
            .ok_or_else(|| StateError::Format(format!("metadata {META_KEY} missing")))?;
        let meta = serde_json::from_str(json).map_err(|e| StateError::Format(format!("metadata: {e}")))?;
        Critic::from_parts(meta, &TensorSource::new(&st, ""))
    }

    /// The state's parts, for a container that stores them under its own names.
    pub fn to_parts(&self) -> StateParts<'_> {
        let mut meta = Meta {
            version: VERSION,
            config: FlatConfig::from(&self.config),
            samples_seen: self.samples_seen,
            rounds: self.rounds,
            adam_step: 0,
            range: None,
            votes: Vec::new(),
            cross_entropy: Vec::new(),
            round_choice: None,
            train_loss: None,
            sr_counts: Vec::new(),
            sr_matrix: None,
            sr_phi: Vec::new(),
            lattice: None,
            grid: None,
            regime: None,
            missed_lattice: 0,
            self_check: None,
        };
        let mut tensors: Vec<(&'static str, Cow<[f32]>)> = Vec::new();
        if !self.anchors.is_empty() {
            tensors.push(("anchors.x", Cow::Borrowed(&self.anchors.x)));
            tensors.push(("anchors.rewards", Cow::Borrowed(&self.anchors.rewards)));
        }
        match &self.model {
            Model::None => {}
            Model::Re(re) => {
                save_net(&mut tensors, &re.net, &re.adam);
                meta.adam_step = re.adam.step;
                meta.train_loss = re.loss;
            }
            Model::Confusion(c) => {
                if let Some(est) = &c.estimate {
                    let mut counts: Vec<_> = est.counts.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
                    counts.sort();
                    meta.sr_counts = counts;
                }
                meta.sr_matrix = Some(c.matrix.clone());
                meta.sr_phi = c.phi.clone();
            }
            Model::Classifier(c) => {
                save_net(&mut tensors, &c.ensemble, &c.adam);
                meta.adam_step = c.adam.step;
                meta.range = c.range;
                meta.votes = c.votes.votes.clone();
                meta.cross_entropy = c.cross_entropy.clone();
                meta.round_choice = c.round_choice;
                meta.self_check = c.check;
                if let RangeSource::Estimated { window, .. } = &c.range_source {
                    tensors.push(("range.window", window.rewards().collect()));
                }
            }
            Model::Lattice(g) => {
                tensors.push(("range.window", g.rewards.rewards().collect()));
                for (name, diffs) in PAIR_TENSORS.iter().zip(&g.pairs.diffs) {
                    tensors.push((name, diffs.iter().copied().collect()));
                }
                if let Some(c) = &g.critic {
                    save_net(&mut tensors, &c.ensemble, &c.adam);
                    meta.adam_step = c.adam.step;
                    meta.range = c.range;
                    meta.cross_entropy = c.cross_entropy.clone();
                    meta.votes = c.votes.votes.clone();
                    meta.self_check = c.check;
                }
                meta.lattice = g.lattice;
                meta.grid = g.grid;
                meta.regime = g.regime;
                meta.missed_lattice = g.missed;
            }
        }
        StateParts { meta: serde_json::to_value(&meta).expect("state serialises"), tensors }
    }

    /// Restores a critic from its parts: the document of [`Critic::to_parts`] and
    /// the tensors under the names it gave them.
    ///
    /// # Errors
    /// A document of another version or shape, or tensors that are missing or do
    /// not fit its config.
    pub fn from_parts(meta: serde_json::Value, st: &TensorSource) -> Result<Critic, StateError> {
        let meta: Meta = serde_json::from_value(meta).map_err(|e| StateError::Format(format!("metadata: {e}")))?;
        if meta.version != VERSION {
            return Err(StateError::Version(meta.version));
        }
        let mut critic = Critic::new(meta.config.try_into()?)?;
        critic.samples_seen = meta.samples_seen;
        critic.rounds = meta.rounds;
        let range_window = match &critic.config.method {
            MethodConfig::Gdrc(g) => g.range_window,
            _ => 0,
        };
        match &mut critic.model {
            Model::None => {}
            Model::Re(re) => {
                load_net(st, &mut re.net, &mut re.adam, meta.adam_step)?;
                re.loss = meta.train_loss;
            }
            Model::Confusion(c) => {
                if let Some(est) = &mut c.estimate {
                    est.counts = meta.sr_counts.into_iter().collect();
                }
                if let Some(m) = meta.sr_matrix {
                    c.matrix = m;
                }
                if meta.sr_phi.len() == c.phi.len() {
                    c.phi = meta.sr_phi;
                } else if !meta.sr_phi.is_empty() {
                    return Err(StateError::Format("SR phi has the wrong size".into()));
                }
            }
            Model::Classifier(c) => {
                load_net(st, &mut c.ensemble, &mut c.adam, meta.adam_step)?;
                if meta.votes.len() != c.votes.votes.len() {
                    return Err(StateError::Format("votes do not match the candidates".into()));
                }
                c.votes.votes = meta.votes;
                c.range = meta.range;
                c.cross_entropy = meta.cross_entropy;
                c.round_choice = meta.round_choice;
                c.check = meta.self_check;
                if let RangeSource::Estimated { window, .. } = &mut c.range_source {
                    *window = RangeWindow::from_rewards(range_window, &st.require("range.window")?);
                }
            }
            Model::Lattice(g) => {
                g.rewards = RangeWindow::from_rewards(range_window, &st.require("range.window")?);
                for (i, name) in PAIR_TENSORS.iter().enumerate() {
                    let window = match st.get(name)? {
                        Some(w) => w,
                        None if *name == "pairs.fit_residual" => Vec::new(), // absent in older files
                        None => return Err(StateError::Format(format!("tensor {name} missing"))),
                    };
                    g.pairs.set(i, &window);
                }
                g.lattice = meta.lattice;
                g.regime = meta.regime;
                g.missed = meta.missed_lattice;
                g.grid = meta.grid;
                if let Some(grid) = meta.grid {
                    let mut c = g.critic_for(&grid);
                    load_net(st, &mut c.ensemble, &mut c.adam, meta.adam_step)?;
                    if meta.votes.len() != c.votes.votes.len() {
                        return Err(StateError::Format("votes do not match the grid".into()));
                    }
                    c.votes.votes = meta.votes;
                    c.range = meta.range;
                    c.cross_entropy = meta.cross_entropy;
                    c.check = meta.self_check;
                    g.critic = Some(c);
                }
            }
        }
        // Files without anchors (all before them) load with none. The rows they give are
        // the critic's predictions at them: estimated again, as the round that saved did.
        if let (Some(x), Some(rewards)) = (st.get("anchors.x")?, st.get("anchors.rewards")?) {
            let width = critic.config.feature_dim();
            if x.len() != rewards.len() * width || rewards.len() > super::MAX_ANCHORS {
                return Err(StateError::Format("anchors do not match the config".into()));
            }
            critic.anchors = Anchors::from_parts(x, rewards);
            critic.refresh_anchors();
        }
        Ok(critic)
    }
}

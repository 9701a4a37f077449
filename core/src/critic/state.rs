//! A critic's full state as bytes: one safetensors file whose tensors are the
//! parameters, Adam's moments and the range window, and whose metadata entry
//! `reward_critic.state` is JSON with the config, counters, votes and the rest.
//! Restoring gives a critic whose corrections and next training step are
//! bit-identical to the original's.

use std::collections::HashMap;

use safetensors::{tensor::TensorView, Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use super::classifier::RangeSource;
use super::error::StateError;
use super::{Critic, CriticConfig, Grid, Lattice, Model, RangeWindow, Regime};
use crate::nn::{Adam, Ensemble};

const META_KEY: &str = "reward_critic.state";
const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Meta {
    version: u32,
    config: CriticConfig,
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
}

/// Tensor names of the lattice pair windows, by source.
/// `pairs.fit_residual` came later: files without it load with that window empty.
const PAIR_TENSORS: [&str; 4] = ["pairs.consecutive", "pairs.neighbour", "pairs.fit_order", "pairs.fit_residual"];

fn to_le(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn from_le(view: &TensorView, name: &str) -> Result<Vec<f32>, StateError> {
    if view.dtype() != Dtype::F32 {
        return Err(StateError::Format(format!("tensor {name} is {:?}, expected F32", view.dtype())));
    }
    Ok(view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

fn save_net(tensors: &mut Vec<(&'static str, Vec<u8>, usize)>, net: &Ensemble, adam: &Adam) {
    tensors.push(("params", to_le(net.params()), net.params().len()));
    tensors.push(("adam.m", to_le(&adam.m), adam.m.len()));
    tensors.push(("adam.v", to_le(&adam.v), adam.v.len()));
}

fn load_net(st: &SafeTensors, net: &mut Ensemble, adam: &mut Adam, step: u64) -> Result<(), StateError> {
    let get = |name: &str| -> Result<Vec<f32>, StateError> {
        let view = st.tensor(name).map_err(|e| StateError::Format(format!("tensor {name}: {e}")))?;
        from_le(&view, name)
    };
    net.set_params(get("params")?).map_err(StateError::Format)?;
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
        let mut meta = Meta {
            version: VERSION,
            config: self.config.clone(),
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
        };
        let mut tensors: Vec<(&'static str, Vec<u8>, usize)> = Vec::new();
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
                if let RangeSource::Estimated { window, .. } = &c.range_source {
                    let w: Vec<f32> = window.rewards().collect();
                    tensors.push(("range.window", to_le(&w), w.len()));
                }
            }
            Model::Lattice(g) => {
                let w: Vec<f32> = g.rewards.rewards().collect();
                tensors.push(("range.window", to_le(&w), w.len()));
                for (name, diffs) in PAIR_TENSORS.iter().zip(&g.pairs.diffs) {
                    let d: Vec<f32> = diffs.iter().copied().collect();
                    tensors.push((name, to_le(&d), d.len()));
                }
                if let Some(c) = &g.critic {
                    save_net(&mut tensors, &c.ensemble, &c.adam);
                    meta.adam_step = c.adam.step;
                    meta.range = c.range;
                    meta.cross_entropy = c.cross_entropy.clone();
                    meta.votes = c.votes.votes.clone();
                }
                meta.lattice = g.lattice;
                meta.grid = g.grid;
                meta.regime = g.regime;
            }
        }
        let views: Vec<(&str, TensorView)> = tensors
            .iter()
            .map(|(name, bytes, len)| (*name, TensorView::new(Dtype::F32, vec![*len], bytes).expect("sizes match")))
            .collect();
        let info = HashMap::from([(META_KEY.to_string(), serde_json::to_string(&meta).expect("state serialises"))]);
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
        let meta: Meta = serde_json::from_str(json).map_err(|e| StateError::Format(format!("metadata: {e}")))?;
        if meta.version != VERSION {
            return Err(StateError::Version(meta.version));
        }
        let mut critic = Critic::new(meta.config)?;
        critic.samples_seen = meta.samples_seen;
        critic.rounds = meta.rounds;
        match &mut critic.model {
            Model::None => {}
            Model::Re(re) => {
                load_net(&st, &mut re.net, &mut re.adam, meta.adam_step)?;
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
                load_net(&st, &mut c.ensemble, &mut c.adam, meta.adam_step)?;
                if meta.votes.len() != c.votes.votes.len() {
                    return Err(StateError::Format("votes do not match the candidates".into()));
                }
                c.votes.votes = meta.votes;
                c.range = meta.range;
                c.cross_entropy = meta.cross_entropy;
                c.round_choice = meta.round_choice;
                if let RangeSource::Estimated { window, .. } = &mut c.range_source {
                    let view = st.tensor("range.window").map_err(|e| StateError::Format(format!("range.window: {e}")))?;
                    *window = RangeWindow::from_rewards(critic.config.range_window, &from_le(&view, "range.window")?);
                }
            }
            Model::Lattice(g) => {
                let get = |name: &str| -> Result<Vec<f32>, StateError> {
                    let view = st.tensor(name).map_err(|e| StateError::Format(format!("{name}: {e}")))?;
                    from_le(&view, name)
                };
                g.rewards = RangeWindow::from_rewards(critic.config.range_window, &get("range.window")?);
                for (i, name) in PAIR_TENSORS.iter().enumerate() {
                    let absent_in_older_file = *name == "pairs.fit_residual" && st.tensor(name).is_err();
                    g.pairs.set(i, &if absent_in_older_file { Vec::new() } else { get(name)? });
                }
                g.lattice = meta.lattice;
                g.regime = meta.regime;
                g.grid = meta.grid;
                if let Some(grid) = meta.grid {
                    let mut c = g.critic_for(&grid);
                    load_net(&st, &mut c.ensemble, &mut c.adam, meta.adam_step)?;
                    if meta.votes.len() != c.votes.votes.len() {
                        return Err(StateError::Format("votes do not match the grid".into()));
                    }
                    c.votes.votes = meta.votes;
                    c.range = meta.range;
                    c.cross_entropy = meta.cross_entropy;
                    g.critic = Some(c);
                }
            }
        }
        Ok(critic)
    }
}

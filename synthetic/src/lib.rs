//! Synthetic reward-correction tasks that need no simulator: a true reward that
//! is a fixed smooth function of the features, GCM noise on it, and metrics of a
//! correction. Used by the tests, the selector suite and the benchmarks.

use rand::{Rng, RngExt};

pub mod suite;

use reward_critic::critic::Discretization;

/// The generalized confusion matrix perturbation (`docs/algorithms.md`): `1 - omega`
/// on the diagonal, each row's other `n - 1` entries uniform random numbers
/// scaled to sum to `omega`.
#[derive(Clone, Debug)]
pub struct Gcm {
    pub disc: Discretization,
    pub matrix: Vec<Vec<f64>>,
}

/// A GCM matrix (rows: true bin): `1 - omega` on the diagonal, each row's other
/// `n - 1` entries uniform random numbers scaled to sum to `omega`.
pub fn gcm_matrix(n: usize, omega: f64, rng: &mut (impl Rng + ?Sized)) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| {
            let raw: Vec<f64> = (0..n).map(|j| if i == j { 0.0 } else { rng.random::<f64>() }).collect();
            let sum: f64 = raw.iter().sum();
            (0..n)
                .map(|j| {
                    if i == j {
                        1.0 - omega
                    } else if sum > 0.0 {
                        omega * raw[j] / sum
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect()
}

impl Gcm {
    pub fn new(n: u32, omega: f64, lo: f32, hi: f32, rng: &mut (impl Rng + ?Sized)) -> Self {
        Gcm { disc: Discretization::new(lo, hi, n), matrix: gcm_matrix(n as usize, omega, rng) }
    }

    /// `r~ = r + l * (y~ - y)` with `y~` drawn from row `y` (the clipped label of `r`).
    pub fn perturb(&self, r: f32, rng: &mut (impl Rng + ?Sized)) -> f32 {
        let y = self.disc.target(r) as usize;
        let u: f64 = rng.random();
        let mut acc = 0.0;
        let mut drawn = self.matrix[y].len() - 1;
        for (j, p) in self.matrix[y].iter().enumerate() {
            acc += p;
            if u < acc {
                drawn = j;
                break;
            }
        }
        (r as f64 + self.disc.width() * (drawn as f64 - y as f64)) as f32
    }
}

/// A fixed smooth reward `lo + (hi - lo) * sigmoid(w . x + b)` of the features,
/// drawn once from `rng`; spans most of `[lo, hi)`.
#[derive(Clone, Debug)]
pub struct SmoothReward {
    pub lo: f32,
    pub hi: f32,
    weights: Vec<f32>,
}

impl SmoothReward {
    pub fn new(dim: usize, lo: f32, hi: f32, rng: &mut (impl Rng + ?Sized)) -> Self {
        let scale = 2.5 / (dim as f32).sqrt();
        SmoothReward { lo, hi, weights: (0..dim).map(|_| rng.random_range(-scale..scale)).collect() }
    }

    pub fn eval(&self, x: &[f32]) -> f32 {
        let z: f32 = x.iter().zip(&self.weights).map(|(a, b)| a * b).sum::<f32>() * 1.5;
        let s = 1.0 / (1.0 + (-z).exp());
        // Keep a hair inside [lo, hi) so that the top edge stays in the last bin.
        self.lo + (self.hi - self.lo) * (0.001 + 0.998 * s)
    }
}

/// One round of samples.
#[derive(Clone, Debug, Default)]
pub struct Samples {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub true_rewards: Vec<f32>,
    pub observed: Vec<f32>,
}

/// Draws `rows` samples: features uniform in `[-1, 1]`, or, with `keys`, drawn
/// from that fixed set of feature vectors (each seen many times); true reward
/// `reward.eval`, observed reward perturbed by `noise`.
pub fn draw(
    rows: usize,
    obs_dim: usize,
    act_dim: usize,
    keys: Option<&[Vec<f32>]>,
    reward: &SmoothReward,
    noise: &dyn Fn(f32, &mut dyn rand::Rng) -> f32,
    rng: &mut dyn rand::Rng,
) -> Samples {
    let mut s = Samples::default();
    for _ in 0..rows {
        let x: Vec<f32> = match keys {
            Some(k) => k[rng.random_range(0..k.len())].clone(),
            None => (0..obs_dim + act_dim).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
        };
        let r = reward.eval(&x);
        s.obs.extend_from_slice(&x[..obs_dim]);
        s.actions.extend_from_slice(&x[obs_dim..]);
        s.true_rewards.push(r);
        s.observed.push(noise(r, rng));
    }
    s
}

/// A finite-key task: `n_keys` fixed feature vectors (each seen many times),
/// the reward a fixed smooth function of them, GCM noise on `[lo, hi)`; the
/// setting of the paper's Theorem 1.
pub struct KeyedGcmTask {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub keys: Vec<Vec<f32>>,
    pub reward: SmoothReward,
    pub gcm: Gcm,
    rng: rand_chacha::ChaCha8Rng,
}

impl KeyedGcmTask {
    #[allow(clippy::too_many_arguments)]
    pub fn new(obs_dim: usize, act_dim: usize, n_keys: usize, n_r: u32, omega: f64, lo: f32, hi: f32, seed: u64) -> Self {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let keys = keys(n_keys, obs_dim + act_dim, &mut rng);
        let reward = SmoothReward::new(obs_dim + act_dim, lo, hi, &mut rng);
        let gcm = Gcm::new(n_r, omega, lo, hi, &mut rng);
        KeyedGcmTask { obs_dim, act_dim, keys, reward, gcm, rng }
    }

    /// `rows` fresh samples (new keys drawn, new noise).
    pub fn round(&mut self, rows: usize) -> Samples {
        let gcm = self.gcm.clone();
        draw(rows, self.obs_dim, self.act_dim, Some(&self.keys), &self.reward, &move |r, rng| gcm.perturb(r, rng), &mut self.rng)
    }
}

/// `count` random feature vectors in `[-1, 1]^dim`.
pub fn keys(count: usize, dim: usize, rng: &mut (impl Rng + ?Sized)) -> Vec<Vec<f32>> {
    (0..count).map(|_| (0..dim).map(|_| rng.random_range(-1.0f32..1.0)).collect()).collect()
}

/// Share of `corrected` within `tol` of `truth`.
pub fn share_within(corrected: &[f32], truth: &[f32], tol: f32) -> f64 {
    corrected.iter().zip(truth).filter(|(c, t)| (*c - *t).abs() < tol).count() as f64 / truth.len() as f64
}

/// Mean absolute error.
pub fn mean_abs_error(corrected: &[f32], truth: &[f32]) -> f64 {
    corrected.iter().zip(truth).map(|(c, t)| (c - t).abs() as f64).sum::<f64>() / truth.len() as f64
}

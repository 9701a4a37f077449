//! The GDRC selector suite (issue 7): synthetic settings, and per setting the
//! outcome of every selector and range estimate against DRC with the true
//! discretization (the ceiling) and the perturbed reward (the floor).
//!
//! Selection does not change training (every candidate trains on every round),
//! so each setting trains one GDRC ensemble per range estimate, records each
//! round's per-candidate cross-entropies and each candidate's final
//! corrections, and replays every selector's votes on those records.
//! Driven by `examples/selector_suite.rs`; a slice runs as a regression test.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::{draw, keys, mean_abs_error, share_within, Gcm, Samples, SmoothReward};
use reward_critic::critic::select::{select, Votes};
use reward_critic::critic::{
    Batch, Bins, CandidateBins, Critic, CriticConfig, Discretization, GdrcConfig, MethodConfig, RangeEstimate, Regime, Selector,
};

#[derive(Clone, Debug)]
pub struct Setting {
    pub noise: Noise,
    pub lo: f32,
    pub hi: f32,
    pub dim: usize,
    /// Finite set of feature vectors (each seen many times) instead of continuous ones.
    pub keys: Option<usize>,
    pub seed: u64,
}

#[derive(Clone, Debug)]
pub enum Noise {
    Gcm { n_r: u32, omega: f64 },
    Gaussian { sigma: f32 },
    Uniform { omega: f64 },
    RangeUniform { omega: f64 },
}

pub const SELECTORS: [Selector; 2] = [Selector::Paper, Selector::Knee];
/// Range estimates compared: (name, how, percentiles).
pub const ESTIMATES: [(&str, RangeEstimate, (f64, f64)); 3] = [
    ("p1-99", RangeEstimate::Percentile, (1.0, 99.0)),
    ("edge1-99", RangeEstimate::Edge, (1.0, 99.0)),
    ("minmax", RangeEstimate::Percentile, (0.0, 100.0)),
];
/// How much each setting trains.
#[derive(Clone, Copy, Debug)]
pub struct Size {
    pub rounds: usize,
    pub rows: usize,
    pub hidden: usize,
}

/// A range estimate under comparison: (name, how, percentiles).
pub type Estimate = (&'static str, RangeEstimate, (f64, f64));

/// One selector's outcome on one setting.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub chosen: u32,
    /// Rounds until the leader was final (1-based), for the record.
    pub settled: usize,
    pub share: f64,
    pub mae: f64,
}

pub struct SettingResult {
    pub setting: Setting,
    pub estimate: &'static str,
    pub by_selector: Vec<(Selector, Outcome)>,
    pub ceiling: Option<(f64, f64)>,
    pub observed: (f64, f64),
}

/// A perturbation of one reward.
type NoiseFn = Box<dyn Fn(f32, &mut dyn rand::Rng) -> f32>;

fn sample(
    setting: &Setting,
    reward: &SmoothReward,
    keyset: &Option<Vec<Vec<f32>>>,
    gcm: &Option<Gcm>,
    rows: usize,
    rng: &mut ChaCha8Rng,
) -> Samples {
    let (lo, hi) = (setting.lo, setting.hi);
    let noise: NoiseFn = match &setting.noise {
        Noise::Gcm { .. } => {
            let g = gcm.clone().unwrap();
            Box::new(move |r, rng| g.perturb(r, rng))
        }
        Noise::Gaussian { sigma } => {
            let s = *sigma;
            Box::new(move |r, rng| {
                // Box-Muller from two uniforms.
                let (u1, u2): (f32, f32) = (rand::RngExt::random_range(rng, 1e-7f32..1.0), rand::RngExt::random(rng));
                r + s * (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
            })
        }
        Noise::Uniform { omega } => {
            let o = *omega;
            Box::new(
                move |r, rng| {
                    if rand::RngExt::random::<f64>(rng) < o {
                        rand::RngExt::random_range(rng, -1.0f32..1.0)
                    } else {
                        r
                    }
                },
            )
        }
        Noise::RangeUniform { omega } => {
            let o = *omega;
            Box::new(move |r, rng| if rand::RngExt::random::<f64>(rng) < o { rand::RngExt::random_range(rng, lo..hi) } else { r })
        }
    };
    let obs_dim = setting.dim - 1;
    draw(rows, obs_dim, 1, keyset.as_deref(), reward, &*noise, rng)
}

fn batch(s: &Samples) -> Batch<'_> {
    Batch { obs: &s.obs, actions: &s.actions, rewards: &s.observed, next_obs: None, trusted: None }
}

/// One setting's data: its training rounds, held-out samples and the GCM (if any).
struct Drawn {
    rounds: Vec<Samples>,
    eval: Samples,
    gcm: Option<Gcm>,
    /// "Recovered" means within 5% of this: a true bin (GCM) or a tenth of the range.
    bin: f32,
}

impl Drawn {
    fn new(setting: &Setting, size: Size) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(setting.seed);
        let reward = SmoothReward::new(setting.dim, setting.lo, setting.hi, &mut rng);
        let keyset = setting.keys.map(|k| keys(k, setting.dim, &mut rng));
        let gcm = match setting.noise {
            Noise::Gcm { n_r, omega } => Some(Gcm::new(n_r, omega, setting.lo, setting.hi, &mut rng)),
            _ => None,
        };
        let rounds = (0..size.rounds).map(|_| sample(setting, &reward, &keyset, &gcm, size.rows, &mut rng)).collect();
        let eval = sample(setting, &reward, &keyset, &gcm, size.rows, &mut rng);
        let bin = match setting.noise {
            Noise::Gcm { n_r, .. } => (setting.hi - setting.lo) / n_r as f32,
            _ => (setting.hi - setting.lo) / 10.0,
        };
        Drawn { rounds, eval, gcm, bin }
    }

    /// (share recovered, MAE) of corrections of the held-out samples.
    fn score(&self, corrected: &[f32]) -> (f64, f64) {
        (share_within(corrected, &self.eval.true_rewards, 0.05 * self.bin), mean_abs_error(corrected, &self.eval.true_rewards))
    }

    /// DRC told the true discretization, trained on the rounds: the ceiling.
    fn ceiling(&self, setting: &Setting, size: Size) -> Option<(f64, f64)> {
        self.gcm.as_ref().map(|g| {
            let disc = Discretization::new(setting.lo, setting.hi, g.disc.n);
            let mut c = CriticConfig::new(MethodConfig::drc(disc), setting.dim - 1, 1);
            c.hidden = Some(vec![size.hidden; 2]);
            c.seed = setting.seed;
            let mut critic = Critic::new(c).unwrap();
            for s in &self.rounds {
                critic.train_round(&batch(s)).unwrap();
            }
            self.score(&critic.correct(&batch(&self.eval)).unwrap().rewards)
        })
    }
}

/// Runs one setting for every estimate in `estimates`.
pub fn run(setting: &Setting, size: Size, estimates: &[Estimate]) -> Vec<SettingResult> {
    let drawn = Drawn::new(setting, size);
    let (rounds, eval) = (&drawn.rounds, &drawn.eval);
    let score = |c: &[f32]| drawn.score(c);

    let ceiling = drawn.ceiling(setting, size);
    let observed = score(&eval.observed);

    estimates
        .iter()
        .map(|&(estimate, how, percentiles)| {
            let bins =
                Bins::Candidates(CandidateBins { range_estimate: how, range_percentiles: percentiles, ..Default::default() });
            let method = MethodConfig::Gdrc(GdrcConfig { bins, ..Default::default() });
            let mut c = CriticConfig::new(method, setting.dim - 1, 1);
            c.hidden = Some(vec![size.hidden; 2]);
            c.seed = setting.seed;
            let mut critic = Critic::new(c).unwrap();
            let mut curves = Vec::new();
            for s in rounds {
                critic.train_round(&batch(s)).unwrap();
                curves.push(critic.stats().cross_entropy);
            }
            let candidates = critic.stats().candidates;
            if std::env::var_os("SUITE_CURVES").is_some() {
                let f = |v: &[f64]| v.iter().map(|x| format!("{x:.3}")).collect::<Vec<_>>().join(" ");
                eprintln!("{:?} {} final CE: {}", setting.noise, estimate, f(curves.last().unwrap()));
            }
            let each = critic.correct_by_each_candidate(&batch(eval)).unwrap().unwrap();
            let by_selector = SELECTORS
                .iter()
                .map(|&sel| {
                    let mut votes = Votes::new(candidates.len(), 0.9);
                    let mut leaders = Vec::new();
                    for ce in &curves {
                        votes.vote(select(sel, ce));
                        leaders.push(votes.leader());
                    }
                    let last = *leaders.last().unwrap();
                    let settled = leaders.iter().rposition(|&l| l != last).map_or(1, |i| i + 2);
                    let (share, mae) = score(&each[last]);
                    (sel, Outcome { chosen: candidates[last], settled, share, mae })
                })
                .collect();
            SettingResult { setting: setting.clone(), estimate, by_selector, ceiling, observed }
        })
        .collect()
}

/// Default GDRC (bins on the lattice) on one setting: `(share, mae)` on the
/// held-out samples, the ceiling, the observed, and whether a lattice was found.
pub struct LatticeResult {
    pub setting: Setting,
    pub outcome: (f64, f64),
    pub ceiling: Option<(f64, f64)>,
    pub observed: (f64, f64),
    pub found: bool,
    pub spacing: Option<f64>,
}

/// Runs default GDRC (`bins = lattice`) on `setting`, on the same rounds and
/// held-out samples as [`run`] draws.
pub fn run_lattice(setting: &Setting, size: Size) -> LatticeResult {
    let drawn = Drawn::new(setting, size);
    let mut method = MethodConfig::gdrc();
    // SUITE_LATTICE_HOLD: the session's lattice_hold, for comparing holds side by side.
    if let (MethodConfig::Gdrc(g), Ok(hold)) = (&mut method, std::env::var("SUITE_LATTICE_HOLD")) {
        g.bins = Bins::Lattice { hold: hold.parse().expect("SUITE_LATTICE_HOLD: a round count") };
    }
    let mut c = CriticConfig::new(method, setting.dim - 1, 1);
    c.hidden = Some(vec![size.hidden; 2]);
    c.seed = setting.seed;
    let mut critic = Critic::new(c).unwrap();
    for s in &drawn.rounds {
        critic.train_round(&batch(s)).unwrap();
    }
    let stats = critic.stats();
    LatticeResult {
        setting: setting.clone(),
        outcome: drawn.score(&critic.correct(&batch(&drawn.eval)).unwrap().rewards),
        ceiling: drawn.ceiling(setting, size),
        observed: drawn.score(&drawn.eval.observed),
        // Held: the last round found none, but corrects on the lattice of an earlier one.
        found: matches!(stats.regime, Some(Regime::Lattice | Regime::Held)),
        spacing: stats.lattice.map(|l| l.spacing),
    }
}

pub fn settings(full: bool) -> Vec<Setting> {
    let mut out = Vec::new();
    if let Ok(one) = std::env::var("SUITE_ONE") {
        // "n_r,omega,lo,hi,dim,keys" (keys 0: continuous), for probing one setting.
        let v: Vec<f64> = one.split(',').map(|x| x.parse().expect("number")).collect();
        let keys = (v[5] > 0.0).then_some(v[5] as usize);
        return vec![Setting {
            noise: Noise::Gcm { n_r: v[0] as u32, omega: v[1] },
            lo: v[2] as f32,
            hi: v[3] as f32,
            dim: v[4] as usize,
            keys,
            seed: 1,
        }];
    }
    let n_rs: &[u32] = if full { &[3, 5, 6, 8, 10, 12, 16, 17, 20] } else { &[5, 6, 8, 10] };
    let omegas: &[f64] = if full { &[0.2, 0.5] } else { &[0.3] };
    // (lo, hi, dim, keys): offsets and widths of the range, feature sizes, continuous and finite keys.
    let shapes: &[(f32, f32, usize, Option<usize>)] = if full {
        &[(0.0, 1.0, 12, None), (-5.0, 7.0, 8, Some(100)), (0.5, 6.5, 40, None)]
    } else {
        &[(-5.0, 7.0, 8, Some(100))]
    };
    let mut seed = 0;
    for &n_r in n_rs {
        for &omega in omegas {
            for &(lo, hi, dim, keys) in shapes {
                seed += 1;
                out.push(Setting { noise: Noise::Gcm { n_r, omega }, lo, hi, dim, keys, seed });
            }
        }
    }
    if full {
        for noise in [
            Noise::Gaussian { sigma: 0.1 },
            Noise::Gaussian { sigma: 0.4 },
            Noise::Uniform { omega: 0.3 },
            Noise::RangeUniform { omega: 0.3 },
        ] {
            seed += 1;
            out.push(Setting { noise, lo: -1.0, hi: 1.0, dim: 12, keys: None, seed });
        }
    }
    out
}

impl Setting {
    /// Whether `n` is the true bin count (`Some(true)`), a multiple of it
    /// (`Some(false)`), or neither (`None`); `None` too for non-GCM noise.
    pub fn aligned(&self, n: u32) -> Option<bool> {
        match self.noise {
            Noise::Gcm { n_r, .. } if n == n_r => Some(true),
            Noise::Gcm { n_r, .. } if n % n_r == 0 => Some(false),
            _ => None,
        }
    }
}

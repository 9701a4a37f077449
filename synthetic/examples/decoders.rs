//! The decoders of DRC with a known confusion matrix `C` (issue 15, defect 5),
//! side by side on the same trained critics: the mode of the critic's
//! distribution `p` over observed bins (the paper), the likelihood
//! `argmax_y sum_k p_k ln C[y][k]`, and the mixture (`p ~ pi C`, `pi` by EM).
//!
//! Settings: GCM with `n_r` in {5, 10, 17} and omega in {0.3, 0.5, 0.7, 0.9} on
//! finite keys (40 states, each seen often: the critic learns whole rows) and
//! on continuous states (the critic blends rows near bin edges), seeds 1-4; and
//! CartPole's flip (true reward always +1, flipped to -1 with probability
//! omega; `C = [[1, 0], [omega, 1 - omega]]`). Each setting trains one DRC
//! critic (64x64, 10 rounds of 3000) and corrects a fresh draw of 4000 with
//! each decoder. Prints CSV: the share of rewards recovered exactly, and each
//! decoder's milliseconds for those 4000 (one forward pass included).
//!
//! `cargo run --release --example decoders -- [out.csv]`

use std::io::Write;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{
    Batch, Critic, CriticConfig, Discretization, DrcConfig, DrcDecoding, Loss, MatrixDecoder, MethodConfig,
};
use reward_critic_synthetic::{draw, keys, share_within, Gcm, Samples, SmoothReward};

const OBS: usize = 5;
const ACT: usize = 2;
const ROUNDS: usize = 10;
const ROWS: usize = 3000;

struct Setting {
    kind: &'static str,
    n_r: u32,
    omega: f64,
    seed: u64,
}

fn run(s: &Setting) -> String {
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    let (lo, hi) = if s.kind == "flip" { (-2.0, 2.0) } else { (0.0, s.n_r as f32) };
    let keyed = (s.kind == "keyed").then(|| keys(40, OBS + ACT, &mut rng));
    let reward = if s.kind == "flip" {
        SmoothReward::new(OBS + ACT, 0.99, 1.01, &mut rng)
    } else {
        SmoothReward::new(OBS + ACT, lo, hi, &mut rng)
    };
    let gcm = if s.kind == "flip" {
        Gcm { disc: Discretization::new(lo, hi, 2), matrix: vec![vec![1.0, 0.0], vec![s.omega, 1.0 - s.omega]] }
    } else {
        Gcm::new(s.n_r, s.omega, lo, hi, &mut rng)
    };
    let decoding = DrcDecoding::Matrix { confusion_matrix: gcm.matrix.clone(), decoder: MatrixDecoder::default() };
    let drc = DrcConfig { discretization: Discretization::new(lo, hi, gcm.disc.n), loss: Loss::default(), decoding };
    let mut config = CriticConfig::new(MethodConfig::Drc(drc), OBS, ACT);
    config.hidden = Some(vec![64, 64]);
    config.lr = Some(3e-3);
    let mut critic = Critic::new(config).unwrap();
    let mut round = |rows: usize| -> Samples {
        let g = gcm.clone();
        draw(rows, OBS, ACT, keyed.as_deref(), &reward, &move |r, rng| g.perturb(r, rng), &mut rng)
    };
    for _ in 0..ROUNDS {
        let s = round(ROWS);
        critic
            .train_round(&Batch { obs: &s.obs, actions: &s.actions, rewards: &s.observed, next_obs: None, trusted: None })
            .unwrap();
    }
    let eval = round(4000);
    let batch = Batch { obs: &eval.obs, actions: &eval.actions, rewards: &eval.observed, next_obs: None, trusted: None };
    let timed = |rule| {
        let t = Instant::now();
        let out = critic.correct_decoded(&batch, rule).unwrap().unwrap();
        (share_within(&out, &eval.true_rewards, 1e-3), t.elapsed().as_secs_f64() * 1e3)
    };
    let (mode, likelihood, mixture) = (timed(None), timed(Some(MatrixDecoder::Likelihood)), timed(Some(MatrixDecoder::Mixture)));
    format!(
        "{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.2},{:.2},{:.2}",
        s.kind,
        gcm.disc.n,
        s.omega,
        s.seed,
        share_within(&eval.observed, &eval.true_rewards, 1e-3),
        mode.0,
        likelihood.0,
        mixture.0,
        mode.1,
        likelihood.1,
        mixture.1
    )
}

fn main() {
    let mut settings = Vec::new();
    for kind in ["keyed", "continuous"] {
        for n_r in [5, 10, 17] {
            for omega in [0.3, 0.5, 0.7, 0.9] {
                for seed in 1..=4 {
                    settings.push(Setting { kind, n_r, omega, seed });
                }
            }
        }
    }
    for omega in [0.1, 0.2, 0.3, 0.4] {
        for seed in 1..=4 {
            settings.push(Setting { kind: "flip", n_r: 2, omega, seed });
        }
    }
    let mut out: Box<dyn Write> = match std::env::args().nth(1) {
        Some(path) => Box::new(std::fs::File::create(path).expect("out file")),
        None => Box::new(std::io::stdout()),
    };
    writeln!(out, "kind,n_r,omega,seed,observed,mode,likelihood,mixture,ms_mode,ms_likelihood,ms_mixture").unwrap();
    for s in &settings {
        let line = run(s);
        eprintln!("{line}");
        writeln!(out, "{line}").unwrap();
    }
}

//! Times GDRC training rounds on the reference workload (ARCHITECTURE.md):
//! 4000 samples, 22 features, 9 critics n_o = 2..18, hidden 256x256, 40
//! full-batch Adam steps. Prints one JSON line per round: `{"seconds": ...}`.
//!
//! `cargo run --release --example gdrc_round -- [rounds]`; driven by
//! `benchmarks/gdrc_round.py`, which runs PyTorch beside it.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{Batch, Critic, CriticConfig, Method};
use reward_critic::synthetic::{draw, Gcm, SmoothReward};

fn main() {
    let rounds: usize = std::env::args().nth(1).map_or(3, |a| a.parse().expect("rounds"));
    let (obs_dim, act_dim, rows) = (19, 3, 4000);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let reward = SmoothReward::new(obs_dim + act_dim, 0.0, 6.0, &mut rng);
    let gcm = Gcm::new(10, 0.3, 0.0, 6.0, &mut rng);
    let mut critic = Critic::new(CriticConfig::new(Method::Gdrc, obs_dim, act_dim)).unwrap();
    for _ in 0..rounds {
        let gcm = gcm.clone();
        let s = draw(rows, obs_dim, act_dim, None, &reward, &move |r, rng| gcm.perturb(r, rng), &mut rng);
        let batch = Batch { obs: &s.obs, actions: &s.actions, rewards: &s.observed, next_obs: None };
        let t = Instant::now();
        critic.train_round(&batch).unwrap();
        let train = t.elapsed().as_secs_f64();
        let t = Instant::now();
        critic.correct(&batch).unwrap();
        println!("{{\"seconds\": {train:.4}, \"inference_ms\": {:.2}}}", t.elapsed().as_secs_f64() * 1e3);
    }
}

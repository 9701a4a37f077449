//! Times training rounds on the reference workload (`docs/architecture.md`): 4000
//! samples, 22 features, hidden 256x256, 40 full-batch Adam steps, GCM n_r 10.
//! `candidates` (default here, the paper's 9 critics n_o = 2..18, what
//! `benchmarks/gdrc_round.py` compares with PyTorch), `lattice` (the service's
//! default GDRC: the lattice estimate and one critic) or `drc` (one critic told
//! the discretization). Prints one JSON line per round: `{"seconds": ...}`, the
//! process's CPU seconds in training (`cpu_seconds`, Linux: from `/proc/self/stat`,
//! 10 ms ticks).
//!
//! `cargo run --release --example gdrc_round -- [rounds] [candidates|lattice|drc]`

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{Batch, Bins, CandidateBins, Critic, CriticConfig, Discretization, GdrcConfig, MethodConfig};
use reward_critic_synthetic::{draw, Gcm, SmoothReward};

fn main() {
    let rounds: usize = std::env::args().nth(1).map_or(3, |a| a.parse().expect("rounds"));
    let (obs_dim, act_dim, rows) = (19, 3, 4000);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let reward = SmoothReward::new(obs_dim + act_dim, 0.0, 6.0, &mut rng);
    let gcm = Gcm::new(10, 0.3, 0.0, 6.0, &mut rng);
    let mode = std::env::args().nth(2).unwrap_or_else(|| "candidates".into());
    let method = match mode.as_str() {
        "candidates" => MethodConfig::Gdrc(GdrcConfig { bins: Bins::Candidates(CandidateBins::default()), ..Default::default() }),
        "lattice" => MethodConfig::gdrc(),
        "drc" => MethodConfig::drc(Discretization::new(0.0, 6.0, 10)),
        other => panic!("unknown mode {other:?}: candidates, lattice or drc"),
    };
    let config = CriticConfig::new(method, obs_dim, act_dim);
    let mut critic = Critic::new(config).unwrap();
    for _ in 0..rounds {
        let gcm = gcm.clone();
        let s = draw(rows, obs_dim, act_dim, None, &reward, &move |r, rng| gcm.perturb(r, rng), &mut rng);
        let batch = Batch { obs: &s.obs, actions: &s.actions, rewards: &s.observed, next_obs: None, trusted: None };
        let (t, cpu) = (Instant::now(), cpu_seconds());
        critic.train_round(&batch).unwrap();
        let train = t.elapsed().as_secs_f64();
        let train_cpu = cpu_seconds() - cpu;
        let t = Instant::now();
        critic.correct(&batch).unwrap();
        println!(
            "{{\"seconds\": {train:.4}, \"cpu_seconds\": {train_cpu:.2}, \"inference_ms\": {:.2}}}",
            t.elapsed().as_secs_f64() * 1e3
        );
    }
}

/// User plus system CPU seconds of this process so far (every thread); NaN off Linux.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return f64::NAN };
    // Fields after the command name (which may hold spaces) closed by ')': utime and
    // stime are the 12th and 13th of them, in clock ticks (100 a second on Linux).
    let fields: Vec<&str> = stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (ticks(11) + ticks(12)) / 100.0
}

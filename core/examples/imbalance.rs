//! Class-imbalance collapse (issue 7; the paper's HalfCheetah failure): DRC with
//! the true discretization on a reward whose bins are highly skewed, against the
//! same task with a balanced reward. Reports how often the critic predicts the
//! majority bin, and the share of rewards recovered overall and off the majority.
//!
//! `cargo run --release --example imbalance`

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{Batch, Critic, CriticConfig, Discretization, MethodConfig};
use reward_critic_synthetic::{draw, keys, share_within, Gcm, Samples, SmoothReward};

const N_R: u32 = 10;
const DIM: usize = 8;

fn rounds(skew: f32, continuous: bool, seed: u64, rounds: usize, rows: usize) -> (Vec<Samples>, Samples, Gcm) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let reward = SmoothReward::new(DIM, 0.0, 1.0, &mut rng);
    let keyset = keys(200, DIM, &mut rng);
    let gcm = Gcm::new(N_R, 0.3, 0.0, 1.0, &mut rng);
    let make = |rng: &mut ChaCha8Rng| {
        let mut s = draw(rows, DIM - 1, 1, (!continuous).then_some(&keyset[..]), &reward, &|r, _| r, rng);
        for r in &mut s.true_rewards {
            *r = r.powf(skew); // skew > 1 piles the rewards into the bottom bins
        }
        s.observed = s.true_rewards.iter().map(|&r| gcm.perturb(r, rng)).collect();
        s
    };
    let train: Vec<Samples> = (0..rounds).map(|_| make(&mut rng)).collect();
    let eval = make(&mut rng);
    (train, eval, gcm)
}

fn main() {
    println!("| features | reward | share in majority bin (true) | predicted majority bin | recovered | recovered off the majority bin |");
    println!("| --- | --- | --- | --- | --- | --- |");
    for continuous in [false, true] {
        for (name, skew) in [("balanced", 1.0f32), ("skewed (r^4)", 4.0), ("very skewed (r^8)", 8.0)] {
            let (train, eval, gcm) = rounds(skew, continuous, 3, 12, 3000);
            let mut c = CriticConfig::new(MethodConfig::drc(Discretization::new(0.0, 1.0, N_R)), DIM - 1, 1);
            c.hidden = Some(vec![96, 96]);
            let mut critic = Critic::new(c).unwrap();
            for s in &train {
                critic
                    .train_round(&Batch { obs: &s.obs, actions: &s.actions, rewards: &s.observed, next_obs: None, trusted: None })
                    .unwrap();
            }
            let out = critic
                .correct(&Batch {
                    obs: &eval.obs,
                    actions: &eval.actions,
                    rewards: &eval.observed,
                    next_obs: None,
                    trusted: None,
                })
                .unwrap()
                .rewards;
            let label = |r: f32| gcm.disc.target(r);
            let mut counts = vec![0usize; N_R as usize];
            for &r in &eval.true_rewards {
                counts[label(r) as usize] += 1;
            }
            let majority = (0..N_R as usize).max_by_key(|&k| counts[k]).unwrap() as u32;
            let n = eval.true_rewards.len() as f64;
            let predicted_majority = out.iter().filter(|&&r| label(r) == majority).count() as f64 / n;
            let tol = 0.05 * gcm.disc.width() as f32;
            let minority: Vec<usize> =
                (0..eval.true_rewards.len()).filter(|&i| label(eval.true_rewards[i]) != majority).collect();
            let off = minority.iter().filter(|&&i| (out[i] - eval.true_rewards[i]).abs() < tol).count() as f64
                / minority.len().max(1) as f64;
            println!(
                "| {} | {name} | {:.3} | {:.3} | {:.3} | {:.3} |",
                if continuous { "continuous" } else { "200 keys" },
                counts[majority as usize] as f64 / n,
                predicted_majority,
                share_within(&out, &eval.true_rewards, tol),
                off
            );
        }
    }
}

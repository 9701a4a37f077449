//! Drives a session end to end: CartPole-style rewards (+1 every step) flipped
//! to -1 with probability 0.3, corrected by a DRC session over one stream.
//!
//! ```sh
//! cargo run --release --bin reward-critic-server &            # in one shell
//! cargo run --release -p reward-critic-client --example drive_session -- http://127.0.0.1:50051
//! ```

use reward_critic_client::{config, pb, Batch, Client, ConnectOptions, SessionConfig};

/// A tiny deterministic generator, so the example needs no other crate.
struct Lcg(u64);
impl Lcg {
    fn uniform(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let addr = std::env::args().nth(1).unwrap_or_else(|| "http://127.0.0.1:50051".into());
    let token = std::env::var("REWARD_CRITIC_TOKEN").ok();
    let mut client = Client::connect(&addr, ConnectOptions { token, ..Default::default() }).await?;

    // {-1, +1} sit in their own bins on (-2, 2) with 2 bins (see README).
    let session = client
        .create_session(SessionConfig {
            n_bins: Some(2),
            reward_range: Some(pb::Range { lo: -2.0, hi: 2.0 }),
            hidden: vec![64, 64],
            ..config("drc", 4, 2)
        })
        .await?;
    println!("session {}", session.id);

    let mut rng = Lcg(7);
    let mut stream = client.correct_stream().await?;
    for round in 1..=5 {
        let rows = 2000;
        let obs: Vec<f32> = (0..rows * 4).map(|_| rng.uniform() * 2.0 - 1.0).collect();
        let actions: Vec<f32> = (0..rows).flat_map(|_| if rng.uniform() < 0.5 { [1.0, 0.0] } else { [0.0, 1.0] }).collect();
        let rewards: Vec<f32> = (0..rows).map(|_| if rng.uniform() < 0.3 { -1.0 } else { 1.0 }).collect();
        let batch =
            Batch { obs: &obs, obs_dim: 4, actions: &actions, act_dim: 2, rewards: &rewards, next_obs: None, trusted: None };
        let out = stream.correct(&session.id, &batch, true).await?;
        let observed_true = rewards.iter().filter(|&&r| r == 1.0).count() as f64 / rows as f64;
        let corrected_true = out.rewards.iter().filter(|&&r| r == 1.0).count() as f64 / rows as f64;
        println!("round {round}: true rewards observed {observed_true:.3}, after correction {corrected_true:.3}");
    }
    let stats = client.get_session(&session.id).await?.stats.unwrap_or_default();
    println!("rounds {}, samples {}, memory {} bytes", stats.rounds, stats.samples_seen, stats.memory_bytes);
    client.delete_session(&session.id).await?;
    Ok(())
}

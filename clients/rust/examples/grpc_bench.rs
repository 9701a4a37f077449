//! Latency and throughput of `correct` through gRPC (benchmark, not a test):
//! inference-only batches of 4000 samples on a trained GDRC session
//! (22 features, 256x256), one-sample round trips, unary and on a stream, and
//! one-sample inference on a session while it trains a round (the paper's
//! 9-critic ensemble, so the round is long). Prints medians and p99s.
//!
//! `benchmarks/grpc_bench.sh` starts a server and runs this against it.

use std::time::Instant;

use reward_critic_client::{config, request, Batch, Client, ConnectOptions};

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let addr = std::env::args().nth(1).unwrap_or_else(|| "http://127.0.0.1:50051".into());
    let mut client = Client::connect(&addr, ConnectOptions::default()).await?;
    let (obs_dim, act_dim, rows) = (19usize, 3usize, 4000usize);
    if let Some(n) = std::env::args().nth(2).and_then(|a| a.strip_prefix("--idle-sessions=").map(|n| n.parse::<usize>())) {
        // Memory: n GDRC sessions of the reference shape, each trained one
        // (one-step) round so every buffer is touched, then left idle.
        let n = n?;
        let obs = vec![0.1f32; 100 * obs_dim];
        let actions = vec![0.2f32; 100 * act_dim];
        let rewards: Vec<f32> = (0..100).map(|i| i as f32 / 20.0).collect();
        let batch = Batch { obs: &obs, obs_dim, actions: &actions, act_dim, rewards: &rewards, next_obs: None, trusted: None };
        let mut reported = 0u64;
        for _ in 0..n {
            let cfg =
                reward_critic_client::SessionConfig { train_steps: Some(1), ..config("gdrc", obs_dim as u32, act_dim as u32) };
            let s = client.create_session(cfg).await?;
            client.correct(&s.id, &batch, true).await?;
            reported += client.get_session(&s.id).await?.stats.unwrap_or_default().memory_bytes;
        }
        println!("{n} idle GDRC sessions: {:.0} MiB reported by their stats", reported as f64 / (1 << 20) as f64);
        return Ok(());
    }
    if let Some(clients) = std::env::args().nth(2).and_then(|a| a.strip_prefix("--clients=").map(|n| n.parse::<usize>())) {
        return concurrent(&addr, clients?, obs_dim, act_dim).await;
    }
    let session = client.create_session(config("gdrc", obs_dim as u32, act_dim as u32)).await?;
    let obs: Vec<f32> = (0..rows * obs_dim).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
    let actions: Vec<f32> = (0..rows * act_dim).map(|i| ((i * 104729) % 1000) as f32 / 500.0 - 1.0).collect();
    let rewards: Vec<f32> = (0..rows).map(|i| ((i * 31) % 60) as f32 / 10.0).collect();
    let batch = Batch { obs: &obs, obs_dim, actions: &actions, act_dim, rewards: &rewards, next_obs: None, trusted: None };
    let t = Instant::now();
    client.correct(&session.id, &batch, true).await?;
    println!("one GDRC training round through gRPC: {:.2} s", t.elapsed().as_secs_f64());

    let mut big = Vec::new();
    for _ in 0..50 {
        let t = Instant::now();
        client.correct(&session.id, &batch, false).await?;
        big.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!("inference correct, 4000 samples: p50 {:.2} ms, p99 {:.2} ms (50 calls)", pct(&mut big, 0.5), pct(&mut big, 0.99));

    let one = Batch { obs: &obs[..obs_dim], actions: &actions[..act_dim], rewards: &rewards[..1], ..batch };
    for _ in 0..200 {
        client.correct(&session.id, &one, false).await?; // warm-up
    }
    let mut unary = Vec::new();
    for _ in 0..3000 {
        let t = Instant::now();
        client.correct(&session.id, &one, false).await?;
        unary.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!("one-sample unary round trip: p50 {:.3} ms, p99 {:.3} ms (3000 calls)", pct(&mut unary, 0.5), pct(&mut unary, 0.99));

    let mut stream = client.correct_stream().await?;
    let req = request(&session.id, &one, false);
    let mut streamed = Vec::new();
    for i in 0..3200 {
        let t = Instant::now();
        stream.send(req.clone()).await?;
        stream.next().await?;
        if i >= 200 {
            streamed.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    println!(
        "one-sample stream round trip: p50 {:.3} ms, p99 {:.3} ms (3000 calls)",
        pct(&mut streamed, 0.5),
        pct(&mut streamed, 0.99)
    );
    client.delete_session(&session.id).await?;

    // Inference on a session while it trains: a round trains a copy, so these do not wait.
    let ensemble =
        reward_critic_client::SessionConfig { bins: "candidates".into(), ..config("gdrc", obs_dim as u32, act_dim as u32) };
    let session = client.create_session(ensemble).await?;
    client.correct(&session.id, &batch, true).await?;
    let mut trainer = Client::connect(&addr, ConnectOptions::default()).await?;
    let (id, owned) = (session.id.clone(), (obs.clone(), actions.clone(), rewards.clone()));
    let round = tokio::spawn(async move {
        let b = Batch { obs: &owned.0, obs_dim, actions: &owned.1, act_dim, rewards: &owned.2, next_obs: None, trusted: None };
        let t = Instant::now();
        trainer.correct(&id, &b, true).await.map(|_| t.elapsed().as_secs_f64())
    });
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let mut during = Vec::new();
    while !round.is_finished() && during.len() < 20_000 {
        let t = Instant::now();
        client.correct(&session.id, &one, false).await?;
        during.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let round_seconds = round.await??;
    println!(
        "one-sample inference while the session trains a {round_seconds:.1} s round: p50 {:.3} ms, p99 {:.3} ms ({} calls)",
        pct(&mut during, 0.5),
        pct(&mut during, 0.99),
        during.len()
    );
    client.delete_session(&session.id).await?;
    Ok(())
}

/// Load: `clients` connections, each 2000 one-sample inference calls on one
/// shared trained session, at once. Prints p50/p99 over all calls and the errors.
async fn concurrent(addr: &str, clients: usize, obs_dim: usize, act_dim: usize) -> Result<(), Box<dyn std::error::Error>> {
    let mut client = Client::connect(addr, ConnectOptions::default()).await?;
    let session = client
        .create_session(reward_critic_client::SessionConfig {
            n_bins: Some(10),
            reward_range: Some(reward_critic_client::pb::Range { lo: 0.0, hi: 6.0 }),
            ..config("drc", obs_dim as u32, act_dim as u32)
        })
        .await?;
    let obs: Vec<f32> = (0..100 * obs_dim).map(|i| (i % 7) as f32 / 7.0).collect();
    let actions: Vec<f32> = (0..100 * act_dim).map(|i| (i % 5) as f32 / 5.0).collect();
    let rewards: Vec<f32> = (0..100).map(|i| (i % 60) as f32 / 10.0).collect();
    client
        .correct(
            &session.id,
            &Batch { obs: &obs, obs_dim, actions: &actions, act_dim, rewards: &rewards, next_obs: None, trusted: None },
            true,
        )
        .await?;
    let mut tasks = Vec::new();
    for _ in 0..clients {
        let (addr, id) = (addr.to_string(), session.id.clone());
        let (o, a) = (obs[..obs_dim].to_vec(), actions[..act_dim].to_vec());
        tasks.push(tokio::spawn(async move {
            let mut c = Client::connect(&addr, ConnectOptions::default()).await.expect("connect");
            let one = Batch { obs: &o, obs_dim, actions: &a, act_dim, rewards: &[1.0], next_obs: None, trusted: None };
            let (mut lat, mut errors) = (Vec::new(), 0usize);
            for _ in 0..2000 {
                let t = Instant::now();
                match c.correct(&id, &one, false).await {
                    Ok(_) => lat.push(t.elapsed().as_secs_f64() * 1e3),
                    Err(_) => errors += 1,
                }
            }
            (lat, errors)
        }));
    }
    let (mut all, mut errors) = (Vec::new(), 0);
    for t in tasks {
        let (lat, e) = t.await?;
        all.extend(lat);
        errors += e;
    }
    println!(
        "{clients} concurrent clients, one-sample inference: p50 {:.3} ms, p99 {:.3} ms ({} calls, {errors} errors)",
        pct(&mut all, 0.5),
        pct(&mut all, 0.99),
        all.len()
    );
    client.delete_session(&session.id).await?;
    Ok(())
}

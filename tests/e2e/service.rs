//! End-to-end: the real `reward-critic-server` binary on a free loopback port,
//! driven over gRPC by the Rust client.

use std::io::{Read, Write};
use std::time::Duration;

use reward_critic::critic::{Batch as CoreBatch, CriticConfig, Rounds};
use reward_critic_client::{config, pb, request, Batch, Client, ConnectOptions, Error, SessionConfig};
use reward_critic_e2e::Server;
use reward_critic_synthetic::{mean_abs_error, share_within, KeyedGcmTask, Samples};

const OBS: usize = 5;
const ACT: usize = 2;

/// The core's Theorem 1 setting (60 keys, GCM omega 0.3) with this file's feature sizes.
struct Task;

impl Task {
    #[allow(clippy::new_ret_no_self)]
    fn new(n_r: u32, lo: f32, hi: f32, seed: u64) -> KeyedGcmTask {
        KeyedGcmTask::new(OBS, ACT, 60, n_r, 0.3, lo, hi, seed)
    }
}

fn batch(s: &Samples) -> Batch<'_> {
    Batch { obs: &s.obs, obs_dim: OBS, actions: &s.actions, act_dim: ACT, rewards: &s.observed, next_obs: None, trusted: None }
}

fn core_batch(s: &Samples) -> CoreBatch<'_> {
    CoreBatch { obs: &s.obs, actions: &s.actions, rewards: &s.observed, next_obs: None, trusted: None }
}

fn drc_config(seed: u64) -> SessionConfig {
    SessionConfig {
        n_bins: Some(10),
        reward_range: Some(pb::Range { lo: -2.0, hi: 3.0 }),
        hidden: vec![64, 64],
        lr: Some(3e-3),
        seed,
        ..config("drc", OBS as u32, ACT as u32)
    }
}

/// The same config in the core's terms, for in-process reference runs (the server's
/// own conversion: client and server share one set of wire types).
fn core_config(c: &SessionConfig) -> CriticConfig {
    reward_critic_server::convert::config_from_pb(c).expect("a valid config")
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn drc_recovers_through_unary_and_gdrc_matches_the_core_through_a_stream() {
    let dir = tmp();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;

    // DRC, unary: the Theorem 1 bar through the service.
    let session = client.create_session(drc_config(1)).await.unwrap();
    let mut task = Task::new(10, -2.0, 3.0, 11);
    let probe = task.round(500);
    let before = client.correct(&session.id, &batch(&probe), false).await.unwrap();
    assert!(!before.corrected && before.rewards == probe.observed, "pass-through before the first round");
    for round in 1..=12 {
        let s = task.round(3000);
        let out = client.correct(&session.id, &batch(&s), true).await.unwrap();
        assert!(out.trained && out.corrected && out.rounds == round && out.rewards.len() == 3000);
    }
    let eval = task.round(3000);
    let out = client.correct(&session.id, &batch(&eval), false).await.unwrap();
    let exact = share_within(&out.rewards, &eval.true_rewards, 1e-4);
    assert!(exact >= 0.99, "DRC through gRPC recovered {exact:.4} exactly");
    let stats = client.get_session(&session.id).await.unwrap().stats.unwrap();
    assert_eq!((stats.rounds, stats.samples_seen, stats.chosen_bins), (12, 36_000, Some(10)));

    // GDRC over one stream, answers in order, bit-identical to the core run in process.
    let gdrc = SessionConfig {
        hidden: vec![32, 32],
        candidates: vec![2, 4, 6, 8, 10, 12],
        bins: "candidates".into(),
        seed: 5,
        ..config("gdrc", OBS as u32, ACT as u32)
    };
    let session = client.create_session(gdrc.clone()).await.unwrap();
    let mut reference = Rounds::new(core_config(&gdrc)).unwrap();
    let mut stream = client.correct_stream().await.unwrap();
    let mut task = Task::new(10, -2.0, 3.0, 12);
    let rounds: Vec<Samples> = (0..6).map(|i| task.round(1000 + 100 * i)).collect();
    for s in &rounds {
        stream.send(request(&session.id, &batch(s), true)).await.unwrap(); // pipelined
    }
    let mut last = None;
    for s in &rounds {
        let got = stream.next().await.unwrap().expect("an answer per request");
        assert_eq!(got.rewards.len(), s.observed.len(), "answers come in request order");
        let want = reference.submit(&core_batch(s), true).unwrap();
        assert_eq!(bits(&got.rewards), bits(&want.correction.rewards));
        last = Some(got);
    }
    let eval = task.round(2000);
    let got = stream.correct(&session.id, &batch(&eval), false).await.unwrap();
    assert_eq!(bits(&got.rewards), bits(&reference.submit(&core_batch(&eval), false).unwrap().correction.rewards));
    let (gdrc_mae, raw_mae) =
        (mean_abs_error(&got.rewards, &eval.true_rewards), mean_abs_error(&eval.observed, &eval.true_rewards));
    assert!(gdrc_mae < raw_mae, "GDRC MAE {gdrc_mae:.3} vs observed {raw_mae:.3}");
    let stats = client.get_session(&session.id).await.unwrap().stats.unwrap();
    let expected_votes: f64 = (0..6).map(|i| 0.9f64.powi(i)).sum();
    assert!((stats.votes.iter().sum::<f64>() - expected_votes).abs() < 1e-9);
    assert_eq!(stats.chosen_bins, last.unwrap().chosen_bins);
    assert!(stats.reward_range.is_some());
}

/// A client built before the proto's enums (strings only) and one that sets only the
/// enums create the same session: the same config echoed, with both forms filled in,
/// and bit-identical corrections from the same seed.
#[tokio::test(flavor = "multi_thread")]
async fn closed_sets_as_strings_and_as_enums_make_the_same_session() {
    let dir = tmp();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let common =
        SessionConfig { hidden: vec![32], candidates: vec![2, 4, 6, 8, 10], seed: 7, ..config("", OBS as u32, ACT as u32) };
    let strings = SessionConfig {
        method: "gdrc".into(),
        bins: "candidates".into(),
        decoder: "posterior".into(),
        loss: "ordinal".into(),
        selector: "knee".into(),
        ..common.clone()
    };
    let enums = SessionConfig {
        method_enum: pb::Method::Gdrc as i32,
        bins_enum: pb::Bins::Candidates as i32,
        decoder_enum: pb::Decoder::Posterior as i32,
        loss_enum: pb::Loss::Ordinal as i32,
        selector_enum: pb::Selector::Knee as i32,
        ..common
    };
    let (old, new) = (client.create_session(strings).await.unwrap(), client.create_session(enums).await.unwrap());
    let (old_config, new_config) = (old.config.clone().unwrap(), new.config.clone().unwrap());
    assert_eq!(old_config, new_config);
    assert_eq!((old_config.method.as_str(), old_config.method_enum), ("gdrc", pb::Method::Gdrc as i32));
    assert_eq!((old_config.decoder.as_str(), old_config.decoder_enum), ("posterior", pb::Decoder::Posterior as i32));
    let mut task = Task::new(10, -2.0, 3.0, 13);
    for _ in 0..3 {
        let s = task.round(1000);
        let (a, b) =
            (client.correct(&old.id, &batch(&s), true).await.unwrap(), client.correct(&new.id, &batch(&s), true).await.unwrap());
        assert!(a.trained && b.trained);
        assert_eq!(bits(&a.rewards), bits(&b.rewards));
    }
    // Both forms set and at odds: refused, naming the string's field.
    let odd = SessionConfig { method_enum: pb::Method::Drc as i32, ..old_config };
    match client.create_session(odd).await {
        Err(Error::InvalidArgument(m)) => {
            assert_eq!(m.field.as_deref(), Some("method"), "{m:?}");
            assert!(m.contains("METHOD_DRC"), "{m:?}");
        }
        other => panic!("expected InvalidArgument, got {other:?}"),
    }
}

/// Per thread of process `pid`: its id, name, nice value and CPU time so far (clock
/// ticks), from /proc/PID/task/TID/stat; none when the process is gone.
fn task_stats(pid: u32) -> Vec<(u32, String, i64, u64)> {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else { return Vec::new() };
    tasks
        .filter_map(|t| {
            let stat = std::fs::read_to_string(t.ok()?.path().join("stat")).ok()?;
            // "tid (comm) state ...": the name may hold spaces, the fields after ')' do not.
            let (head, rest) = stat.rsplit_once(')')?;
            let (tid, name) = head.split_once('(')?;
            let f: Vec<&str> = rest.split_whitespace().collect();
            // After ')': state is field 3 of stat(5), so field k is f[k - 3].
            let cpu = f[14 - 3].parse::<u64>().ok()? + f[15 - 3].parse::<u64>().ok()?;
            Some((tid.trim().parse().ok()?, name.to_string(), f[19 - 3].parse().ok()?, cpu))
        })
        .collect()
}

/// [`task_stats`] without the ids: name, nice value and CPU ticks.
fn thread_stats(pid: u32) -> Vec<(String, i64, u64)> {
    task_stats(pid).into_iter().map(|(_, name, nice, cpu)| (name, nice, cpu)).collect()
}

/// `(thread id, nice)` of the server's round threads (`rc-round`) running now.
fn round_thread_nices(pid: u32) -> Vec<(u32, i64)> {
    task_stats(pid).into_iter().filter(|t| t.1 == "rc-round").map(|(tid, _, nice, _)| (tid, nice)).collect()
}

/// The server's training threads (`rc-train-N`).
fn training_threads(server: &Server) -> usize {
    thread_stats(server.pid()).iter().filter(|t| t.0.starts_with("rc-train-")).count()
}

#[tokio::test(flavor = "multi_thread")]
async fn train_threads_sizes_the_round_pool_and_a_lone_critic_trains_to_the_same_numbers_on_any() {
    let (one_dir, all_dir) = (tmp(), tmp());
    let one = Server::start(one_dir.path(), &["--train-threads", "1"]);
    let all = Server::start(all_dir.path(), &[]);
    // The default is rayon's: RAYON_NUM_THREADS (or the flag's variable) where this test
    // runs with one, else a thread per core.
    let from_env = ["REWARD_CRITIC_TRAIN_THREADS", "RAYON_NUM_THREADS"]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.parse::<usize>().ok().filter(|&n| n > 0));
    let default = from_env.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from));
    assert_eq!((training_threads(&one), training_threads(&all)), (1, default));

    // Rounds of 3000: a lone critic trains on two halves of 1500 rows, on one thread
    // or two; the in-process reference runs on this test's pool.
    let drc = drc_config(4);
    let mut reference = Rounds::new(core_config(&drc)).unwrap();
    let (mut on_one, mut on_all) = (one.client().await, all.client().await);
    let (a, b) = (on_one.create_session(drc.clone()).await.unwrap(), on_all.create_session(drc).await.unwrap());
    let mut task = Task::new(10, -2.0, 3.0, 21);
    for _ in 0..3 {
        let s = task.round(3000);
        let want = bits(&reference.submit(&core_batch(&s), true).unwrap().correction.rewards);
        assert_eq!(bits(&on_one.correct(&a.id, &batch(&s), true).await.unwrap().rewards), want, "one training thread");
        assert_eq!(bits(&on_all.correct(&b.id, &batch(&s), true).await.unwrap().rewards), want, "one per core");
        // The loss after training is continuous: any change in the sums shows in its bits.
        let want = reference.critic().stats().cross_entropy;
        for (client, id, threads) in [(&mut on_one, &a.id, "one"), (&mut on_all, &b.id, "all")] {
            let got = client.get_session(id).await.unwrap().stats.unwrap().cross_entropy;
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "{threads}"
            );
        }
    }

    let mut refused = std::process::Command::new(reward_critic_e2e::server_bin())
        .args(["--train-threads", "0", "--listen", "127.0.0.1:0", "--data-dir"])
        .arg(one_dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(status) = refused.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > Duration::from_secs(10) {
            let _ = refused.kill();
            panic!("--train-threads 0 started a server");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stderr = String::new();
    refused.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    assert!(!status.success() && stderr.contains("--train-threads"), "{status}: {stderr}");
}

#[tokio::test(flavor = "multi_thread")]
async fn train_nice_lowers_the_training_threads_alone_and_rounds_compute_on_them() {
    let dir = tmp();
    let server = Server::start(dir.path(), &["--train-nice", "10", "--train-threads", "2"]);
    let before = thread_stats(server.pid());
    let training = |name: &str| name.starts_with("rc-train-");
    // Relative to the server's own nice value (this test may itself run niced).
    let own = before.iter().find(|t| !training(&t.0)).expect("the server's threads").1;
    let lowered = (own + 10).min(19);
    assert_eq!(before.iter().filter(|t| training(&t.0)).map(|t| t.1).collect::<Vec<_>>(), vec![lowered; 2], "{before:?}");
    assert!(before.iter().filter(|t| !training(&t.0)).all(|t| t.1 == own), "only the training threads: {before:?}");

    // A default GDRC session's rounds: the lattice search and the self-check run on the
    // round's own thread (which has ended when the call answers), the training's matmuls
    // on the pool; none of it on the runtime's threads, which only wait.
    let mut client = server.client().await;
    let session = client.create_session(config("gdrc", OBS as u32, ACT as u32)).await.unwrap();
    let mut task = Task::new(10, -2.0, 3.0, 5);
    // Each round runs on a thread of its own (`rc-round`), lowered as the pool's are:
    // watch for it while the rounds train.
    let watching = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let pid = server.pid();
    // A round thread lowers itself as it starts, so a sample may catch one just before:
    // what counts is the value each thread (by its id) was last seen with.
    let watcher = {
        let watching = watching.clone();
        std::thread::spawn(move || {
            let mut last_seen = std::collections::BTreeMap::new();
            while watching.load(std::sync::atomic::Ordering::Relaxed) {
                last_seen.extend(round_thread_nices(pid));
                std::thread::sleep(Duration::from_millis(5));
            }
            last_seen
        })
    };
    for _ in 0..3 {
        client.correct(&session.id, &batch(&task.round(4000)), true).await.unwrap();
    }
    watching.store(false, std::sync::atomic::Ordering::Relaxed);
    let round_threads = watcher.join().unwrap();
    assert!(
        !round_threads.is_empty() && round_threads.values().all(|&n| n == lowered),
        "rc-round threads, each one's nice value when last seen: {round_threads:?}"
    );
    let after = thread_stats(server.pid());
    let spent = |threads: &[(String, i64, u64)], pool: bool| -> u64 {
        threads.iter().filter(|t| training(&t.0) == pool).map(|t| t.2).sum()
    };
    let on_pool = spent(&after, true) - spent(&before, true);
    // Threads that ended meanwhile (the rounds' own, idle blocking threads) drop out of
    // both sums.
    let elsewhere = spent(&after, false).saturating_sub(spent(&before, false));
    assert!(on_pool > 0 && elsewhere * 10 < on_pool, "CPU ticks on the pool {on_pool}, elsewhere {elsewhere}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_session_survives_sigkill_and_sigterm_keeps_pending_samples() {
    let dir = tmp();
    let mut server = Server::start(dir.path(), &["--shutdown-timeout", "2"]);
    let mut client = server.client().await;
    let session = client.create_session(drc_config(2)).await.unwrap();
    let streaming = client
        .create_session(SessionConfig { round_size: Some(100), hidden: vec![16], ..config("gdrc", OBS as u32, ACT as u32) })
        .await
        .unwrap();
    let mut task = Task::new(10, -2.0, 3.0, 3);
    for _ in 0..2 {
        client.correct(&session.id, &batch(&task.round(1000)), true).await.unwrap();
        // acknowledged rounds
    }
    let probe = task.round(700);
    let before = client.correct(&session.id, &batch(&probe), false).await.unwrap();

    server.kill(); // SIGKILL right after the acknowledged round
    server.restart();
    let mut client = server.client().await;
    let back = client.get_session(&session.id).await.unwrap();
    assert_eq!(back.id, session.id);
    assert_eq!(back.stats.unwrap().rounds, 2);
    let after = client.correct(&session.id, &batch(&probe), false).await.unwrap();
    assert_eq!(bits(&after.rewards), bits(&before.rewards), "same input, same correction after a restart");

    // Streaming samples short of a round are stored by a graceful shutdown.
    let out = client.correct(&streaming.id, &batch(&task.round(60)), true).await.unwrap();
    assert!(!out.trained);
    let status = server.terminate(Duration::from_secs(20));
    assert!(status.success(), "{status:?}");
    server.restart();
    let mut client = server.client().await;
    let stats = client.get_session(&streaming.id).await.unwrap().stats.unwrap();
    assert_eq!((stats.pending_samples, stats.rounds), (60, 0));
    let out = client.correct(&streaming.id, &batch(&task.round(40)), true).await.unwrap();
    assert!(out.trained, "60 stored + 40 new samples complete the round of 100");
    assert_eq!(client.list_sessions().await.unwrap().len(), 2);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_corrupt_session_file_is_skipped_and_the_others_load() {
    let dir = tmp();
    let mut server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let a = client.create_session(drc_config(1)).await.unwrap();
    let b = client.create_session(drc_config(2)).await.unwrap();
    server.kill();
    let path = dir.path().join("sessions").join(format!("{}.rcs", a.id));
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap(); // truncated
    server.restart();
    let mut client = server.client().await;
    assert!(matches!(client.get_session(&a.id).await, Err(Error::NotFound(_))));
    assert_eq!(client.get_session(&b.id).await.unwrap().id, b.id);
    assert!(path.exists(), "a bad file is left for inspection, not deleted");
}

/// Sends a raw request; the error's kind and message.
async fn expect_err(client: &mut Client, req: pb::CorrectRequest, case: &str) -> Error {
    client.clone().correct_raw(req).await.err().unwrap_or_else(|| panic!("{case}: bad request accepted"))
}

trait Raw {
    async fn correct_raw(&mut self, req: pb::CorrectRequest) -> Result<(), Error>;
}

impl Raw for Client {
    async fn correct_raw(&mut self, req: pb::CorrectRequest) -> Result<(), Error> {
        let mut stream = self.correct_stream().await?;
        stream.send(req).await?;
        stream.next().await.map(|_| ())
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_input_gets_the_right_code_and_changes_nothing() {
    let dir = tmp();
    let server =
        Server::start(dir.path(), &["--max-batch-samples", "2000", "--max-sessions", "3", "--max-message-bytes", "100000"]);
    let mut client = server.client().await;
    let session = client.create_session(drc_config(1)).await.unwrap();
    let mut task = Task::new(10, -2.0, 3.0, 4);
    client.correct(&session.id, &batch(&task.round(500)), true).await.unwrap();
    let stats_before = client.get_session(&session.id).await.unwrap().stats;

    let good = task.round(10);
    let ok = request(&session.id, &batch(&good), true);
    let with = |f: &dyn Fn(&mut pb::CorrectRequest)| {
        let mut r = ok.clone();
        f(&mut r);
        r
    };
    let mut nan = good.observed.clone();
    nan[3] = f32::NAN;
    let big = task.round(2001);
    let huge = task.round(4000); // 4000 x 8 float32 = 128 kB: over the 100 kB message limit
    let cases: Vec<(pb::CorrectRequest, &str, &str)> = vec![
        (with(&|r| r.obs.as_mut().unwrap().shape = vec![10, 4]), "InvalidArgument", "obs: shape [10, 4]"),
        (
            with(&|r| r.rewards = Some(request(&session.id, &Batch { rewards: &nan, ..batch(&good) }, true).rewards.unwrap())),
            "InvalidArgument",
            "rewards: NaN at sample 3",
        ),
        (with(&|r| r.rewards = Some(pb::Tensor { shape: vec![0], data: vec![] })), "InvalidArgument", "empty batch"),
        (with(&|r| r.terminated = vec![true; 3]), "InvalidArgument", "terminated: 3 flags for 10 samples"),
        (with(&|r| r.session_id = "no-such-session".into()), "NotFound", "no-such-session"),
        (request(&session.id, &batch(&big), true), "ResourceExhausted", "above the server's max batch samples (2000)"),
        (request(&session.id, &batch(&huge), true), "OutOfRange", ""),
    ];
    for (req, kind, text) in cases {
        let e = expect_err(&mut client, req, text).await;
        let msg = e.to_string();
        assert!(format!("{e:?}").starts_with(kind), "{kind}: got {e:?}");
        assert!(msg.contains(text), "{kind}: {msg:?} should contain {text:?}");
    }
    // Unary path gives the same codes.
    let mut nan_batch = batch(&good);
    nan_batch.rewards = &nan;
    assert!(
        matches!(client.correct(&session.id, &nan_batch, true).await, Err(Error::InvalidArgument(m)) if m.contains("rewards") && m.field.as_deref().is_some_and(|f| f.starts_with("rewards")))
    );

    let bad_configs: Vec<(SessionConfig, &str)> = vec![
        (config("magic", 3, 1), "method"),
        (SessionConfig { n_bins: Some(1), ..drc_config(0) }, "n_bins"),
        (SessionConfig { reward_range: Some(pb::Range { lo: 1.0, hi: 1.0 }), ..drc_config(0) }, "reward_range"),
        (
            SessionConfig {
                n_bins: Some(2),
                reward_range: Some(pb::Range { lo: 0.0, hi: 1.0 }),
                confusion_matrix: vec![0.9, 0.2, 0.1, 0.9],
                ..config("sr_w", 3, 1)
            },
            "confusion_matrix[0]",
        ),
        (
            SessionConfig {
                n_bins: Some(2),
                reward_range: Some(pb::Range { lo: 0.0, hi: 1.0 }),
                confusion_matrix: vec![0.5; 4],
                ..config("sr_w", 3, 1)
            },
            "singular",
        ),
        (SessionConfig { candidates: vec![4, 2], ..config("gdrc", 3, 1) }, "candidates"),
        (SessionConfig { round_size: Some(5000), ..config("gdrc", 3, 1) }, "round_size"),
    ];
    for (c, text) in bad_configs {
        match client.create_session(c).await {
            Err(Error::InvalidArgument(m)) => {
                assert!(m.contains(text), "{m:?} should name {text:?}");
                // The field also comes as a google.rpc.BadRequest detail: the message's own prefix.
                let field = m.field.clone().unwrap_or_else(|| panic!("{text}: no BadRequest field in {m:?}"));
                assert!(m.message.starts_with(&format!("{field}: ")), "{field:?} vs {m:?}");
            }
            other => panic!("{text}: expected InvalidArgument, got {other:?}"),
        }
    }
    client.create_session(drc_config(2)).await.unwrap();
    client.create_session(drc_config(3)).await.unwrap();
    assert!(
        matches!(client.create_session(drc_config(4)).await, Err(Error::ResourceExhausted(m)) if m.contains("session limit"))
    );

    assert!(server.is_serving(), "the server is still up");
    assert_eq!(client.get_session(&session.id).await.unwrap().stats, stats_before, "rejected calls changed the session");
    assert_eq!(client.list_sessions().await.unwrap().len(), 3);
}

#[tokio::test(flavor = "multi_thread")]
async fn tokens_guard_calls_and_sessions_but_not_health() {
    let dir = tmp();
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, "# tenants\ntoken-alpha\n\ntoken-beta\n").unwrap();
    let server = Server::start(&dir.path().join("data"), &["--auth-token-file", tokens.to_str().unwrap()]);
    assert!(server.is_serving(), "health needs no token");

    let mut anonymous = server.client().await;
    assert!(matches!(anonymous.list_sessions().await, Err(Error::Unauthenticated(_))));
    let opts = |t: &str| ConnectOptions { token: Some(t.into()), ..Default::default() };
    let mut wrong = server.client_with(opts("token-gamma")).await;
    assert!(matches!(wrong.list_sessions().await, Err(Error::Unauthenticated(m)) if m.contains("unknown token")));

    let mut alpha = server.client_with(opts("token-alpha")).await;
    let mut beta = server.client_with(opts("token-beta")).await;
    let session = alpha.create_session(drc_config(1)).await.unwrap();
    assert!(matches!(beta.get_session(&session.id).await, Err(Error::PermissionDenied(_))));
    assert!(matches!(beta.delete_session(&session.id).await, Err(Error::PermissionDenied(_))));
    let s = Task::new(10, -2.0, 3.0, 1).round(10);
    assert!(matches!(beta.correct(&session.id, &batch(&s), true).await, Err(Error::PermissionDenied(_))));
    assert!(beta.list_sessions().await.unwrap().is_empty());
    assert_eq!(alpha.list_sessions().await.unwrap().len(), 1);
    alpha.delete_session(&session.id).await.unwrap();
    assert!(matches!(alpha.get_session(&session.id).await, Err(Error::NotFound(_))));
}

#[tokio::test(flavor = "multi_thread")]
async fn the_client_reports_the_rewards_a_margin_held() {
    let dir = tmp();
    let server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    // A margin no critic can beat: every reward the mode would move is held as observed.
    let cautious = client.create_session(SessionConfig { margin: 1000.0, ..drc_config(1) }).await.unwrap();
    let eager = client.create_session(drc_config(1)).await.unwrap();
    let data = Task::new(10, -2.0, 3.0, 1).round(2000);
    for s in [&cautious, &eager] {
        client.correct(&s.id, &batch(&data), true).await.unwrap();
    }
    let held = client.correct(&cautious.id, &batch(&data), false).await.unwrap();
    let moved = client.correct(&eager.id, &batch(&data), false).await.unwrap();
    let changed = moved.rewards.iter().zip(&data.observed).filter(|(a, b)| a != b).count() as u64;
    assert!(changed > 0, "the mode moved nothing: the test shows nothing");
    assert_eq!(held.held, changed, "held should count exactly what the mode would have moved");
    assert_eq!(held.rewards, data.observed, "held rewards stay as observed");
    assert_eq!(moved.held, 0);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_deadline_that_passes_mid_round_answers_deadline_exceeded_and_applies_nothing() {
    let dir = tmp();
    let server = Server::start(dir.path(), &[]);
    let mut setup = server.client().await;
    let slow = SessionConfig { hidden: vec![512, 512], train_steps: Some(200), ..drc_config(1) };
    let session = setup.create_session(slow).await.unwrap();
    // tonic's client only sends the deadline (grpc-timeout); the answer is the server's.
    let mut hurried =
        server.client_with(ConnectOptions { timeout: Some(Duration::from_millis(300)), ..Default::default() }).await;
    let data = Task::new(10, -2.0, 3.0, 1).round(20_000);
    let answer = hurried.correct(&session.id, &batch(&data), true).await;
    assert!(matches!(answer, Err(Error::DeadlineExceeded(_))), "expected DEADLINE_EXCEEDED, got {answer:?}");
    let stats = setup.get_session(&session.id).await.unwrap().stats.unwrap();
    assert_eq!(stats.rounds, 0, "the round of a call past its deadline was applied");
}

/// A client certificate (URI SAN `uri`) signed by `issuer`, as PEM (cert, key).
fn client_certificate(uri: &str, issuer: &rcgen::Issuer<'_, rcgen::KeyPair>) -> (Vec<u8>, Vec<u8>) {
    let key = rcgen::KeyPair::generate().unwrap();
    let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    params.subject_alt_names = vec![rcgen::SanType::URI(uri.try_into().unwrap())];
    params.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ClientAuth];
    let cert = params.signed_by(&key, issuer).unwrap();
    (cert.pem().into_bytes(), key.serialize_pem().into_bytes())
}

fn certificate_authority(name: &str) -> (String, rcgen::Issuer<'static, rcgen::KeyPair>) {
    let key = rcgen::KeyPair::generate().unwrap();
    let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    params.distinguished_name.push(rcgen::DnType::CommonName, name);
    let pem = params.self_signed(&key).unwrap().pem();
    (pem, rcgen::Issuer::new(params, key))
}

#[tokio::test(flavor = "multi_thread")]
async fn client_certificates_name_the_tenant_beside_tokens() {
    let dir = tmp();
    let server_cert = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let (cert_path, key_path, ca_path) = (dir.path().join("cert.pem"), dir.path().join("key.pem"), dir.path().join("ca.pem"));
    std::fs::write(&cert_path, server_cert.cert.pem()).unwrap();
    std::fs::write(&key_path, server_cert.signing_key.serialize_pem()).unwrap();
    let (ca_pem, ca) = certificate_authority("reward-critic test client CA");
    std::fs::write(&ca_path, ca_pem).unwrap();
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, "token-alpha\n").unwrap();
    let server = Server::start(
        &dir.path().join("data"),
        &[
            "--tls-cert",
            cert_path.to_str().unwrap(),
            "--tls-key",
            key_path.to_str().unwrap(),
            "--tls-client-ca",
            ca_path.to_str().unwrap(),
            "--auth-token-file",
            tokens.to_str().unwrap(),
        ],
    );
    assert!(server.is_serving(), "health needs no client certificate");
    let url = format!("https://{}", server.addr);
    let connect = |identity: Option<(Vec<u8>, Vec<u8>)>, token: Option<&str>| {
        let opts = ConnectOptions {
            tls_ca_pem: Some(server_cert.cert.pem().into_bytes()),
            tls_domain: Some("localhost".into()),
            tls_client_identity: identity,
            token: token.map(str::to_string),
            ..Default::default()
        };
        let url = url.clone();
        async move { Client::connect(&url, opts).await }
    };
    let mut nobody = connect(None, None).await.unwrap();
    assert!(
        matches!(nobody.list_sessions().await, Err(Error::Unauthenticated(m)) if m.contains("no client certificate")),
        "neither a token nor a certificate"
    );
    let mut job_a = connect(Some(client_certificate("spiffe://jobs/a", &ca)), None).await.unwrap();
    let mut job_a_again = connect(Some(client_certificate("spiffe://jobs/a", &ca)), None).await.unwrap();
    let mut job_b = connect(Some(client_certificate("spiffe://jobs/b", &ca)), None).await.unwrap();
    let mut alpha = connect(None, Some("token-alpha")).await.unwrap();
    let session = job_a.create_session(drc_config(1)).await.unwrap();
    // The tenant is the certificate's identity, not the certificate: a new one for the same job sees it.
    assert_eq!(job_a_again.list_sessions().await.unwrap().len(), 1);
    assert!(matches!(job_b.get_session(&session.id).await, Err(Error::PermissionDenied(_))));
    assert!(job_b.list_sessions().await.unwrap().is_empty());
    assert!(matches!(alpha.get_session(&session.id).await, Err(Error::PermissionDenied(_))), "a token is another tenant");
    // A token wins over the certificate the connection carries.
    let mut alpha_with_cert = connect(Some(client_certificate("spiffe://jobs/a", &ca)), Some("token-alpha")).await.unwrap();
    assert!(alpha_with_cert.list_sessions().await.unwrap().is_empty());
    // A certificate from another CA does not get through the handshake.
    let (_, stranger_ca) = certificate_authority("someone else");
    let stranger = match connect(Some(client_certificate("spiffe://jobs/a", &stranger_ca)), None).await {
        Ok(mut c) => c.list_sessions().await.map(|_| ()),
        Err(e) => Err(e),
    };
    assert!(stranger.is_err(), "a certificate outside the client CA was accepted");
}

#[tokio::test(flavor = "multi_thread")]
async fn many_sessions_from_several_clients_at_once_all_answer_right() {
    let dir = tmp();
    let server = Server::start(dir.path(), &[]);
    let mut tasks = Vec::new();
    for c in 0..3u64 {
        let mut client = server.client().await;
        tasks.push(tokio::spawn(async move {
            let mut checked = 0;
            for s in 0..2u64 {
                let seed = 10 * c + s;
                let cfg = SessionConfig { hidden: vec![16, 16], train_steps: Some(10), ..drc_config(seed) };
                let session = client.create_session(cfg.clone()).await.unwrap();
                let mut reference = Rounds::new(core_config(&cfg)).unwrap();
                let mut task = Task::new(10, -2.0, 3.0, seed);
                for _ in 0..4 {
                    let data = task.round(400);
                    let got = client.correct(&session.id, &batch(&data), true).await.unwrap();
                    let want = reference.submit(&core_batch(&data), true).unwrap();
                    assert_eq!(bits(&got.rewards), bits(&want.correction.rewards), "session {} diverged", session.id);
                    checked += 1;
                }
            }
            checked
        }));
    }
    let mut total = 0;
    for t in tasks {
        total += t.await.unwrap();
    }
    assert_eq!(total, 3 * 2 * 4);
    assert_eq!(server.client().await.list_sessions().await.unwrap().len(), 6);
}

#[tokio::test(flavor = "multi_thread")]
async fn tls_metrics_and_drain_on_shutdown() {
    let dir = tmp();
    let cert = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let (cert_path, key_path) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert_path, cert.cert.pem()).unwrap();
    std::fs::write(&key_path, cert.signing_key.serialize_pem()).unwrap();
    let metrics_port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let metrics_addr = format!("127.0.0.1:{metrics_port}");
    let mut server = Server::start(
        &dir.path().join("data"),
        &[
            "--tls-cert",
            cert_path.to_str().unwrap(),
            "--tls-key",
            key_path.to_str().unwrap(),
            "--metrics-listen",
            &metrics_addr,
            "--shutdown-timeout",
            "1",
            "--max-connection-idle",
            "1",
            "--max-sessions",
            "1",
        ],
    );
    assert!(
        Client::connect(&server.url(), ConnectOptions::default()).await.unwrap().list_sessions().await.is_err(),
        "plaintext refused"
    );
    let opts = ConnectOptions {
        tls_ca_pem: Some(cert.cert.pem().into_bytes()),
        tls_domain: Some("localhost".into()),
        ..Default::default()
    };
    let mut client = Client::connect(&format!("https://{}", server.addr), opts).await.unwrap();
    let session = client.create_session(drc_config(1)).await.unwrap();
    let data = Task::new(10, -2.0, 3.0, 1).round(200);
    client.correct(&session.id, &batch(&data), true).await.unwrap();
    client.correct(&session.id, &batch(&data), false).await.unwrap();
    let _ = client.get_session("missing").await;
    assert!(matches!(client.create_session(drc_config(2)).await, Err(Error::ResourceExhausted(_))), "one session at most");

    let text = http_get(&metrics_addr, "/metrics");
    for needle in [
        r#"reward_critic_requests_total{method="Correct",code="Ok"} 2"#,
        r#"reward_critic_requests_total{method="GetSession",code="NotFound"} 1"#,
        "reward_critic_samples_corrected_total 400",
        "reward_critic_training_rounds_total 1",
        "reward_critic_training_round_seconds_bucket",
        "reward_critic_sessions 1",
        // A refusal names the limit's flag.
        r#"reward_critic_limit_refusals_total{limit="--max-sessions"} 1"#,
    ] {
        assert!(text.contains(needle), "metrics lack {needle:?}:\n{text}");
    }

    // A stream left open must not hold shutdown beyond its deadline (1 s).
    let mut stream = client.correct_stream().await.unwrap();
    stream.correct(&session.id, &batch(&data), false).await.unwrap();
    // Over TLS too, an open stream keeps its connection past --max-connection-idle.
    tokio::time::sleep(Duration::from_millis(2500)).await;
    stream.correct(&session.id, &batch(&data), false).await.expect("a quiet stream is not idle");
    let started = std::time::Instant::now();
    let status = server.terminate(Duration::from_secs(15));
    assert!(status.success(), "{status:?}");
    assert!(started.elapsed() < Duration::from_secs(8), "shutdown took {:?}", started.elapsed());
    drop(stream);
}

fn http_get(addr: &str, path: &str) -> String {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

#[tokio::test(flavor = "multi_thread")]
async fn history_pages_through_the_rust_client_and_survives_a_restart() {
    let dir = tmp();
    let mut server = Server::start(dir.path(), &[]);
    let mut client = server.client().await;
    let session = client.create_session(drc_config(4)).await.unwrap();
    let mut task = Task::new(10, -2.0, 3.0, 5);
    for _ in 0..3 {
        client.correct(&session.id, &batch(&task.round(400)), true).await.unwrap();
    }
    client.correct(&session.id, &batch(&task.round(50)), false).await.unwrap(); // inference: no record
    let history = client.history(&session.id).await.unwrap();
    assert_eq!(history.iter().map(|r| r.round).collect::<Vec<_>>(), vec![1, 2, 3]);
    assert!(history.iter().all(|r| r.samples == 400 && r.seconds > 0.0 && r.changed > 0.0 && r.chosen_bins == Some(10)));
    assert_eq!(history[2].samples_seen, 1200);

    // One record per page: the cursor walks the same records.
    let mut paged = Vec::new();
    let mut after_round = 0;
    loop {
        let page = client.history_page(&session.id, after_round, 1).await.unwrap();
        paged.extend(page.records);
        if !page.more {
            break;
        }
        after_round = page.next_after_round;
    }
    assert_eq!(paged, history);

    let status = server.terminate(Duration::from_secs(20));
    assert!(status.success(), "{status:?}");
    server.restart();
    let mut client = server.client().await;
    assert_eq!(client.history(&session.id).await.unwrap(), history, "stored with the session");
    let missing = client.history("no-such-session").await.unwrap_err();
    assert!(matches!(missing, Error::NotFound(_)), "{missing:?}");
}

//! Mutation fuzzing (seeded, stable Rust) of what the server decodes from the
//! outside: session files, the sample log, request configs and tensors. None
//! may panic; a session file is either refused or decodes to exactly what was
//! written, and a damaged log yields only a prefix of its records.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{Batch, CriticConfig, Discretization, MethodConfig, Rounds, Samples};
use reward_critic_server::convert::{config_from_pb, tensor};
use reward_critic_server::pb;
use reward_critic_server::registry::Limits;
use reward_critic_server::store::{Loaded, SessionMeta, Store};

fn streaming_session() -> (SessionMeta, Rounds) {
    let mut c = CriticConfig::new(MethodConfig::drc(Discretization::new(0.0, 2.0, 4)), 3, 1);
    c.hidden = Some(vec![8]);
    c.train_steps = Some(2);
    c.round_size = Some(50);
    let mut rounds = Rounds::new(c).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut rows = |n: usize| -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        (
            (0..3 * n).map(|_| rng.random()).collect(),
            (0..n).map(|_| rng.random()).collect(),
            (0..n).map(|_| 2.0 * rng.random::<f32>()).collect(),
        )
    };
    for n in [60, 20] {
        let (obs, actions, rewards) = rows(n);
        rounds.submit(&Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: None }, true).unwrap();
    }
    (SessionMeta { id: "s".into(), owner: String::new(), created_unix: 1, ttl_seconds: None }, rounds)
}

/// What a decoded file means (the file's bytes also depend on metadata order).
fn meaning(meta: &SessionMeta, rounds: &Rounds) -> (SessionMeta, Vec<u8>, Samples, usize, u64) {
    let (critic, buffer, pending) = rounds.parts();
    (meta.clone(), critic.to_bytes(), buffer.clone(), pending, rounds.received())
}

fn meaning_of(l: &Loaded) -> (SessionMeta, Vec<u8>, Samples, usize, u64) {
    meaning(&l.meta, &l.rounds)
}

fn mutate(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut out = bytes.to_vec();
    match rng.random_range(0..4) {
        0 => {
            for _ in 0..rng.random_range(1..8) {
                let i = rng.random_range(0..out.len());
                out[i] ^= 1 << rng.random_range(0..8);
            }
        }
        1 => out.truncate(rng.random_range(0..out.len())),
        2 => {
            let i = rng.random_range(0..out.len());
            let junk: Vec<u8> = (0..rng.random_range(1..64)).map(|_| rng.random()).collect();
            out.splice(i..i, junk);
        }
        _ => {
            let i = rng.random_range(0..out.len());
            out[i] = rng.random();
        }
    }
    out
}

#[test]
fn session_files_are_refused_or_decode_to_what_was_written() {
    let (meta, rounds) = streaming_session();
    let original = Store::encode(&meta, &rounds);
    let want = meaning(&meta, &rounds);
    assert_eq!(meaning_of(&Store::decode(&original).unwrap()), want);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut refused = 0;
    for _ in 0..3000 {
        let damaged = mutate(&mut rng, &original);
        match Store::decode(&damaged) {
            Err(_) => refused += 1,
            Ok(l) => assert!(meaning_of(&l) == want, "a damaged file decoded to something else"),
        }
    }
    assert!(refused > 2500, "only {refused} of 3000 damaged files were refused");
}

#[test]
fn a_damaged_sample_log_yields_a_prefix_of_its_records() {
    let dir = std::env::temp_dir().join(format!("rc-fuzz-{}", std::process::id()));
    let store = Store::open(&dir).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for seq in 0..6u64 {
        let n = rng.random_range(1..5);
        let obs: Vec<f32> = (0..3 * n).map(|_| rng.random()).collect();
        let (actions, rewards): (Vec<f32>, Vec<f32>) =
            ((0..n).map(|_| rng.random()).collect(), (0..n).map(|_| rng.random()).collect());
        // Every other record has trusted rows (the record kind with a fifth section).
        let flags: Vec<bool> = (0..n).map(|i| i == 0).collect();
        let trusted = (seq % 2 == 1).then_some(&flags[..]);
        store
            .append_log("s", seq * 10, &Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted })
            .unwrap();
    }
    let written = store.read_log("s");
    assert_eq!(written.iter().map(|r| r.0).collect::<Vec<_>>(), vec![0, 10, 20, 30, 40, 50]);
    for (seq, samples) in &written {
        let want: Vec<bool> = if seq % 20 == 10 { (0..samples.len()).map(|i| i == 0).collect() } else { Vec::new() };
        assert_eq!(samples.trusted, want, "record {seq} keeps its trusted flags");
    }
    let log = dir.join("sessions").join("s.wal");
    let bytes = std::fs::read(&log).unwrap();
    for _ in 0..2000 {
        std::fs::write(&log, mutate(&mut rng, &bytes)).unwrap();
        let got = store.read_log("s");
        assert!(got.len() <= written.len());
        for (a, b) in got.iter().zip(&written) {
            assert!(a.0 == b.0 && a.1 == b.1, "a damaged log yielded a record that was never written");
        }
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn random_configs_and_tensors_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let limits = Limits::default();
    let methods = ["none", "re", "sr_w", "sr", "drc", "gdrc", "bogus", ""];
    for _ in 0..3000 {
        let pick = |rng: &mut ChaCha8Rng, big: u32| if rng.random_bool(0.1) { u32::MAX } else { rng.random_range(0..big) };
        let c = pb::SessionConfig {
            method: methods[rng.random_range(0..methods.len())].into(),
            obs_dim: pick(&mut rng, 8),
            act_dim: pick(&mut rng, 4),
            n_bins: rng.random_bool(0.5).then(|| pick(&mut rng, 20)),
            reward_range: rng
                .random_bool(0.5)
                .then(|| pb::Range { lo: rng.random_range(-5.0..5.0), hi: rng.random_range(-5.0..5.0) }),
            candidates: (0..rng.random_range(0..4)).map(|_| pick(&mut rng, 20)).collect(),
            confusion_matrix: (0..rng.random_range(0..10)).map(|_| rng.random()).collect(),
            hidden: (0..rng.random_range(0..3)).map(|_| pick(&mut rng, 64)).collect(),
            train_steps: rng.random_bool(0.5).then(|| pick(&mut rng, 8)),
            round_size: rng.random_bool(0.3).then(|| rng.random_range(0..100)),
            replay: rng.random_bool(0.3).then(|| rng.random_range(0..100)),
            bins: ["", "lattice", "candidates", "x"][rng.random_range(0..4)].into(),
            ..Default::default()
        };
        if let Ok(config) = config_from_pb(&c) {
            // As the registry does: the cost check comes before anything is allocated.
            if config.param_count() <= limits.max_session_params && config.feature_dim() <= limits.max_feature_dim {
                let _ = Rounds::new(config);
            }
        }
        let shape: Vec<u64> = (0..rng.random_range(0..3))
            .map(|_| if rng.random_bool(0.2) { 1 << rng.random_range(30..63) } else { rng.random_range(0..6) })
            .collect();
        let t = pb::Tensor { shape, data: (0..rng.random_range(0..40)).map(|_| rng.random()).collect() };
        let rows = rng.random_range(0..6);
        let _ = tensor("obs", Some(&t), rows, rng.random_bool(0.5).then(|| rng.random_range(0..4)));
        let _ = reward_critic_server::convert::batch_rows(Some(&t));
    }
}

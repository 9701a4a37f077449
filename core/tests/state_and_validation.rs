//! Save/load round trips, determinism, and every validation error of the core.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{
    Batch, Bins, BinsKind, Critic, CriticConfig, DecodingKind, Feature, FlatConfig, InvalidArgument, MatrixDecoder, Method,
    MethodConfig, Regime, StateError,
};
use reward_critic_synthetic::{draw, Gcm, KeyedGcmTask, Samples, SmoothReward};

fn samples(rows: usize, seed: u64) -> Samples {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let reward = SmoothReward::new(4, 0.0, 2.0, &mut ChaCha8Rng::seed_from_u64(0));
    let gcm = Gcm::new(4, 0.3, 0.0, 2.0, &mut ChaCha8Rng::seed_from_u64(0));
    draw(rows, 3, 1, None, &reward, &move |r, rng| gcm.perturb(r, rng), &mut rng)
}

fn batch(s: &Samples) -> Batch<'_> {
    Batch { obs: &s.obs, actions: &s.actions, rewards: &s.observed, next_obs: None, trusted: None }
}

/// A small config of `method`, in the flat form every test here varies a field of.
fn config(method: Method) -> FlatConfig {
    let mut c = FlatConfig::new(method, 3, 1);
    c.hidden = Some(vec![32, 16]);
    c.train_steps = Some(5);
    c.candidates = vec![2, 4, 6];
    if matches!(method, Method::Drc | Method::SrW | Method::Sr) {
        c.n_bins = Some(4);
        c.reward_range = Some((0.0, 2.0));
    }
    if method == Method::SrW {
        c.confusion_matrix = Some(Gcm::new(4, 0.3, 0.0, 2.0, &mut ChaCha8Rng::seed_from_u64(0)).matrix);
    }
    c
}

/// The critic of a flat config: checked as the server checks a wire config.
fn critic(c: FlatConfig) -> Result<Critic, InvalidArgument> {
    Critic::new(c.try_into()?)
}

const ALL: [Method; 6] = [Method::None, Method::Re, Method::SrW, Method::Sr, Method::Drc, Method::Gdrc];

/// Every method's config, and DRC with a known confusion matrix (both decoders).
fn every_config() -> Vec<FlatConfig> {
    let mut drc_w = config(Method::Drc);
    // At omega 0.9 rows peak off the diagonal, so likelihood and mode decoding differ.
    drc_w.confusion_matrix = Some(Gcm::new(4, 0.9, 0.0, 2.0, &mut ChaCha8Rng::seed_from_u64(0)).matrix);
    let mut candidates = config(Method::Gdrc);
    candidates.bins = BinsKind::Candidates;
    let mut margin = config(Method::Drc);
    margin.margin = 0.3;
    let mut drc_w_mixture = drc_w.clone();
    drc_w_mixture.decoder = MatrixDecoder::Mixture;
    // The posterior decoder reads the self-check, which the state must carry.
    let mut posterior = config(Method::Drc);
    posterior.decoding = DecodingKind::Posterior;
    let mut gdrc_posterior = config(Method::Gdrc);
    gdrc_posterior.decoding = DecodingKind::Posterior;
    ALL.into_iter().map(config).chain([drc_w, drc_w_mixture, candidates, margin, posterior, gdrc_posterior]).collect()
}

#[test]
fn save_load_gives_bit_identical_corrections_and_next_round() {
    for config in every_config() {
        let method = (config.method, config.confusion_matrix.is_some());
        let mut critic = critic(config).unwrap();
        for seed in 0..2 {
            critic.train_round(&batch(&samples(200, seed))).unwrap();
        }
        let bytes = critic.to_bytes();
        let mut restored = Critic::from_bytes(&bytes).unwrap();
        assert_eq!(restored.stats(), critic.stats(), "{method:?}: stats");
        let probe = samples(300, 10);
        let (a, b) = (critic.correct(&batch(&probe)).unwrap(), restored.correct(&batch(&probe)).unwrap());
        assert!(a.corrected);
        assert_eq!(bits(&a.rewards), bits(&b.rewards), "{method:?}: corrections");
        // The next training step continues identically (optimiser state restored).
        let next = samples(200, 7);
        let (a, b) = (critic.train_round(&batch(&next)).unwrap(), restored.train_round(&batch(&next)).unwrap());
        assert_eq!(bits(&a.rewards), bits(&b.rewards), "{method:?}: next round");
        assert_eq!(critic.to_bytes(), restored.to_bytes(), "{method:?}: state after next round");
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn lattice_gdrc_round_trips_with_its_grid_and_windows() {
    // Repeated keys: nearest neighbours are copies, so the lattice (width 0.5) shows at once.
    let mut task = KeyedGcmTask::new(3, 1, 40, 4, 0.3, 0.0, 2.0, 9);
    let mut critic = critic(config(Method::Gdrc)).unwrap();
    for _ in 0..2 {
        critic.train_round(&batch(&task.round(600))).unwrap();
    }
    let stats = critic.stats();
    assert_eq!(stats.regime, Some(Regime::Lattice), "{stats:?}");
    assert!((stats.lattice.unwrap().spacing - 0.5).abs() < 1e-3, "{stats:?}");
    let mut restored = Critic::from_bytes(&critic.to_bytes()).unwrap();
    assert_eq!(restored.stats(), stats);
    let probe = task.round(300);
    assert_eq!(bits(&critic.correct(&batch(&probe)).unwrap().rewards), bits(&restored.correct(&batch(&probe)).unwrap().rewards));
    let next = task.round(600);
    let (a, b) = (critic.train_round(&batch(&next)).unwrap(), restored.train_round(&batch(&next)).unwrap());
    assert_eq!(bits(&a.rewards), bits(&b.rewards), "next round");
    assert_eq!(critic.to_bytes(), restored.to_bytes(), "state after next round");
}

#[test]
fn a_held_lattice_counts_its_missed_rounds_across_a_restart() {
    // A lattice on repeated keys, then rounds of continuous rewards that show none.
    let mut c = config(Method::Gdrc);
    c.lattice_hold = 2;
    let mut critic = critic(c).unwrap();
    critic.train_round(&batch(&KeyedGcmTask::new(3, 1, 40, 4, 0.3, 0.0, 2.0, 9).round(600))).unwrap();
    assert_eq!(critic.stats().regime, Some(Regime::Lattice));
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut continuous = || {
        use rand::RngExt;
        Samples {
            obs: (0..3 * 6000).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            actions: (0..6000).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            observed: (0..6000).map(|_| rng.random_range(0.0f32..2.0)).collect(),
            ..Samples::default()
        }
    };
    for _ in 0..2 {
        let s = continuous();
        let out = critic.train_round(&batch(&s)).unwrap();
        assert_eq!(critic.stats().regime, Some(Regime::Held));
        assert_ne!(out.rewards, s.observed, "the held critic corrects");
    }
    // Restored, the session knows it has missed two rounds: the third lets go.
    let mut restored = Critic::from_bytes(&critic.to_bytes()).unwrap();
    let s = continuous();
    assert_eq!(restored.train_round(&batch(&s)).unwrap().rewards, s.observed);
    assert_eq!(restored.stats().regime, Some(Regime::NoLattice));
}

#[test]
fn lattice_state_from_before_the_fit_residual_window_loads() {
    let mut task = KeyedGcmTask::new(3, 1, 40, 4, 0.3, 0.0, 2.0, 9);
    let mut critic = critic(config(Method::Gdrc)).unwrap();
    critic.train_round(&batch(&task.round(600))).unwrap();
    // The same state as a server before `pairs.fit_residual` wrote it.
    let bytes = critic.to_bytes();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let older: Vec<_> = st.tensors().into_iter().filter(|(name, _)| name != "pairs.fit_residual").collect();
    assert_eq!(older.len() + 1, st.tensors().len(), "the window is stored today");
    let older = safetensors::serialize(older, header.metadata().clone()).unwrap();
    let restored = Critic::from_bytes(&older).unwrap();
    let (mut before, after) = (critic.stats(), restored.stats());
    assert!(after.memory_bytes < before.memory_bytes, "that window starts empty");
    before.memory_bytes = after.memory_bytes;
    assert_eq!(after, before);
    let probe = task.round(300);
    assert_eq!(bits(&critic.correct(&batch(&probe)).unwrap().rewards), bits(&restored.correct(&batch(&probe)).unwrap().rewards));
}

#[test]
fn corrupt_or_truncated_state_is_an_error_not_a_panic() {
    let mut critic = critic(config(Method::Gdrc)).unwrap();
    critic.train_round(&batch(&samples(100, 1))).unwrap();
    let bytes = critic.to_bytes();
    for cut in [0, 7, 8, 100, bytes.len() / 2, bytes.len() - 1] {
        assert!(Critic::from_bytes(&bytes[..cut]).is_err(), "truncated at {cut}");
    }
    let mut flipped = bytes.clone();
    flipped[10] ^= 0xff; // inside the JSON header
    assert!(Critic::from_bytes(&flipped).is_err());
    assert!(matches!(Critic::from_bytes(b"not a state at all"), Err(StateError::Format(_))));
}

#[test]
fn same_seed_same_results_other_seed_differs() {
    let run = |seed: u64| {
        let mut c = config(Method::Gdrc);
        c.seed = seed;
        let mut critic = critic(c).unwrap();
        let out = critic.train_round(&batch(&samples(400, 3))).unwrap();
        (bits(&out.rewards), critic.to_bytes())
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1).1, run(2).1);
}

#[test]
fn messages_name_the_method_as_the_api_does() {
    let mut drc = config(Method::Drc);
    drc.n_bins = None;
    let e = critic(drc).expect_err("drc needs n_bins");
    assert_eq!(e.field, "n_bins");
    assert!(e.reason.contains("method \"drc\""), "{}", e.reason);
    assert!(!e.reason.contains("Drc"), "a Rust enum name in a user's message: {}", e.reason);
}

#[test]
fn the_memory_bound_counts_every_buffer_a_config_lets_a_session_grow() {
    let bound = |f: &dyn Fn(&mut FlatConfig)| {
        let mut c = config(Method::Gdrc);
        f(&mut c);
        CriticConfig::try_from(c).unwrap().memory_bound()
    };
    let base = bound(&|_| {});
    // The range window: 4 bytes a reward (kept, and copied by a round).
    let wide = bound(&|c| c.range_window = 1_000_000);
    assert!(wide >= base + 4 * (1_000_000 - 80_000), "{wide} vs {base}");
    // The replay window: every kept sample's features and reward.
    let streaming = bound(&|c| c.round_size = Some(1000));
    let replaying = bound(&|c| {
        c.round_size = Some(1000);
        c.replay = Some(90_000)
    });
    assert!(replaying >= streaming + 89_000 * 4 * (3 + 1 + 1), "{replaying} vs {streaming}");
    // Parameters with Adam's two moments.
    let big = bound(&|c| c.hidden = Some(vec![1024, 1024]));
    let params = CriticConfig::try_from({
        let mut c = config(Method::Gdrc);
        c.hidden = Some(vec![1024, 1024]);
        c
    })
    .unwrap()
    .param_count();
    assert!(big >= 12 * params, "{big} vs {params} parameters");
}

fn field_of(c: FlatConfig) -> String {
    critic(c).expect_err("config should be rejected").field
}

#[test]
fn bad_configs_name_their_field() {
    let drc = config(Method::Drc);
    let with = |f: &dyn Fn(&mut FlatConfig)| {
        let mut c = drc.clone();
        f(&mut c);
        c
    };
    assert_eq!(field_of(with(&|c| c.n_bins = Some(1))), "n_bins");
    assert_eq!(field_of(with(&|c| c.n_bins = None)), "n_bins");
    assert_eq!(field_of(with(&|c| c.reward_range = Some((1.0, 1.0)))), "reward_range");
    assert_eq!(field_of(with(&|c| c.reward_range = Some((2.0, 1.0)))), "reward_range");
    assert_eq!(field_of(with(&|c| c.reward_range = Some((f32::NAN, 1.0)))), "reward_range");
    assert_eq!(field_of(with(&|c| c.reward_range = None)), "reward_range");
    assert_eq!(
        field_of(with(&|c| {
            c.obs_dim = 0;
            c.act_dim = 0
        })),
        "obs_dim"
    );
    assert_eq!(field_of(with(&|c| c.features = vec![])), "features");
    assert_eq!(field_of(with(&|c| c.features = vec![Feature::Obs, Feature::Obs])), "features");
    assert_eq!(field_of(with(&|c| c.hidden = Some(vec![]))), "hidden");
    assert_eq!(field_of(with(&|c| c.hidden = Some(vec![16, 0]))), "hidden");
    assert_eq!(field_of(with(&|c| c.lr = Some(-1.0))), "lr");
    assert_eq!(field_of(with(&|c| c.train_steps = Some(0))), "train_steps");
    assert_eq!(field_of(with(&|c| c.replay = Some(10))), "replay");
    assert_eq!(field_of(with(&|c| c.round_size = Some(0))), "round_size");
    assert_eq!(field_of(with(&|c| c.confusion_matrix = Some(vec![vec![1.0]]))), "confusion_matrix"); // 1 x 1 for 4 bins

    let gdrc = config(Method::Gdrc);
    let with = |f: &dyn Fn(&mut FlatConfig)| {
        let mut c = gdrc.clone();
        f(&mut c);
        c
    };
    assert_eq!(field_of(with(&|c| c.candidates = vec![])), "candidates");
    assert_eq!(field_of(with(&|c| c.candidates = vec![2, 1])), "candidates[1]");
    assert_eq!(field_of(with(&|c| c.candidates = vec![4, 4])), "candidates");
    assert_eq!(field_of(with(&|c| c.vote_decay = 0.0)), "vote_decay");
    assert_eq!(field_of(with(&|c| c.range_percentiles = (99.0, 1.0))), "range_percentiles");
    assert_eq!(field_of(with(&|c| c.range_window = 0)), "range_window");
    assert_eq!(field_of(with(&|c| c.range_window = reward_critic::critic::MAX_RANGE_WINDOW + 1)), "range_window");
    assert!(critic(with(&|c| c.range_window = reward_critic::critic::MAX_RANGE_WINDOW)).is_ok());
    assert_eq!(field_of(with(&|c| c.margin = -0.1)), "margin");
    assert_eq!(field_of(with(&|c| c.margin = f32::NAN)), "margin");
    let mut re_margin = config(Method::Re);
    re_margin.margin = 0.2;
    assert_eq!(field_of(re_margin), "margin");
    let mut drc_w_margin = config(Method::Drc);
    drc_w_margin.confusion_matrix = config(Method::SrW).confusion_matrix;
    drc_w_margin.margin = 0.2;
    assert_eq!(field_of(drc_w_margin), "margin");
    // A decoder without a matrix to decode with is ignored: one value, so equal sessions have equal states.
    let mut mixture_without_matrix = config(Method::Drc);
    mixture_without_matrix.decoder = MatrixDecoder::Mixture;
    let kept = critic(mixture_without_matrix.clone()).unwrap();
    assert_eq!(kept.config().matrix_decoding(), None);
    assert_eq!(FlatConfig::from(kept.config()).decoder, MatrixDecoder::Likelihood);
    mixture_without_matrix.decoder = MatrixDecoder::Likelihood;
    assert_eq!(kept.config(), critic(mixture_without_matrix).unwrap().config());
    let mut gdrc_matrix_margin = config(Method::Gdrc);
    gdrc_matrix_margin.confusion_matrix = config(Method::SrW).confusion_matrix;
    gdrc_matrix_margin.margin = 0.2;
    assert_eq!(field_of(gdrc_matrix_margin), "confusion_matrix", "the matrix is the problem there");
    // A confusion matrix is for the known-discretization methods only (sr_w, drc).
    let matrix = config(Method::SrW).confusion_matrix;
    let e = critic(with(&|c| c.confusion_matrix = matrix.clone())).unwrap_err();
    assert_eq!((e.field.as_str(), e.reason.as_str()), ("confusion_matrix", "only used by sr_w and drc"));
    let mut drc_w = config(Method::Drc);
    drc_w.confusion_matrix = Some(vec![vec![0.5, 0.5, 0.5, 0.5]; 4]);
    assert_eq!(field_of(drc_w), "confusion_matrix[0]"); // validated as for sr_w

    let mut srw = config(Method::SrW);
    srw.confusion_matrix = None;
    assert_eq!(field_of(srw.clone()), "confusion_matrix");
    srw.confusion_matrix = Some(vec![vec![0.25; 4]; 4]);
    assert_eq!(field_of(srw.clone()), "confusion_matrix"); // singular
    srw.confusion_matrix = Some(vec![vec![0.5, 0.5, 0.5, 0.5]; 4]);
    assert_eq!(field_of(srw), "confusion_matrix[0]"); // rows do not sum to 1

    assert_eq!("bogus".parse::<Method>().unwrap_err().field, "method");
    assert_eq!("sr_w".parse::<Method>().unwrap(), Method::SrW);
    // Serde: unknown fields are refused, defaults fill the rest.
    assert!(serde_json::from_str::<FlatConfig>(r#"{"method":"gdrc","obs_dim":3,"act_dim":1,"typo":1}"#).is_err());
    let parsed: FlatConfig = serde_json::from_str(r#"{"method":"gdrc","obs_dim":3,"act_dim":1}"#).unwrap();
    // A stored config without `bins` predates the lattice and keeps the paper's candidates;
    // one without `decoder` predates the mixture and keeps the likelihood.
    let mut legacy = FlatConfig::new(Method::Gdrc, 3, 1);
    legacy.bins = BinsKind::Candidates;
    legacy.decoder = MatrixDecoder::Likelihood;
    // One without `lattice_hold` passed rewards through at the first round without a lattice.
    legacy.lattice_hold = 0;
    // One without `lr` trained at the one default there was.
    legacy.lr = Some(1e-3);
    assert_eq!(parsed, legacy);
    assert_eq!(parsed.candidates, vec![2, 4, 6, 8, 10, 12, 14, 16, 18]);
}

#[test]
fn a_config_keeps_only_what_its_method_uses() {
    for flat in every_config() {
        let typed = CriticConfig::try_from(flat.clone()).unwrap();
        assert_eq!(typed.method(), flat.method);
        // The flat form and back is the same config, and the same flat form again.
        let again = FlatConfig::from(&typed);
        assert_eq!(CriticConfig::try_from(again.clone()).unwrap(), typed, "{:?}", flat.method);
        assert_eq!(FlatConfig::from(&CriticConfig::try_from(again.clone()).unwrap()), again);
    }
    // Settings of other methods are dropped, not carried: equal sessions, equal configs.
    let mut drc = config(Method::Drc);
    let plain = CriticConfig::try_from(drc.clone()).unwrap();
    drc.candidates = vec![3, 5];
    drc.bins = BinsKind::Lattice;
    drc.range_window = 7;
    drc.lattice_hold = 5;
    let typed = CriticConfig::try_from(drc).unwrap();
    assert_eq!(typed, plain);
    let MethodConfig::Drc(d) = &typed.method else { panic!("drc") };
    assert_eq!((d.discretization.n, d.discretization.lo, d.discretization.hi), (4, 0.0, 2.0));
    // A margin is part of the mode's decoding; GDRC's candidates carry their selector.
    let mut gdrc = config(Method::Gdrc);
    gdrc.margin = 0.5;
    gdrc.bins = BinsKind::Candidates;
    gdrc.selector = reward_critic::critic::Selector::Knee;
    let MethodConfig::Gdrc(g) = CriticConfig::try_from(gdrc).unwrap().method else { panic!("gdrc") };
    assert_eq!(g.decoding, reward_critic::critic::Decoding::Mode { margin: 0.5 });
    let Bins::Candidates(c) = g.bins else { panic!("candidates") };
    assert_eq!((c.counts, c.selector), (vec![2, 4, 6], reward_critic::critic::Selector::Knee));
    // The lattice carries its hold.
    let mut held = config(Method::Gdrc);
    held.lattice_hold = 4;
    let MethodConfig::Gdrc(g) = CriticConfig::try_from(held.clone()).unwrap().method else { panic!("gdrc") };
    assert_eq!(g.bins, Bins::Lattice { hold: 4 });
    held.bins = BinsKind::Candidates;
    assert_eq!(
        FlatConfig::from(&CriticConfig::try_from(held).unwrap()).lattice_hold,
        reward_critic::critic::DEFAULT_LATTICE_HOLD
    );
    // A typed config built in code is checked as a flat one is.
    let mut typed = CriticConfig::new(MethodConfig::gdrc(), 3, 1);
    typed.lr = Some(f32::NAN);
    assert_eq!(Critic::new(typed).unwrap_err().field, "lr");
}

#[test]
fn bad_batches_are_rejected_and_change_nothing() {
    for method in ALL {
        let mut c = config(method);
        c.features = vec![Feature::Obs, Feature::Action, Feature::NextObs];
        let mut critic = critic(c).unwrap();
        let good = samples(20, 1);
        let next = good.obs.clone();
        let ok = Batch { obs: &good.obs, actions: &good.actions, rewards: &good.observed, next_obs: Some(&next), trusted: None };
        critic.train_round(&ok).unwrap();
        let before = critic.to_bytes();

        let mut nan_obs = good.obs.clone();
        nan_obs[7] = f32::NAN; // sample 2, element 1
        let mut inf_r = good.observed.clone();
        inf_r[3] = f32::INFINITY;
        let short = &good.actions[..19];
        let cases: Vec<(Batch, &str, &str)> = vec![
            (Batch { obs: &[], actions: &[], rewards: &[], next_obs: Some(&[]), trusted: None }, "rewards", "empty"),
            (Batch { obs: &nan_obs, ..ok }, "obs", "NaN at sample 2, element 1"),
            (Batch { rewards: &inf_r, ..ok }, "rewards", "Inf at sample 3"),
            (Batch { actions: short, ..ok }, "actions", "expected 20 x 1"),
            (Batch { next_obs: None, ..ok }, "next_obs", "required"),
            (Batch { next_obs: Some(&next[..3]), ..ok }, "next_obs", "expected 20 x 3"),
        ];
        for (bad, field, text) in cases {
            for result in [critic.train_round(&bad), critic.correct(&bad)] {
                let e = result.expect_err("bad batch accepted");
                assert_eq!(e.field, field, "{method:?}: {e}");
                assert!(e.reason.contains(text), "{method:?}: {e}");
            }
        }
        assert_eq!(critic.to_bytes(), before, "{method:?}: a rejected batch changed the critic");
    }
}

#[test]
fn a_session_stores_its_resolved_network_settings_not_unset() {
    // Issue 15, defect 6: "unset" was stored and filled from the code's defaults at load, so
    // changing a default would have silently changed restored sessions.
    for (method, bins) in [
        (Method::Re, None),
        (Method::Drc, None),
        (Method::Gdrc, Some(BinsKind::Lattice)),
        (Method::Gdrc, Some(BinsKind::Candidates)),
    ] {
        let mut c = config(method);
        c.hidden = None;
        c.lr = None;
        c.train_steps = None;
        c.bins = bins.unwrap_or(c.bins);
        let critic = critic(c).unwrap();
        // GDRC on the lattice has a critic of its own: narrower, at twice the rate.
        let want = match (method, bins) {
            (Method::Re, _) => (vec![64, 64], 1e-3, 80),
            (_, Some(BinsKind::Lattice)) => (vec![128, 128], 2e-3, 40),
            _ => (vec![256, 256], 1e-3, 40),
        };
        assert_eq!(
            (critic.config().hidden.clone(), critic.config().lr, critic.config().train_steps),
            (Some(want.0.clone()), Some(want.1), Some(want.2)),
            "{method:?} {bins:?}"
        );
        let restored = Critic::from_bytes(&critic.to_bytes()).unwrap();
        assert_eq!(restored.config(), critic.config(), "{method:?}: stored resolved");
    }
    // Methods without a network keep them unset.
    let mut sr = config(Method::Sr);
    sr.hidden = None;
    assert_eq!(critic(sr).unwrap().config().hidden, None);
}

#[test]
fn a_drc_state_from_before_the_decoder_setting_keeps_decoding_by_likelihood() {
    let mut c = config(Method::Drc);
    c.confusion_matrix = Some(Gcm::new(4, 0.9, 0.0, 2.0, &mut ChaCha8Rng::seed_from_u64(0)).matrix);
    assert_eq!(c.decoder, MatrixDecoder::Likelihood, "the default");
    let mut likelihood = c.clone();
    likelihood.decoder = MatrixDecoder::Likelihood;
    let mut critic = critic(likelihood).unwrap();
    critic.train_round(&batch(&samples(200, 3))).unwrap();
    // The same state as a server before the setting wrote it: no `decoder` in the config.
    let bytes = critic.to_bytes();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&header.metadata().as_ref().unwrap()["reward_critic.state"]).unwrap();
    assert!(doc["config"].as_object_mut().unwrap().remove("decoder").is_some(), "the setting is stored");
    let info = std::collections::HashMap::from([("reward_critic.state".to_string(), doc.to_string())]);
    let older = safetensors::serialize(st.tensors(), Some(info)).unwrap();
    let restored = Critic::from_bytes(&older).unwrap();
    assert_eq!(restored.config().matrix_decoding().map(|(_, d)| d), Some(MatrixDecoder::Likelihood));
    let probe = samples(300, 4);
    assert_eq!(bits(&restored.correct(&batch(&probe)).unwrap().rewards), bits(&critic.correct(&batch(&probe)).unwrap().rewards));
}

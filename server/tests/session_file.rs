//! The session file's format: version 3 is one safetensors buffer with the
//! critic's tensors under `critic.`, the streaming buffer's under `buffer.`, one
//! metadata document and its checksum; files of version 2 (the critic nested as
//! a U8 tensor) written by the previous release still load, to the same session.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{Batch, CriticConfig, Discretization, Feature, MethodConfig, Rounds, Samples};
use reward_critic_server::store::{Loaded, SessionMeta, Store};
use safetensors::{Dtype, SafeTensors};

/// The session `tests/fixtures/session_v2.rcs` holds: written by the release
/// before version 3 from exactly this construction.
fn fixture_session() -> (SessionMeta, Rounds) {
    let mut c = CriticConfig::new(MethodConfig::gdrc(), 3, 1);
    c.hidden = Some(vec![8]);
    // The one default rate there was when the file was written (GDRC on the lattice has
    // its own now).
    c.lr = Some(1e-3);
    c.train_steps = Some(2);
    c.round_size = Some(50);
    c.replay = Some(80);
    let mut rounds = Rounds::new(c).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for n in [60, 30, 20] {
        let obs: Vec<f32> = (0..3 * n).map(|_| rng.random()).collect();
        let actions: Vec<f32> = (0..n).map(|_| rng.random()).collect();
        let rewards: Vec<f32> = (0..n).map(|_| (4.0 * rng.random::<f32>()).floor() * 0.5).collect();
        rounds.submit(&Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: None }, true).unwrap();
    }
    (SessionMeta { id: "v2".into(), owner: "abc".into(), created_unix: 1_765_000_000, ttl_seconds: None }, rounds)
}

/// The critic's state document and tensors.
type CriticState = (serde_json::Value, Vec<(String, Vec<f32>)>);

/// Everything a session is, but the history's wall times and the critic's self-check.
type Meaning = (SessionMeta, CriticState, Samples, usize, u64, Vec<(u64, u64, u64)>);

fn meaning(meta: &SessionMeta, r: &Rounds) -> Meaning {
    let (critic, buffer, pending) = r.parts();
    let rounds: Vec<_> = r.history().page(0, usize::MAX).0.iter().map(|x| (x.round, x.samples, x.samples_seen)).collect();
    let parts = critic.to_parts();
    let mut doc = parts.meta;
    // The self-check came after version 2: such a file has none, and the session gets
    // one at its next round. Everything else must be as the file's writer left it.
    doc.as_object_mut().expect("a document").remove("self_check");
    let tensors = parts.tensors.into_iter().map(|(n, v)| (n.to_string(), v.into_owned())).collect();
    (meta.clone(), (doc, tensors), buffer.clone(), pending, r.received(), rounds)
}

fn loaded(l: &Loaded) -> Meaning {
    meaning(&l.meta, &l.rounds)
}

const V2: &[u8] = include_bytes!("fixtures/session_v2.rcs");

#[test]
fn a_version_2_file_loads_to_the_same_session_and_is_rewritten_as_version_3() {
    let (meta, rounds) = fixture_session();
    let old = Store::decode(V2).unwrap();
    assert_eq!(loaded(&old), meaning(&meta, &rounds));
    assert_eq!(old.rounds.history().len(), 2);
    let again = Store::decode(&Store::encode(&old.meta, &old.rounds)).unwrap();
    assert_eq!(loaded(&again), meaning(&meta, &rounds));
    assert_eq!(again.rounds.history(), old.rounds.history());
}

#[test]
fn a_damaged_version_2_file_is_refused_as_corrupt() {
    let mut damaged = V2.to_vec();
    let last = damaged.len() - 1; // the last byte of the tensor data
    damaged[last] ^= 0x40;
    let err = Store::decode(&damaged).err().expect("refused");
    assert!(matches!(err, reward_critic_server::store::DecodeError::Corrupt(_)), "{err}");
}

#[test]
fn version_3_is_prefixed_float_tensors_one_document_and_its_checksum() {
    let (meta, rounds) = fixture_session();
    let bytes = Store::encode(&meta, &rounds);
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    names.sort();
    assert!(names.iter().all(|n| n.starts_with("critic.") || n.starts_with("buffer.")), "{names:?}");
    for want in ["critic.params", "critic.adam.m", "critic.range.window", "buffer.obs", "buffer.rewards"] {
        assert!(names.iter().any(|n| n == want), "{want} missing from {names:?}");
    }
    assert!(st.tensors().iter().all(|(_, v)| v.dtype() == Dtype::F32));
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let info = header.metadata().as_ref().unwrap();
    let mut keys: Vec<_> = info.keys().cloned().collect();
    keys.sort();
    assert_eq!(keys, ["reward_critic.session", "reward_critic.sha256"]);
    let doc: serde_json::Value = serde_json::from_str(&info["reward_critic.session"]).unwrap();
    assert_eq!(doc["version"], 3);
    assert_eq!(doc["critic"]["rounds"], 2, "the critic's document is inside the session's");
    assert_eq!(loaded(&Store::decode(&bytes).unwrap()), meaning(&meta, &rounds));
}

/// A streaming session with `next_obs` features as a version 1 file (no
/// checksum), its buffer changed by `damage`: what an old or hand-edited file can hold.
fn version_1_with(damage: impl Fn(&mut Vec<(String, Vec<f32>)>)) -> Vec<u8> {
    let mut c = CriticConfig::new(MethodConfig::drc(Discretization::new(0.0, 2.0, 4)), 3, 1);
    c.features = vec![Feature::Obs, Feature::Action, Feature::NextObs];
    c.hidden = Some(vec![8]);
    c.train_steps = Some(2);
    c.round_size = Some(50);
    let mut rounds = Rounds::new(c).unwrap();
    let (obs, actions, rewards) = (vec![0.5f32; 30], vec![0.1f32; 10], vec![1.0f32; 10]);
    rounds.submit(&Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: Some(&obs), trusted: None }, true).unwrap();
    let meta = SessionMeta { id: "old".into(), owner: String::new(), created_unix: 1, ttl_seconds: None };
    let bytes = Store::encode(&meta, &rounds);
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&header.metadata().as_ref().unwrap()["reward_critic.session"]).unwrap();
    doc.as_object_mut().unwrap().remove("critic");
    doc["version"] = 1.into();
    // The critic as version 1 nested it: its own safetensors buffer, as U8.
    let critic_state = rounds.critic().to_bytes();
    let mut buffer: Vec<(String, Vec<f32>)> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| n.starts_with("buffer."))
        .map(|(n, v)| (n, v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()))
        .collect();
    damage(&mut buffer);
    let mut views: Vec<(String, safetensors::tensor::TensorView<'_>)> = Vec::new();
    let bytes_of: Vec<(String, Vec<u8>)> =
        buffer.iter().map(|(n, v)| (n.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect())).collect();
    for (n, b) in &bytes_of {
        views.push((n.clone(), safetensors::tensor::TensorView::new(Dtype::F32, vec![b.len() / 4], b).unwrap()));
    }
    views.push((
        "critic".into(),
        safetensors::tensor::TensorView::new(Dtype::U8, vec![critic_state.len()], &critic_state).unwrap(),
    ));
    let info = std::collections::HashMap::from([("reward_critic.session".to_string(), doc.to_string())]);
    safetensors::serialize(views, Some(info)).unwrap()
}

#[test]
fn a_file_whose_buffer_does_not_fit_is_refused_not_trusted() {
    assert!(Store::decode(&version_1_with(|_| {})).is_ok(), "the undamaged version 1 file loads");
    let no_next_obs = version_1_with(|b| b.retain(|(n, _)| n != "buffer.next_obs"));
    let short_next_obs =
        version_1_with(|b| b.iter_mut().filter(|(n, _)| n == "buffer.next_obs").for_each(|(_, v)| v.truncate(6)));
    let nan = version_1_with(|b| b.iter_mut().filter(|(n, _)| n == "buffer.obs").for_each(|(_, v)| v[4] = f32::NAN));
    for (case, bytes) in [("no next_obs", no_next_obs), ("short next_obs", short_next_obs), ("a NaN", nan)] {
        let err = Store::decode(&bytes).err().unwrap_or_else(|| panic!("{case}: loaded"));
        assert!(err.to_string().contains("streaming buffer"), "{case}: {err}");
    }
}

#[test]
fn trusted_flags_in_the_streaming_buffer_survive_a_save() {
    let mut c = CriticConfig::new(MethodConfig::gdrc(), 3, 1);
    c.hidden = Some(vec![8]);
    c.train_steps = Some(2);
    c.round_size = Some(100);
    let mut rounds = Rounds::new(c).unwrap();
    let n = 40;
    let obs: Vec<f32> = (0..3 * n).map(|i| i as f32 / 100.0).collect();
    let actions = vec![0.5; n];
    let rewards: Vec<f32> = (0..n).map(|i| (i % 4) as f32).collect();
    let flags: Vec<bool> = (0..n).map(|i| i % 7 == 0).collect();
    rounds.submit(&Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: None }, true).unwrap();
    rounds
        .submit(&Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: Some(&flags) }, true)
        .unwrap();
    let buffer = rounds.parts().1;
    assert_eq!(buffer.trusted.len(), 2 * n, "the earlier rows are untrusted, the later ones as flagged");
    assert_eq!(&buffer.trusted[n..], &flags[..]);
    let meta = SessionMeta { id: "t".into(), owner: "abc".into(), created_unix: 1_765_000_000, ttl_seconds: None };
    let back = Store::decode(&Store::encode(&meta, &rounds)).unwrap();
    assert_eq!(loaded(&back), meaning(&meta, &rounds));
}

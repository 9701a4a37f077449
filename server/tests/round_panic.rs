//! A training round that panics leaves its session as it was and still serving:
//! a round trains a copy and only a stored copy is swapped in, so the locks a
//! panic poisons guard nothing half-updated (the registry reads through poison).

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::AtomicBool;

use reward_critic::critic::{Batch, CriticConfig, Discretization, MethodConfig};
use reward_critic_server::registry::{Limits, Registry};
use reward_critic_server::store::Store;

fn config(obs_dim: usize) -> CriticConfig {
    let mut c = CriticConfig::new(MethodConfig::drc(Discretization::new(0.0, 2.0, 4)), obs_dim, 1);
    c.hidden = Some(vec![8]);
    c.train_steps = Some(2);
    c
}

#[test]
fn a_round_that_panics_changes_nothing_and_the_session_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let registry = Registry::new(Store::open(dir.path()).unwrap(), Limits::default());
    registry.load().unwrap();
    let session = registry.create("", config(3), None).unwrap();
    let (obs, actions, rewards) = (vec![0.25f32; 3 * 64], vec![1.0f32; 64], vec![0.5f32; 64]);
    let good = Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: None };
    let never = AtomicBool::new(false);
    let first = registry.correct_blocking(&session, &good.check(session.config()).unwrap(), true, &never).unwrap();
    assert!(first.trained);
    let before = session.committed().critic().to_bytes();

    // A batch checked against another config: the round's first step panics, mid-call,
    // with the session's training lock held.
    let wide = vec![0.25f32; 5 * 64];
    let other = Batch { obs: &wide, actions: &actions, rewards: &rewards, next_obs: None, trusted: None };
    let mismatched = other.check(&config(5)).unwrap();
    let panicked = catch_unwind(AssertUnwindSafe(|| registry.correct_blocking(&session, &mismatched, true, &never)));
    assert!(panicked.is_err(), "the round panicked");

    assert_eq!(session.committed().critic().to_bytes(), before, "the committed state is as it was");
    let infer = registry.correct_blocking(&session, &good.check(session.config()).unwrap(), false, &never).unwrap();
    assert_eq!(infer.rounds, 1);
    let next = registry.correct_blocking(&session, &good.check(session.config()).unwrap(), true, &never).unwrap();
    assert!(next.trained && next.rounds == 2, "the next round runs (the poisoned training lock is read through)");
    // And the store holds what the last answer described.
    let (loaded, failed) = Store::open(dir.path()).unwrap().load_all().unwrap();
    assert!(failed.is_empty());
    assert_eq!(loaded[0].rounds.critic().rounds(), 2);
}

//! Trusted anchors: a row of the confusion matrix that peaks off its diagonal is
//! decoded wrong by the mode however much noisy data there is, and right once a few
//! rewards are known to be right.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{Batch, Critic, FlatConfig, Method};
use reward_critic_synthetic::{KeyedGcmTask, Samples};

const OBS: usize = 3;
const ACT: usize = 1;
const N: usize = 6;
/// The true bin whose row sends most of its rewards to bin [`TO`].
const WRONG: usize = 2;
const TO: usize = 5;

/// A keyed task on `[0, 6)` whose matrix keeps 0.6 on the diagonal, except row
/// [`WRONG`], which keeps 0.25 and sends 0.55 to bin [`TO`].
fn task(seed: u64) -> KeyedGcmTask {
    let mut t = KeyedGcmTask::new(OBS, ACT, 48, N as u32, 0.4, 0.0, 6.0, seed);
    for (y, row) in t.gcm.matrix.iter_mut().enumerate() {
        for (k, v) in row.iter_mut().enumerate() {
            *v = match (y == WRONG, k == y, k == TO) {
                (true, true, _) => 0.25,
                (true, _, true) => 0.55,
                (true, _, _) => 0.05,
                (false, true, _) => 0.6,
                (false, _, _) => 0.08,
            };
        }
    }
    t
}

fn critic(method: Method) -> Critic {
    let mut c = FlatConfig::new(method, OBS, ACT);
    c.hidden = Some(vec![64, 64]);
    c.lr = Some(3e-3);
    if method == Method::Drc {
        c.n_bins = Some(N as u32);
        c.reward_range = Some((0.0, 6.0));
    }
    Critic::new(c.try_into().unwrap()).unwrap()
}

/// Trains 8 rounds of 2000 with `share` of the rows trusted (their reward the true
/// one), checking that trusted rows come back as given; then returns the share of a
/// fresh draw's rewards of true bin [`WRONG`] corrected right, and of all rewards.
fn run(method: Method, share: f64, seed: u64) -> (f64, f64, Critic) {
    let mut task = task(seed);
    let mut critic = critic(method);
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    for _ in 0..8 {
        let s: Samples = task.round(2000);
        let trusted: Vec<bool> = (0..s.observed.len()).map(|_| rng.random::<f64>() < share).collect();
        let given: Vec<f32> =
            s.observed.iter().zip(&s.true_rewards).zip(&trusted).map(|((&o, &t), &k)| if k { t } else { o }).collect();
        let batch = Batch { obs: &s.obs, actions: &s.actions, rewards: &given, next_obs: None, trusted: Some(&trusted) };
        let out = critic.train_round(&batch).unwrap();
        assert_eq!(out.trusted, trusted.iter().filter(|&&t| t).count() as u64);
        for ((&r, &g), &k) in out.rewards.iter().zip(&given).zip(&trusted) {
            assert!(!k || r == g, "a trusted reward comes back as given");
        }
    }
    let eval = task.round(3000);
    let batch = Batch { obs: &eval.obs, actions: &eval.actions, rewards: &eval.observed, next_obs: None, trusted: None };
    let out = critic.correct(&batch).unwrap();
    let right = |i: usize| (out.rewards[i] - eval.true_rewards[i]).abs() < 0.5;
    let in_wrong_row: Vec<usize> = (0..eval.true_rewards.len()).filter(|&i| eval.true_rewards[i] as usize == WRONG).collect();
    assert!(in_wrong_row.len() > 100, "the task visits the row: {}", in_wrong_row.len());
    let row = in_wrong_row.iter().filter(|&&i| right(i)).count() as f64 / in_wrong_row.len() as f64;
    let all = (0..eval.true_rewards.len()).filter(|&i| right(i)).count() as f64 / eval.true_rewards.len() as f64;
    (row, all, critic)
}

#[test]
fn drc_decodes_a_mode_wrong_row_once_some_rewards_are_trusted() {
    let (row_alone, all_alone, _) = run(Method::Drc, 0.0, 3);
    let (row_anchored, all_anchored, critic) = run(Method::Drc, 0.03, 3);
    eprintln!(
        "drc: row {WRONG} right {row_alone:.3} alone, {row_anchored:.3} with 3% trusted; all {all_alone:.3}, {all_anchored:.3}"
    );
    assert!(row_alone < 0.2, "the mode names bin {TO}: {row_alone:.3} right");
    assert!(row_anchored > 0.8, "anchors name bin {WRONG}: {row_anchored:.3} right (alone {row_alone:.3})");
    assert!(all_anchored > all_alone + 0.05, "{all_anchored:.3} against {all_alone:.3}");
    let stats = critic.stats();
    let rows = stats.anchor_rows.expect("anchors give rows");
    assert_eq!(rows.counts.iter().sum::<u64>(), stats.anchors);
    let estimated = &rows.matrix[WRONG];
    let peak = (0..N).max_by(|&a, &b| estimated[a].total_cmp(&estimated[b])).unwrap();
    assert_eq!(peak, TO, "the estimated row peaks where the true one does: {estimated:?}");
}

#[test]
fn default_gdrc_decodes_it_too_and_its_state_restores_the_anchors() {
    let (row_alone, _, _) = run(Method::Gdrc, 0.0, 4);
    let (row_anchored, _, critic) = run(Method::Gdrc, 0.03, 4);
    eprintln!("gdrc: row {WRONG} right {row_alone:.3} alone, {row_anchored:.3} with 3% trusted");
    assert!(row_alone < 0.2, "{row_alone:.3}");
    assert!(row_anchored > 0.8, "{row_anchored:.3} (alone {row_alone:.3})");
    let restored = Critic::from_bytes(&critic.to_bytes()).unwrap();
    assert_eq!(restored.stats(), critic.stats(), "anchors and their rows restored");
    let eval = task(9).round(500);
    let batch = Batch { obs: &eval.obs, actions: &eval.actions, rewards: &eval.observed, next_obs: None, trusted: None };
    assert_eq!(restored.correct(&batch).unwrap(), critic.correct(&batch).unwrap());
}

//! The paper's synthetic results (Theorem 1, Fig. 1, Theorem 2 / Fig. 2) and the
//! baselines' behaviour, on tasks from `reward_critic_synthetic`.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use reward_critic::critic::{Batch, BinsKind, Critic, FlatConfig, InvalidArgument, MatrixDecoder, Method};
use reward_critic_synthetic::{mean_abs_error, share_within, Gcm, KeyedGcmTask, Samples};

const OBS: usize = 5;
const ACT: usize = 2;

fn batch(s: &Samples) -> Batch<'_> {
    Batch { obs: &s.obs, actions: &s.actions, rewards: &s.observed, next_obs: None, trusted: None }
}

/// The critic of a flat config, checked as a wire config is.
fn critic(c: FlatConfig) -> Result<Critic, InvalidArgument> {
    Critic::new(c.try_into()?)
}

fn small(method: Method) -> FlatConfig {
    let mut c = FlatConfig::new(method, OBS, ACT);
    c.hidden = Some(vec![64, 64]);
    c.lr = Some(3e-3);
    c
}

/// The Theorem 1 setting with this file's feature sizes.
struct Task;

impl Task {
    #[allow(clippy::new_ret_no_self)]
    fn new(n_keys: usize, n_r: u32, omega: f64, lo: f32, hi: f32, seed: u64) -> KeyedGcmTask {
        KeyedGcmTask::new(OBS, ACT, n_keys, n_r, omega, lo, hi, seed)
    }
}

/// Trains `rounds` rounds of fresh draws, then corrects a fresh held-out draw
/// (inference only) and returns it with its truth.
fn train_and_eval(critic: &mut Critic, task: &mut KeyedGcmTask, rounds: usize, rows: usize) -> (Vec<f32>, Samples) {
    for _ in 0..rounds {
        let s = task.round(rows);
        critic.train_round(&batch(&s)).unwrap();
    }
    let eval = task.round(rows);
    let out = critic.correct(&batch(&eval)).unwrap();
    assert!(out.corrected);
    (out.rewards, eval)
}

#[test]
fn theorem_1_drc_recovers_true_rewards_exactly_and_re_does_not() {
    let (n_r, omega, lo, hi) = (10, 0.3, -2.0, 3.0);
    let mut task = Task::new(60, n_r, omega, lo, hi, 11);

    let mut drc = small(Method::Drc);
    drc.n_bins = Some(n_r);
    drc.reward_range = Some((lo, hi));
    let mut drc = critic(drc).unwrap();
    let (corrected, eval) = train_and_eval(&mut drc, &mut task, 12, 3000);
    let exact = share_within(&corrected, &eval.true_rewards, 1e-4);
    let observed_exact = share_within(&eval.observed, &eval.true_rewards, 1e-4);
    eprintln!("DRC exact {exact:.4}, observed exact {observed_exact:.3}");
    assert!(exact >= 0.99, "DRC recovered {exact:.4} exactly (observed: {observed_exact:.3})");

    let mut task = Task::new(60, n_r, omega, lo, hi, 11);
    let mut re = critic(small(Method::Re)).unwrap();
    let (re_corrected, eval) = train_and_eval(&mut re, &mut task, 12, 3000);
    let re_exact = share_within(&re_corrected, &eval.true_rewards, 1e-4);
    let (drc_mae, re_mae) = (mean_abs_error(&corrected, &eval.true_rewards), mean_abs_error(&re_corrected, &eval.true_rewards));
    eprintln!("RE exact {re_exact:.3}, MAE RE {re_mae:.4} DRC {drc_mae:.4}");
    assert!(re_exact < 0.2, "RE recovered {re_exact:.3} exactly");
    assert!(re_mae > 5.0 * drc_mae.max(1e-3), "RE MAE {re_mae:.4} vs DRC {drc_mae:.4}");
}

/// Mean reconstruction error of DRC with `n_o` bins on an `n_r = 5` task.
fn drc_error(n_o: u32) -> f64 {
    let (n_r, lo, hi) = (5, 0.0, 5.0);
    let mut task = Task::new(50, n_r, 0.4, lo, hi, 5);
    let mut c = small(Method::Drc);
    c.n_bins = Some(n_o);
    c.reward_range = Some((lo, hi));
    let mut critic = critic(c).unwrap();
    let (corrected, eval) = train_and_eval(&mut critic, &mut task, 12, 2500);
    mean_abs_error(&corrected, &eval.true_rewards)
}

#[test]
fn figure_1_error_vanishes_only_at_multiples_of_n_r() {
    let bin = 1.0; // n_r = 5 on [0, 5)
    let aligned: Vec<f64> = [5, 10].iter().map(|&n| drc_error(n)).collect();
    let misaligned: Vec<f64> = [3, 7].iter().map(|&n| drc_error(n)).collect();
    eprintln!("reconstruction error n_o=5,10: {aligned:?}; n_o=3,7: {misaligned:?}");
    for (n, e) in [5, 10].iter().zip(&aligned) {
        assert!(*e < 0.01 * bin, "n_o = {n}: error {e:.4} should be ~0");
    }
    for (n, e) in [3, 7].iter().zip(&misaligned) {
        assert!(*e > 0.05 * bin, "n_o = {n}: error {e:.4} should be clearly above 0");
    }
}

#[test]
fn theorem_2_cross_entropy_rises_steeply_to_n_r_then_slowly_and_gdrc_bookkeeping_holds() {
    let (n_r, lo, hi) = (6, -1.0, 2.0);
    let mut task = Task::new(80, n_r, 0.3, lo, hi, 23);
    let mut c = small(Method::Gdrc);
    c.bins = BinsKind::Candidates;
    c.candidates = (2..=14).step_by(2).collect(); // 2, 4, 6 (= n_r), 8, ..., 14
    let mut critic = critic(c).unwrap();
    let rounds = 10;
    let mut all_observed = Vec::new();
    for _ in 0..rounds {
        let s = task.round(2000);
        all_observed.extend_from_slice(&s.observed);
        let out = critic.train_round(&batch(&s)).unwrap();
        assert_eq!(out.rewards.len(), 2000);
    }
    let st = critic.stats();
    let ce = &st.cross_entropy;
    assert_eq!(ce.len(), 7);
    let per_step_before = (ce[2] - ce[0]) / 2.0; // n_o 2 -> 6
    let per_step_after = (ce[6] - ce[2]) / 4.0; // n_o 6 -> 14
    eprintln!("CE {ce:?}, votes {:?}, chosen {:?}", st.votes, st.chosen_bins);
    assert!(per_step_before > 0.0 && per_step_before > 2.0 * per_step_after, "CE curve {ce:?}");

    // The range estimate: the configured percentiles (by default 0 and 100) of
    // every observed reward (the window of 80 000 holds all 20 000), computed
    // here independently.
    let mut sorted = all_observed.clone();
    sorted.sort_by(f32::total_cmp);
    let pct = |p: f64| {
        let pos = p / 100.0 * (sorted.len() - 1) as f64;
        let (i, f) = (pos.floor() as usize, pos.fract());
        (sorted[i] as f64 * (1.0 - f) + sorted[(i + 1).min(sorted.len() - 1)] as f64 * f) as f32
    };
    let (p_lo, p_hi) = FlatConfig::new(Method::Gdrc, OBS, ACT).range_percentiles;
    let (est_lo, est_hi) = st.reward_range.unwrap();
    assert!((est_lo - pct(p_lo)).abs() < 1e-5 && (est_hi - pct(p_hi)).abs() < 1e-5, "range {:?}", st.reward_range);
    assert_eq!((est_lo, est_hi), (sorted[0], sorted[sorted.len() - 1]), "the default range is the min and max");

    // Votes: one per round, decayed by 0.9 before each; the leader corrects.
    let total: f64 = st.votes.iter().sum();
    let expected: f64 = (0..rounds).map(|i| 0.9f64.powi(i)).sum();
    assert!((total - expected).abs() < 1e-9, "votes {:?}", st.votes);
    let leader = st.votes.iter().enumerate().fold(0, |b, (i, v)| if *v > st.votes[b] { i } else { b });
    assert_eq!(st.chosen_bins, Some(st.candidates[leader]));
    assert_eq!(st.rounds, rounds as u64);
    assert_eq!(st.samples_seen, 20_000);
}

#[test]
fn sr_w_with_known_confusion_is_unbiased_on_discrete_rewards() {
    // Rewards {0, 1, 2, 3}: range [-0.5, 3.5) with 4 bins puts each in its own bin.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let gcm = Gcm::new(4, 0.3, -0.5, 3.5, &mut rng);
    let mut c = FlatConfig::new(Method::SrW, 1, 1);
    c.n_bins = Some(4);
    c.reward_range = Some((-0.5, 3.5));
    c.confusion_matrix = Some(gcm.matrix.clone());
    let mut critic = critic(c).unwrap();
    let draws = 40_000;
    for value in [0.0f32, 1.0, 2.0, 3.0] {
        let observed: Vec<f32> = (0..draws).map(|_| gcm.perturb(value, &mut rng)).collect();
        let zeros = vec![0.0f32; draws];
        let out = critic
            .train_round(&Batch { obs: &zeros, actions: &zeros, rewards: &observed, next_obs: None, trusted: None })
            .unwrap();
        let mean = out.rewards.iter().map(|&r| r as f64).sum::<f64>() / draws as f64;
        let raw_mean = observed.iter().map(|&r| r as f64).sum::<f64>() / draws as f64;
        assert!((mean - value as f64).abs() < 0.05, "value {value}: corrected mean {mean:.4} (observed mean {raw_mean:.4})");
    }
}

#[test]
fn sr_estimates_the_confusion_from_repeated_keys() {
    // Few keys, each seen often: majority vote finds each key's true bin, and
    // the estimated C gets close to the true one, so SR is nearly unbiased.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let gcm = Gcm::new(3, 0.3, -0.5, 2.5, &mut rng);
    let mut c = FlatConfig::new(Method::Sr, 1, 1);
    c.n_bins = Some(3);
    c.reward_range = Some((-0.5, 2.5));
    let mut critic = critic(c).unwrap();
    let rows = 30_000;
    let obs: Vec<f32> = (0..rows).map(|i| (i % 30) as f32).collect();
    let truth: Vec<f32> = obs.iter().map(|o| (*o as usize % 3) as f32).collect();
    let observed: Vec<f32> = truth.iter().map(|&r| gcm.perturb(r, &mut rng)).collect();
    let zeros = vec![0.0f32; rows];
    let out =
        critic.train_round(&Batch { obs: &obs, actions: &zeros, rewards: &observed, next_obs: None, trusted: None }).unwrap();
    for value in 0..3 {
        let (sum, n) = truth
            .iter()
            .zip(&out.rewards)
            .filter(|(t, _)| **t as usize == value)
            .fold((0.0, 0), |(s, n), (_, r)| (s + *r as f64, n + 1));
        let mean = sum / n as f64;
        assert!((mean - value as f64).abs() < 0.1, "value {value}: SR corrected mean {mean:.3}");
    }
}

#[test]
fn none_passes_through_and_nothing_corrects_before_its_first_round() {
    let mut task = Task::new(10, 4, 0.2, 0.0, 1.0, 1);
    let s = task.round(50);
    for method in [Method::None, Method::Re, Method::Gdrc] {
        let mut critic = critic(small(method)).unwrap();
        let before = critic.correct(&batch(&s)).unwrap();
        assert!(!before.corrected);
        assert_eq!(before.rewards, s.observed);
        let after = critic.train_round(&batch(&s)).unwrap();
        assert!(after.corrected);
        if method == Method::None {
            assert_eq!(after.rewards, s.observed);
        }
    }
}

#[test]
fn drc_with_known_confusion_decodes_right_where_the_mode_is_wrong() {
    // The paper's GCM at omega 0.9 on 17 bins: the diagonal holds 0.1, and in most
    // rows some off-diagonal entry is larger, so a perfect critic's mode is the
    // wrong bin there. Both decoders with the known matrix (likelihood, and the
    // default mixture) need only distinct rows.
    let (n_r, omega, lo, hi) = (17, 0.9, 0.0, 17.0);
    let task = || Task::new(40, n_r, omega, lo, hi, 5);
    let matrix = task().gcm.matrix;
    let mode_right = (0..n_r as usize).filter(|&y| (0..n_r as usize).all(|k| matrix[y][k] <= matrix[y][y])).count();
    assert!(mode_right < n_r as usize / 2, "this seed should break the mode in most rows ({mode_right} of {n_r} fine)");

    let exact_share = |decoder: Option<MatrixDecoder>| {
        let mut c = small(Method::Drc);
        c.n_bins = Some(n_r);
        c.reward_range = Some((lo, hi));
        if let Some(d) = decoder {
            c.confusion_matrix = Some(matrix.clone());
            c.decoder = d;
        }
        let mut critic = critic(c).unwrap();
        let (corrected, eval) = train_and_eval(&mut critic, &mut task(), 15, 4000);
        share_within(&corrected, &eval.true_rewards, 1e-3)
    };
    let mode = exact_share(None);
    let likelihood = exact_share(Some(MatrixDecoder::Likelihood));
    let mixture = exact_share(Some(MatrixDecoder::Mixture));
    eprintln!("rows whose mode is right: {mode_right}/{n_r}; recovered exactly: mode {mode:.3}, likelihood {likelihood:.3}, mixture {mixture:.3}");
    for (name, share) in [("likelihood", likelihood), ("mixture", mixture)] {
        assert!(share >= 0.9, "{name} decoding recovered {share:.3}");
        assert!(share > mode + 0.3, "{name} {share:.3} vs mode {mode:.3}");
    }
}

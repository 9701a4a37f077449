//! Streamed samples short of a round are corrected under the read lock: inference on
//! the session goes on while they are appended, instead of waiting for the write lock.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

use reward_critic::critic::{Batch, CriticConfig, Discretization, DrcConfig, DrcDecoding, Loss, MatrixDecoder, MethodConfig};
use reward_critic_server::registry::{Limits, Registry};
use reward_critic_server::store::Store;

const OBS: usize = 4;
const BINS: usize = 17;
const ROUND: usize = 4000;

/// DRC told a confusion matrix, decoded by the mixture decoder: up to 60 EM steps of
/// 17 x 17 per reward, so correcting a few thousand rewards takes far longer than one.
fn slow_decoding() -> CriticConfig {
    let matrix: Vec<Vec<f64>> =
        (0..BINS).map(|i| (0..BINS).map(|j| if i == j { 0.6 } else { 0.4 / (BINS - 1) as f64 }).collect()).collect();
    let mut c = CriticConfig::new(
        MethodConfig::Drc(DrcConfig {
            discretization: Discretization::new(0.0, BINS as f32, BINS as u32),
            loss: Loss::default(),
            decoding: DrcDecoding::Matrix { confusion_matrix: matrix, decoder: MatrixDecoder::Mixture },
        }),
        OBS,
        1,
    );
    c.hidden = Some(vec![32]);
    c.train_steps = Some(2);
    c.round_size = Some(ROUND);
    c.replay = Some(ROUND);
    c
}

fn rows(n: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let obs = (0..n * OBS).map(|i| (i % 7) as f32 / 7.0).collect();
    let actions = vec![0.5; n];
    let rewards = (0..n).map(|i| (i % BINS) as f32 + 0.5).collect();
    (obs, actions, rewards)
}

#[test]
fn inference_goes_on_while_streamed_samples_are_appended() {
    let dir = tempfile::tempdir().unwrap();
    let registry = Arc::new(Registry::new(Store::open(dir.path()).unwrap(), Limits::default()));
    registry.load().unwrap();
    // A first round trains the critic; the append below stays one sample short of the next.
    let (obs, actions, rewards) = rows(ROUND);
    let session = registry.create("", slow_decoding(), None).unwrap();
    let never = AtomicBool::new(false);
    let first = Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: None };
    assert!(registry.correct_blocking(&session, &first.check(session.config()).unwrap(), true, &never).unwrap().trained);

    // A round's worth but one, each decoded slowly: the append is long (~0.1 s).
    let (obs, actions, rewards) = rows(ROUND - 1);
    let (appender, appended) = (registry.clone(), session.clone());
    let started = Instant::now();
    let append = std::thread::spawn(move || {
        let never = AtomicBool::new(false);
        let batch = Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: None };
        let out = appender.correct_blocking(&appended, &batch.check(appended.config()).unwrap(), true, &never).unwrap();
        assert!(!out.trained && out.correction.corrected);
        started.elapsed()
    });
    // While it appends, one sample's inference.
    std::thread::sleep(std::time::Duration::from_millis(20));
    let (obs, actions, rewards) = rows(1);
    let one = Batch { obs: &obs, actions: &actions, rewards: &rewards, next_obs: None, trusted: None };
    let asked = started.elapsed();
    registry.correct_blocking(&session, &one.check(session.config()).unwrap(), false, &never).unwrap();
    let answered = started.elapsed();
    let append_took = append.join().unwrap();
    assert!(append_took > asked, "the append ({append_took:?}) must still run when inference is asked ({asked:?})");
    assert!(
        answered < append_took,
        "inference asked at {asked:?} answered at {answered:?}, after the append ended at {append_took:?}: it waited for it"
    );
    assert_eq!(session.committed().pending(), ROUND - 1, "the append took its samples");
}

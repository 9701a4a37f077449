//! A Correct request is checked once (shapes and finite values), on every path
//! through the service: inference inline and on a blocking thread, a round per
//! call, and streamed samples short of a round and at one. Counted with the
//! core's `check-count` feature; the only test of this binary, because the
//! count is process-wide.

use std::sync::Arc;

use reward_critic::critic::checks_run;
use reward_critic_server::handlers::Handlers;
use reward_critic_server::pb::reward_critic_server::RewardCritic;
use reward_critic_server::pb::{self, CorrectRequest, CreateSessionRequest};
use reward_critic_server::registry::{Limits, Registry};
use reward_critic_server::store::Store;
use tonic::{Code, Request};

const OBS: usize = 5;

fn tensor(values: &[f32], shape: Vec<u64>) -> pb::Tensor {
    pb::Tensor::from_f32(values, shape)
}

fn request(session_id: &str, rows: usize, train: bool) -> CorrectRequest {
    let obs: Vec<f32> = (0..rows * OBS).map(|i| (i % 17) as f32 / 17.0).collect();
    let actions: Vec<f32> = (0..rows).map(|i| (i % 3) as f32).collect();
    let rewards: Vec<f32> = (0..rows).map(|i| (i % 4) as f32 * 0.5).collect();
    CorrectRequest {
        session_id: session_id.into(),
        obs: Some(tensor(&obs, vec![rows as u64, OBS as u64])),
        actions: Some(tensor(&actions, vec![rows as u64, 1])),
        rewards: Some(tensor(&rewards, vec![rows as u64])),
        train,
        ..Default::default()
    }
}

fn config(round_size: Option<u64>) -> pb::SessionConfig {
    pb::SessionConfig {
        method: "drc".into(),
        obs_dim: OBS as u32,
        act_dim: 1,
        n_bins: Some(4),
        reward_range: Some(pb::Range { lo: 0.0, hi: 2.0 }),
        hidden: vec![8],
        train_steps: Some(2),
        round_size,
        ..Default::default()
    }
}

/// Checks the core ran during one call, and the call's answer.
async fn checks_of(handlers: &Handlers, req: CorrectRequest) -> (u64, Result<pb::CorrectResponse, tonic::Status>) {
    let before = checks_run();
    let answer = handlers.correct(Request::new(req)).await.map(|r| r.into_inner());
    (checks_run() - before, answer)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_correct_path_checks_its_batch_once() {
    let dir = tempfile::tempdir().unwrap();
    let registry = Arc::new(Registry::new(Store::open(dir.path()).unwrap(), Limits::default()));
    registry.load().unwrap();
    let handlers = Handlers::new(registry);
    let create =
        |c| async { handlers.create_session(Request::new(CreateSessionRequest { config: Some(c), ttl_seconds: 0 })).await };
    let per_call = create(config(None)).await.unwrap().into_inner().id;
    let streaming = create(config(Some(64))).await.unwrap().into_inner().id;

    // 16 x 6 input values run inline; 4000 x 6 go to a blocking thread.
    let cases = [
        ("inference before a round, inline", request(&per_call, 16, false), false),
        ("a round per call", request(&per_call, 200, true), true),
        ("inference, inline", request(&per_call, 16, false), false),
        ("inference, on a blocking thread", request(&per_call, 4000, false), false),
        ("streamed samples short of a round", request(&streaming, 40, true), false),
        ("streamed samples that complete a round", request(&streaming, 40, true), true),
    ];
    for (case, req, trains) in cases {
        let rows = req.rewards.as_ref().unwrap().shape[0] as usize;
        let (checks, answer) = checks_of(&handlers, req).await;
        let answer = answer.unwrap_or_else(|e| panic!("{case}: {e}"));
        assert_eq!(checks, 1, "{case}: the batch was checked {checks} times");
        assert_eq!(answer.trained, trains, "{case}");
        assert_eq!(answer.rewards.unwrap().shape, vec![rows as u64], "{case}");
    }

    // A refused batch is refused by that one check, and one over the limit before any.
    let mut bad = request(&per_call, 16, false);
    let mut obs = vec![0.0f32; 16 * OBS];
    obs[7] = f32::NAN;
    bad.obs = Some(tensor(&obs, vec![16, OBS as u64]));
    let (checks, answer) = checks_of(&handlers, bad).await;
    assert_eq!((checks, answer.unwrap_err().code()), (1, Code::InvalidArgument));
    let too_many = request(&per_call, Limits::default().max_batch_samples + 1, false);
    let (checks, answer) = checks_of(&handlers, too_many).await;
    assert_eq!((checks, answer.unwrap_err().code()), (0, Code::ResourceExhausted));
}

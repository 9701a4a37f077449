"""Background training rounds against the real server: merged rounds never make the loop
wait, and lose no sample."""

import time

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from reward_critic import perturb
from reward_critic.pipeline import BackgroundRounds
from reward_critic.sb3 import RewardCorrectionCallback, action_dim

torch.set_num_threads(1)


def batch(rng, rows):
    obs = rng.normal(size=(rows, 4)).astype(np.float32)
    return dict(obs=obs, actions=rng.normal(size=(rows, 1)).astype(np.float32), rewards=np.round(obs[:, 0]).astype(np.float32))


def slow_session(client):
    # Rounds of hundreds of milliseconds at least: far longer than a submit.
    return client.create_session(obs_dim=4, act_dim=1, method="drc", n_bins=6, reward_range=(-3, 3), hidden=(256, 256), train_steps=400)


def test_merged_rounds_queue_while_a_round_trains_and_send_everything(client):
    rng = np.random.default_rng(0)
    batches = [batch(rng, 500) for _ in range(5)]
    merged, plain = slow_session(client), slow_session(client)

    rounds = BackgroundRounds(merged, merge=True)
    t0 = time.perf_counter()
    for b in batches:
        rounds.submit(**b)
    submitting = time.perf_counter() - t0
    rounds.flush()
    # The first batch trains alone; the four that came while it trained go as one round.
    assert merged.stats().rounds == 2 and merged.stats().samples_seen == 2500 and rounds.sent == 2500
    assert submitting < merged.history()[0].seconds, "a merged submit never waits for the round"

    unmerged = BackgroundRounds(plain)
    for b in batches:
        unmerged.submit(**b)
    unmerged.flush()
    assert plain.stats().rounds == 5 and plain.stats().samples_seen == 2500


def test_ppo_with_merged_rounds_trains_on_every_step(client):
    venv = make_vec_env("Hopper-v5", n_envs=2, seed=0, wrapper_class=lambda e: perturb.GCMPerturbation(e, n_bins=10, omega=0.3, seed=1))
    session = client.create_session(obs_dim=11, act_dim=action_dim(venv.action_space), method="drc", n_bins=10, reward_range=(0.5, 6.5),
                                    hidden=(256, 256), train_steps=300)
    cb = RewardCorrectionCallback(session, pipelined=True, merge_rounds=True)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=1, seed=0)
    model.learn(total_timesteps=4096, callback=cb)
    # learn() returns after the last round: every step trained once, in at most one round a rollout.
    stats = session.stats()
    assert stats.samples_seen == 4096 and 1 <= stats.rounds <= 8
    assert sum(r.samples for r in session.history()) == 4096

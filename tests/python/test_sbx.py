"""The SB3 hooks under SBX (Stable-Baselines3 in JAX, ``sbx-rl``): SBX's algorithms take SB3's
VecEnvs and callbacks, so ``VecRewardCorrection`` and ``RewardCorrectionCallback`` work
unchanged. Real envs, the real server."""

import numpy as np
from sbx import DQN, PPO
from stable_baselines3.common.env_util import make_vec_env

from reward_critic import perturb
from reward_critic.sb3 import RewardCorrectionCallback, VecRewardCorrection, action_dim
from test_sb3 import Record, SnapshotCallback, cartpole_flip


def test_sbx_dqn_learns_from_the_vec_wrappers_corrections(client):
    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(64, 64), round_size=500)
    venv = VecRewardCorrection(cartpole_flip(), session)
    rec = Record()
    model = DQN("MlpPolicy", venv, learning_starts=200, train_freq=4, buffer_size=10_000, seed=0)
    model.learn(total_timesteps=2500, callback=rec)
    given, true, observed = (np.array(v[500:]) for v in (rec.given, rec.true, rec.observed))  # after the first round
    assert session.stats().rounds == 5
    assert np.mean(given == true) > 0.97 and np.mean(observed == true) < 0.8, (np.mean(given == true), np.mean(observed == true))
    # SBX's replay buffer (SB3's) holds exactly what the wrapper returned.
    stored = model.replay_buffer.rewards[: model.replay_buffer.pos, 0]
    assert np.array_equal(stored, np.array(rec.given[: len(stored)], dtype=np.float32))


def test_sbx_ppo_rollouts_are_corrected_before_the_update(client):
    venv = make_vec_env("Hopper-v5", n_envs=2, seed=0, wrapper_class=lambda e: perturb.GCMPerturbation(e, n_bins=10, omega=0.3, seed=1))
    session = client.create_session(obs_dim=11, act_dim=action_dim(venv.action_space), method="gdrc", hidden=(64, 64), train_steps=10)
    cb = SnapshotCallback(session)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=2, seed=0)
    model.learn(total_timesteps=2048, callback=cb)
    assert isinstance(cb, RewardCorrectionCallback)
    assert session.stats().rounds == 2 and session.stats().samples_seen == 2048
    assert np.array_equal(cb.last_corrected, cb.answer), "the server's corrections of the last rollout"
    # The delta went into SBX's rollout buffer, and the returns were recomputed from it.
    assert np.allclose(cb.after["rewards"], cb.before + cb.answer - cb.last_observed, atol=1e-5)
    assert not np.allclose(cb.after["rewards"], cb.before), "the critic changed some rewards"
    assert np.allclose(cb.after["returns"], cb.after["advantages"] + cb.after["values"], atol=1e-5)

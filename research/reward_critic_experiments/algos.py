"""The RL algorithms of the paper's experiments, as Stable-Baselines3 models.

Hyperparameters (docs/algorithms.md, "The paper's experiment settings"):
- DQN: RL Zoo's CartPole-v1 settings.
- DDPG: lr 1e-3, batch 200, 256x256 networks (Spinning Up, which the paper used), Gaussian
  action noise 0.1.
- PPO: 4000-step epochs from one env, lr 3e-4, GAE lambda 0.97, clip 0.2, (64, 32) networks,
  gamma 0.999 on Hopper and 0.99 elsewhere. SB3 has one learning rate for policy and value
  (the paper: 3e-4 and 1e-3) and minibatches (500) where Spinning Up takes full-batch steps
  with a KL early stop; ``target_kl`` 0.01 gives the same early stop.

And reliable agents for judging a correction by the agent (RL Zoo's tuned settings, whose
clean runs reach what the zoo reports: about -150 on Pendulum-v1 at 20k steps):
- SAC on Pendulum-v1: learning rate 1e-3, SB3's defaults otherwise.
- TD3 on Pendulum-v1: gamma 0.98, buffer 200k, 10k random steps first, Gaussian action noise
  0.1, one gradient step per step trained once an episode, lr 1e-3, 400x300 networks.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3 import DDPG, DQN, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import VecEnv

ALGOS: dict[str, type[BaseAlgorithm]] = {"dqn": DQN, "ddpg": DDPG, "ppo": PPO, "sac": SAC, "td3": TD3}
OFF_POLICY = {"dqn", "ddpg", "sac", "td3"}


def defaults(algo: str, env_id: str) -> dict[str, Any]:
    if algo == "dqn":
        return dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000, gamma=0.99,
                    target_update_interval=10, train_freq=256, gradient_steps=128, exploration_fraction=0.16,
                    exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256]))
    if algo == "ddpg":
        return dict(learning_rate=1e-3, batch_size=200, action_noise_sigma=0.1, policy_kwargs=dict(net_arch=[256, 256]))
    if algo == "ppo":
        return dict(n_steps=4000, batch_size=500, n_epochs=10, learning_rate=3e-4, gae_lambda=0.97, clip_range=0.2,
                    target_kl=0.01, gamma=0.999 if env_id.startswith("Hopper") else 0.99,
                    policy_kwargs=dict(net_arch=dict(pi=[64, 32], vf=[64, 32])))
    if algo == "sac":
        return dict(learning_rate=1e-3)
    if algo == "td3":
        return dict(gamma=0.98, buffer_size=200_000, learning_starts=10_000, action_noise_sigma=0.1, train_freq=(1, "episode"),
                    gradient_steps=-1, learning_rate=1e-3, policy_kwargs=dict(net_arch=[400, 300]))
    raise ValueError(f"unknown algorithm {algo!r}; one of {sorted(ALGOS)}")


def make_model(algo: str, env_id: str, venv: VecEnv, seed: int, overrides: dict[str, Any]) -> BaseAlgorithm:
    """An SB3 model with the paper's settings for ``algo``; ``overrides`` win."""
    kw = {**defaults(algo, env_id), **overrides}
    sigma = kw.pop("action_noise_sigma", None)
    if sigma is not None:
        shape = venv.action_space.shape
        assert shape is not None, "action noise needs a Box action space"
        n = int(np.prod(shape))
        kw["action_noise"] = NormalActionNoise(np.zeros(n), sigma * np.ones(n))
    return ALGOS[algo]("MlpPolicy", venv, seed=seed, verbose=0, **kw)

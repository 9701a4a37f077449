"""Recorded rollouts for the GDRC replay suite: what a PPO agent that keeps learning saw.

A rollout file holds, per env step in the order the agent took them, the observation the
action was taken in, the action, the observation it led to (the terminal one at an
episode's end), the clean reward, and whether the episode ended there. The
suite perturbs the clean rewards offline, so one recording serves every perturbation.

Files live outside git (default ``~/.cache/reward-critic/rollouts``, or
``$REWARD_CRITIC_ROLLOUTS``) and are regenerated on demand: :func:`load_or_record` records
a missing one. Recording is deterministic for a given SB3/torch/MuJoCo install, not across
installs, so every suite result names the file's settings rather than trusting its bytes.
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from .algos import make_model

#: The four MuJoCo envs of the paper's PPO table.
ENVS = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Reacher-v5")


def cache_dir() -> pathlib.Path:
    return pathlib.Path(os.environ.get("REWARD_CRITIC_ROLLOUTS", pathlib.Path.home() / ".cache/reward-critic/rollouts"))


@dataclass
class Rollout:
    env_id: str
    seed: int
    obs: np.ndarray  # [T, obs_dim] float32
    actions: np.ndarray  # [T, act_dim] float32
    next_obs: np.ndarray  # [T, obs_dim] float32
    rewards: np.ndarray  # [T] float32, clean
    dones: np.ndarray  # [T] bool: the episode ended at this step

    def __len__(self) -> int:
        return len(self.rewards)


class _Recorder(gym.Wrapper[Any, Any, Any, Any]):
    """Keeps every (obs, action, reward, done) the agent produced."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        self.rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]] = []
        self._obs: np.ndarray | None = None

    def reset(self, **kw: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kw)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        row = (np.asarray(self._obs, np.float32), np.asarray(action, np.float32).ravel(), np.asarray(obs, np.float32), float(reward), bool(terminated or truncated))
        self.rows.append(row)
        self._obs = obs
        return obs, reward, terminated, truncated, info


def record(env_id: str, seed: int, steps: int) -> Rollout:
    """``steps`` env steps of PPO (the paper's settings, 4000-step epochs) learning from
    the clean reward, so the state distribution drifts between rounds as in training."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    rec = _Recorder(gym.make(env_id))
    venv = DummyVecEnv([lambda: rec])
    model = make_model("ppo", env_id, venv, seed, {})
    model.learn(steps)
    rows = rec.rows[:steps]
    venv.close()
    return Rollout(
        env_id,
        seed,
        np.stack([r[0] for r in rows]),
        np.stack([r[1] for r in rows]),
        np.stack([r[2] for r in rows]),
        np.array([r[3] for r in rows], np.float32),
        np.array([r[4] for r in rows], bool),
    )


def path_for(env_id: str, seed: int, steps: int) -> pathlib.Path:
    # v2: with next_obs.
    return cache_dir() / f"{env_id}-seed{seed}-{steps}-v2.npz"


def save(r: Rollout, path: pathlib.Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, obs=r.obs, actions=r.actions, next_obs=r.next_obs, rewards=r.rewards, dones=r.dones, env_id=r.env_id, seed=r.seed)
    os.replace(tmp, path)


def load(path: pathlib.Path) -> Rollout:
    with np.load(path) as z:
        return Rollout(str(z["env_id"]), int(z["seed"]), z["obs"], z["actions"], z["next_obs"], z["rewards"], z["dones"])


def load_or_record(env_id: str, seed: int, steps: int) -> Rollout:
    """The cached rollout, recorded first if it is missing."""
    path = path_for(env_id, seed, steps)
    if not path.exists():
        save(record(env_id, seed, steps), path)
    return load(path)

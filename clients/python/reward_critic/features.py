"""What every integration shares: the critic features of a step (actions as vectors,
one-hot for discrete spaces; observations flattened per row) and what counts as a reward
the correction changed. No framework is imported here."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces


def action_features(actions: np.ndarray, space: spaces.Space[Any]) -> npt.NDArray[np.float32]:
    """``[N, act_dim]`` critic features of actions: one-hot for Discrete, flattened otherwise."""
    a = np.asarray(actions)
    if isinstance(space, spaces.Discrete):
        idx = a.reshape(-1).astype(np.int64) - int(space.start)
        return np.eye(int(space.n), dtype=np.float32)[idx]
    if isinstance(space, spaces.MultiDiscrete):
        cols = a.reshape(-1, len(space.nvec)).astype(np.int64)
        return np.concatenate([np.eye(int(n), dtype=np.float32)[cols[:, i]] for i, n in enumerate(space.nvec)], axis=1)
    if isinstance(space, spaces.MultiBinary):
        return a.reshape(a.shape[0] if a.ndim else 1, -1).astype(np.float32)
    if isinstance(space, spaces.Box):
        n = int(np.prod(space.shape))
        return a.reshape(-1, n).astype(np.float32)
    raise TypeError(f"reward_critic: unsupported action space {space}")


def action_dim(space: spaces.Space[Any]) -> int:
    """The ``act_dim`` a session needs for this action space."""
    return int(action_features(space.sample()[None] if not isinstance(space, spaces.Discrete) else np.array([space.start]), space).shape[1])


def check_dims(session_config: Any, observation_space: spaces.Space[Any], action_space: spaces.Space[Any], hook: str) -> None:
    """Raises ``ValueError`` at construction when an env's spaces do not fit the session
    (instead of an INVALID_ARGUMENT at the first step)."""
    shape = observation_space.shape
    if shape is not None and int(np.prod(shape)) != session_config.obs_dim:
        raise ValueError(f"{hook}: the env's observations have {int(np.prod(shape))} values (shape {shape}) "
                         f"but the session was created with obs_dim={session_config.obs_dim}")
    if action_dim(action_space) != session_config.act_dim:
        raise ValueError(f"{hook}: the env's actions need act_dim={action_dim(action_space)} (action_dim(env.action_space)) "
                         f"but the session was created with act_dim={session_config.act_dim}")


def flat_obs(obs: Any, n: int) -> npt.NDArray[np.float32]:
    if isinstance(obs, dict):
        raise TypeError("reward_critic: Dict observation spaces are not supported; flatten them first")
    return np.asarray(obs, dtype=np.float32).reshape(n, -1)


#: A corrected reward further than this from the observed one counts as changed (the
#: server's round history counts alike).
CHANGED_TOLERANCE = 1e-6


def changed(corrected: npt.ArrayLike, observed: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Which rewards the correction changed (element-wise)."""
    return np.asarray(np.abs(np.asarray(corrected, np.float64) - np.asarray(observed, np.float64)) > CHANGED_TOLERANCE)


def trusted_rewards(infos: Any, observed: npt.NDArray[np.float32]) -> tuple[npt.NDArray[np.bool_] | None, npt.NDArray[np.float32]]:
    """The trusted mask and the rewards to send: each row's ``trusted_reward`` where its
    info carries one, its observed reward elsewhere. ``infos`` is gymnasium's vector form
    (a dict of arrays, ``_trusted_reward`` the mask) or SB3's (a list of dicts). The mask
    is ``None`` when no row is trusted."""
    n = len(observed)
    if isinstance(infos, dict):
        if "trusted_reward" not in infos:
            return None, observed
        mask = np.asarray(infos.get("_trusted_reward", np.ones(n, dtype=bool)), dtype=bool).reshape(n)
        values = np.asarray(infos["trusted_reward"], dtype=np.float32).reshape(n)
    else:
        mask = np.array([i is not None and "trusted_reward" in i for i in infos], dtype=bool)
        values = np.array([float(i["trusted_reward"]) if m else 0.0 for i, m in zip(infos, mask)], dtype=np.float32)
    if not mask.any():
        return None, observed
    return mask, np.where(mask, values, observed).astype(np.float32)

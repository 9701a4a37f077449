"""Gymnasium wrappers that corrupt rewards, for experiments and tests.

Every wrapper puts the clean reward in ``info["true_reward"]`` and removes the clean
reward terms MuJoCo envs report in ``info`` (``reward_forward``, ``reward_ctrl``, ...),
which would otherwise leak the truth to anything reading ``info``. Each draws from its own
``numpy`` generator: seeded by ``seed``, or, when ``seed`` is None, by the first
``reset(seed=...)``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

#: Reward ranges the paper uses, by env name (the id without its version suffix).
#: CartPole's {-1, +1} rewards are centred in two bins of (-2, 2).
PAPER_REWARD_RANGES: dict[str, tuple[float, float]] = {
    "Hopper": (0.5, 6.5),
    "HalfCheetah": (-5.0, 7.0),
    "Walker2d": (-3.0, 8.0),
    "Reacher": (-12.0, 0.0),
    "Pendulum": (-17.0, 0.0),
    "CartPole": (-2.0, 2.0),
}


def preset_range(env: gym.Env[Any, Any]) -> tuple[float, float]:
    """The paper's reward range for ``env`` (by its spec id).

    :raises ValueError: for an env without a preset.
    """
    spec = env.unwrapped.spec
    return preset_range_for(spec.name if spec is not None else type(env.unwrapped).__name__)


def preset_range_for(env_id: str) -> tuple[float, float]:
    """The paper's reward range for an env id (``"Hopper-v5"``) or name (``"Hopper"``).

    :raises ValueError: for an env without a preset.
    """
    try:
        _, name, _ = gym.envs.registration.parse_env_id(env_id)
    except gym.error.Error as e:
        raise ValueError(f"not an env id: {env_id!r} ({e})") from e
    if name not in PAPER_REWARD_RANGES:
        raise ValueError(f"no preset reward range for {env_id!r}; pass reward_range=(lo, hi)")
    return PAPER_REWARD_RANGES[name]


def gcm_matrix(n_bins: int, omega: float, rng: np.random.Generator) -> np.ndarray:
    """The GCM confusion matrix (docs/algorithms.md): ``1 - omega`` on the diagonal, each row's
    other entries uniform random numbers scaled to sum to ``omega``."""
    if n_bins < 2:
        raise ValueError("n_bins must be at least 2")
    if not 0.0 <= omega <= 1.0:
        raise ValueError("omega must be in [0, 1]")
    m = rng.random((n_bins, n_bins))
    np.fill_diagonal(m, 0.0)
    m *= omega / m.sum(axis=1, keepdims=True)
    np.fill_diagonal(m, 1.0 - omega)
    return m


def sink_matrix(n_bins: int, omega: float) -> np.ndarray:
    """A mode-preserving matrix aimed at what a good agent occupies: each of the top third of
    the bins keeps ``1 - omega`` and spreads ``omega`` evenly over the bottom third; every
    other bin is left alone. ``E[r~ | r]`` then falls for the best rewards (the optimum moves)
    while the most frequent label of every bin is still its own for ``omega`` below
    ``k / (k + 1)``, ``k`` the bottom third's size."""
    if n_bins < 3:
        raise ValueError("n_bins must be at least 3")
    if not 0.0 <= omega <= 1.0:
        raise ValueError("omega must be in [0, 1]")
    third = n_bins // 3
    m = np.eye(n_bins)
    for row in range(n_bins - third, n_bins):
        m[row, row] = 1.0 - omega
        m[row, :third] += omega / third
    return m


# Second word of the noise stream's seed: GCM's matrix and noise come from different streams.
_NOISE_STREAM = 0x6E6F697365


class RewardPerturbation(gym.Wrapper[Any, Any, Any, Any]):
    """Base class: subclasses implement :meth:`perturb`."""

    def __init__(self, env: gym.Env[Any, Any], seed: int | None = None) -> None:
        super().__init__(env)
        self._seeded = seed is not None
        self.rng = np.random.default_rng(seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None and not self._seeded:
            self.rng = np.random.default_rng(seed)
            self._seeded = True
        return self.env.reset(seed=seed, options=options)

    def perturb(self, reward: float) -> float:
        raise NotImplementedError

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        clean = {k: v for k, v in info.items() if "reward" not in k}
        clean["true_reward"] = float(reward)
        return obs, self.perturb(float(reward)), terminated, truncated, clean


class GCMPerturbation(RewardPerturbation):
    """Generalized confusion matrix noise on ``n_bins`` bins of ``reward_range``: a reward
    in (clipped) bin ``y`` moves to bin ``y~ ~ C[y]`` at the same offset,
    ``r~ = r + l * (y~ - y)``. ``self.matrix`` is ``C``.

    The matrix is fixed by ``matrix_seed`` (default: ``seed``, else 0), so every worker of
    a vector env, whatever its own ``seed``, perturbs with the same ``C`` (the one to hand
    to ``sr_w``/``drc_w``); pass ``matrix=`` to give it. The noise draws come from a stream
    of their own, seeded by ``seed``.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        n_bins: int,
        omega: float,
        reward_range: tuple[float, float] | None = None,
        seed: int | None = None,
        *,
        matrix_seed: int | None = None,
        matrix: np.ndarray | None = None,
    ) -> None:
        super().__init__(env, seed)
        if seed is not None:
            # Not default_rng(seed): that is the matrix's stream, whose draws would repeat.
            self.rng = np.random.default_rng([seed, _NOISE_STREAM])
        self.lo, self.hi = reward_range if reward_range is not None else preset_range(env)
        if not self.lo < self.hi:
            raise ValueError("reward_range needs lo < hi")
        self.n_bins = int(n_bins)
        self.width = (self.hi - self.lo) / self.n_bins
        if matrix is not None:
            self.matrix = np.asarray(matrix, dtype=np.float64)
            if self.matrix.shape != (self.n_bins, self.n_bins) or not np.allclose(self.matrix.sum(axis=1), 1.0):
                raise ValueError(f"matrix must be {self.n_bins}x{self.n_bins} with rows summing to 1")
        else:
            which = matrix_seed if matrix_seed is not None else (seed if seed is not None else 0)
            self.matrix = gcm_matrix(self.n_bins, omega, np.random.default_rng(which))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None and not self._seeded:
            self.rng = np.random.default_rng([seed, _NOISE_STREAM])
            self._seeded = True
        return self.env.reset(seed=seed, options=options)

    def label(self, r: float) -> int:
        if r >= self.hi:
            return self.n_bins - 1
        return int(np.clip(np.floor((r - self.lo) / self.width), 0, self.n_bins - 1))

    def perturb(self, reward: float) -> float:
        y = self.label(reward)
        y_obs = int(self.rng.choice(self.n_bins, p=self.matrix[y]))
        return reward + self.width * (y_obs - y)


class GaussianPerturbation(RewardPerturbation):
    """``r~ = r + N(0, sigma^2)``."""

    def __init__(self, env: gym.Env[Any, Any], sigma: float, seed: int | None = None) -> None:
        super().__init__(env, seed)
        self.sigma = float(sigma)

    def perturb(self, reward: float) -> float:
        return reward + float(self.rng.normal(0.0, self.sigma))


class UniformPerturbation(RewardPerturbation):
    """With probability ``omega``, ``r~ ~ U(-1, 1)``; else ``r``."""

    def __init__(self, env: gym.Env[Any, Any], omega: float, seed: int | None = None) -> None:
        super().__init__(env, seed)
        self.omega = float(omega)

    def perturb(self, reward: float) -> float:
        return float(self.rng.uniform(-1.0, 1.0)) if self.rng.random() < self.omega else reward


class RangeUniformPerturbation(RewardPerturbation):
    """With probability ``omega``, ``r~ ~ U(r_min, r_max)`` of the env's reward range."""

    def __init__(self, env: gym.Env[Any, Any], omega: float, reward_range: tuple[float, float] | None = None, seed: int | None = None) -> None:
        super().__init__(env, seed)
        self.omega = float(omega)
        self.lo, self.hi = reward_range if reward_range is not None else preset_range(env)

    def perturb(self, reward: float) -> float:
        return float(self.rng.uniform(self.lo, self.hi)) if self.rng.random() < self.omega else reward


class FlipPerturbation(RewardPerturbation):
    """CartPole (Wang et al. 2020): the +1 reward becomes -1 with probability ``omega``."""

    def __init__(self, env: gym.Env[Any, Any], omega: float, seed: int | None = None) -> None:
        super().__init__(env, seed)
        self.omega = float(omega)

    def perturb(self, reward: float) -> float:
        return -reward if reward > 0 and self.rng.random() < self.omega else reward




class TrustedRewards(gym.Wrapper[Any, Any, Any, Any]):
    """Marks a share of steps as checked: their info carries ``trusted_reward``, the true
    reward (``info["true_reward"]`` of a perturbation wrapper inside), as a verifier run on
    a sample, a human check or a calibrated sensor read now and then would give it. The
    hooks (``VecRewardCorrection``, ``VectorRewardCorrection``) send those steps as
    trusted anchors. Wrap it around a perturbation wrapper.

    :param share: the probability that a step is checked.
    """

    def __init__(self, env: gym.Env[Any, Any], share: float, seed: int | None = None) -> None:
        super().__init__(env)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"share must be in [0, 1], got {share}")
        self.share = share
        self.rng = np.random.default_rng(seed)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "true_reward" not in info:
            raise KeyError("TrustedRewards reads info['true_reward']: wrap it around a perturbation wrapper")
        if self.rng.random() < self.share:
            info = {**info, "trusted_reward": info["true_reward"]}
        return obs, float(reward), terminated, truncated, info


__all__ = [
    "PAPER_REWARD_RANGES",
    "FlipPerturbation",
    "GCMPerturbation",
    "GaussianPerturbation",
    "TrustedRewards",
    "RangeUniformPerturbation",
    "RewardPerturbation",
    "UniformPerturbation",
    "gcm_matrix",
    "preset_range",
    "sink_matrix",
]

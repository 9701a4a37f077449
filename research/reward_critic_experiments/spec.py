"""What one experiment run is: env, algorithm, perturbation, correction method, seed, steps.

A :class:`RunSpec` is plain data. Its :meth:`~RunSpec.key` identifies a run across
sessions: the results file is keyed by it, so a run that has finished is never repeated.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

import gymnasium as gym
from reward_critic import perturb

#: Perturbation kinds and the parameter each takes (``omega``'s meaning per kind).
KINDS = {
    "gcm": "omega: off-diagonal mass of the confusion matrix",
    "sink": "omega: mass each of the top third of the bins sends to the bottom third (mode kept)",
    "flip": "omega: probability that CartPole's +1 becomes -1",
    "gaussian": "omega: the noise's standard deviation sigma",
    "uniform": "omega: probability of a U(-1, 1) reward",
    "range_uniform": "omega: probability of a U(r_min, r_max) reward",
}


#: Kinds that move rewards between the bins of a confusion matrix.
BINNED = ("gcm", "sink")


@dataclasses.dataclass(frozen=True)
class Perturbation:
    """A reward perturbation of docs/algorithms.md. ``reward_range`` None: the paper's preset.

    ``matrix_seed`` fixes a GCM's matrix for every seed of a setting, so that methods and
    seeds see the same corruption (None: each run's seed draws its own, the paper's way).
    """

    kind: str
    omega: float
    n_bins: int | None = None
    reward_range: tuple[float, float] | None = None
    matrix_seed: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown perturbation {self.kind!r}; one of {sorted(KINDS)}")
        if self.kind in BINNED and self.n_bins is None:
            raise ValueError(f"a {self.kind} perturbation needs n_bins")

    @property
    def label(self) -> str:
        """Short text for tables, e.g. ``gcm n_r=10 ω=0.3``."""
        sym = "σ" if self.kind == "gaussian" else "ω"
        return f"{self.family} {sym}={self.omega:g}"

    @property
    def family(self) -> str:
        """The label without ``omega``: settings that differ only in ``omega`` share it."""
        nr = f" n_r={self.n_bins}" if self.n_bins is not None else ""
        fixed = f" C#{self.matrix_seed}" if self.matrix_seed is not None else ""
        return self.kind + nr + fixed

    @staticmethod
    def clean() -> Perturbation:
        """What a ``clean`` run is recorded under: Gaussian noise of σ 0, which changes nothing.
        The agent learns from the true reward whatever the perturbation, so one clean run per
        seed serves every setting of an env, algorithm and budget (the report pairs them)."""
        return Perturbation("gaussian", omega=0.0)

    def to_dict(self) -> dict[str, Any]:
        """Plain data; ``matrix_seed`` only when set, so runs recorded before it keep their keys."""
        d = dataclasses.asdict(self)
        if d["matrix_seed"] is None:
            del d["matrix_seed"]
        return d

    def known_discretization(self, env_id: str) -> tuple[int, tuple[float, float]] | None:
        """``(n_bins, (lo, hi))`` a known-discretization method (drc, sr_w, sr) may use, or None."""
        if self.kind in BINNED:
            assert self.n_bins is not None, "__post_init__ requires n_bins for gcm and sink"
            return int(self.n_bins), self.range_for(env_id)
        if self.kind == "flip":
            return 2, perturb.PAPER_REWARD_RANGES["CartPole"]
        return None

    def range_for(self, env_id: str) -> tuple[float, float]:
        if self.reward_range is not None:
            lo, hi = self.reward_range
            return lo, hi
        return perturb.preset_range_for(env_id)

    def wrap(self, env: gym.Env[Any, Any], seed: int) -> perturb.RewardPerturbation:
        """``env`` with this perturbation; ``seed`` fixes the noise stream, and the GCM matrix
        unless ``matrix_seed`` does."""
        if self.kind == "gcm":
            assert self.n_bins is not None, "__post_init__ requires n_bins for gcm"
            return perturb.GCMPerturbation(env, n_bins=int(self.n_bins), omega=self.omega, reward_range=self.reward_range, seed=seed,
                                           matrix_seed=self.matrix_seed)
        if self.kind == "sink":
            assert self.n_bins is not None, "__post_init__ requires n_bins for sink"
            return perturb.GCMPerturbation(env, n_bins=int(self.n_bins), omega=self.omega, reward_range=self.reward_range, seed=seed,
                                           matrix=perturb.sink_matrix(int(self.n_bins), self.omega))
        if self.kind == "flip":
            return perturb.FlipPerturbation(env, omega=self.omega, seed=seed)
        if self.kind == "gaussian":
            return perturb.GaussianPerturbation(env, sigma=self.omega, seed=seed)
        if self.kind == "uniform":
            return perturb.UniformPerturbation(env, omega=self.omega, seed=seed)
        return perturb.RangeUniformPerturbation(env, omega=self.omega, reward_range=self.reward_range, seed=seed)


def _plain(value: Any) -> Any:
    return value.tolist() if hasattr(value, "tolist") else list(value)


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run. ``algo_kwargs``/``session_kwargs`` override the preset's defaults."""

    env: str
    algo: str
    perturbation: Perturbation
    method: str
    seed: int
    steps: int
    eval_episodes: int = 20
    algo_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    session_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: Share of steps whose true reward is sent as trusted (``perturb.TrustedRewards``).
    trusted_share: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        d = {**dataclasses.asdict(self), "perturbation": self.perturbation.to_dict()}
        if not self.trusted_share:
            del d["trusted_share"]  # so that runs recorded before the field keep their keys
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunSpec:
        p = dict(d["perturbation"])
        if p.get("reward_range") is not None:
            p["reward_range"] = tuple(p["reward_range"])
        return cls(**{**d, "perturbation": Perturbation(**p)})

    def key(self, resolved: dict[str, Any] | None = None) -> str:
        """A stable id of this run's configuration and of ``resolved``, the settings the
        spec leaves to defaults (so that changing a default makes new runs, not mixed ones)."""
        text = json.dumps({"spec": self.to_dict(), "resolved": resolved}, sort_keys=True, default=_plain)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def setting(self) -> tuple[str, str, str]:
        """What a results table compares methods within: env, algorithm, perturbation."""
        return self.env, self.algo, self.perturbation.label

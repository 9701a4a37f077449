"""reward-critic: reward correction for RL under corrupted rewards.

``serve()`` runs the server the wheel carries and yields a client on it;
``Client``/``Session`` talk to a reward-critic server; ``perturb`` holds gymnasium
wrappers that corrupt rewards (for experiments); ``sb3`` attaches correction to
Stable-Baselines3 (imported on first use: it needs torch); ``vector`` wraps a gymnasium
``VectorEnv`` (any loop; needs gymnasium); ``torchrl`` holds a TorchRL transform, ``rllib`` an RLlib Learner connector; ``plot`` draws a session's history (imported on
first use: it needs matplotlib).
"""

from __future__ import annotations

import importlib
from typing import Any

from .client import (
    Client,
    Correction,
    CorrectStream,
    History,
    RoundRecord,
    SelfCheck,
    Session,
    SessionConfig,
    SessionStats,
)
from .errors import (
    DeadlineExceeded,
    InvalidArgument,
    NotFound,
    OutOfRange,
    PermissionDenied,
    ResourceExhausted,
    RewardCriticError,
    Unauthenticated,
    Unavailable,
)
from .serve import serve, server_binary

__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    # Imported on first use: perturb needs gymnasium, sb3 torch, plot matplotlib.
    if name in ("perturb", "sb3", "vector", "pipeline", "steps", "torchrl", "rllib", "plot"):
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(name)


__all__ = [
    "Client",
    "Correction",
    "CorrectStream",
    "DeadlineExceeded",
    "History",
    "InvalidArgument",
    "NotFound",
    "OutOfRange",
    "PermissionDenied",
    "ResourceExhausted",
    "RewardCriticError",
    "RoundRecord",
    "Session",
    "SessionConfig",
    "SelfCheck",
    "SessionStats",
    "Unauthenticated",
    "Unavailable",
    "perturb",
    "serve",
    "server_binary",
]

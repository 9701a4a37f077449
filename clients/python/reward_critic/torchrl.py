"""TorchRL integration: a transform that corrects ``("next", "reward")`` through a
reward-critic session, in a ``TransformedEnv`` or on a replay buffer.

- **In an env** (``TransformedEnv(env, RewardCorrection(session))``): each step's
  ``(observation, action, reward[, next observation])`` goes to the session and the step's
  reward comes back corrected. Pipelined by default, as :mod:`reward_critic.vector`: the
  step is corrected by the committed critic and the transitions train in the background,
  one round (the session's ``round_size``) at a time.
- **On a replay buffer** (``rb.append_transform(RewardCorrection(session))``): the buffer
  keeps the observed rewards. ``extend`` sends the new transitions for training (the
  transform's inverse, which leaves the data as it is), and every ``sample`` is corrected
  by the committed critic, with the observed reward kept as ``("next", "observed_reward")``.
  Old transitions thus benefit from every later round.

Actions are flattened to vectors: TorchRL's discrete specs are one-hot already.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from .client import Session
from .steps import StepCorrector, StepCounters


def _flags(td: TensorDictBase, key: str, batch_dims: int) -> npt.NDArray[np.bool_] | None:
    """A step's ``terminated``/``truncated`` flags as ``[prod(batch)]`` bools (None if absent)."""
    if key not in td.keys():
        return None
    return _rows(td.get(key), batch_dims).reshape(-1).astype(bool)


def _rows(t: torch.Tensor, batch_dims: int) -> npt.NDArray[np.float32]:
    """``[*batch, ...]`` as float32 ``[prod(batch), -1]``."""
    # A copy: pipelined rounds queue these rows, and collectors reuse their tensors in place.
    a = np.array(t.detach().to(torch.float32).cpu().numpy(), copy=True)
    n = int(np.prod(a.shape[:batch_dims])) if batch_dims else 1
    return a.reshape(n, -1)


class RewardCorrection(StepCounters, Transform):  # type: ignore[misc]  # torchrl ships no types
    """Corrects ``("next", "reward")`` through ``session``.

    :param session: the session; for training in an env or on a replay buffer, give it a
        ``round_size`` (or pass ``chunk``).
    :param training: send transitions for training; False corrects only.
    :param pipelined: in an env, correct with the committed critic while rounds train in
        the background (default); False makes each step a training call.
    :param observation_key: the observation entry the critic reads.
    :param chunk: samples per background training call; default the session's ``round_size``.
    :param merge_rounds: pipelined: never wait for a round; chunks that come while one
        trains go with the next call (:class:`~reward_critic.pipeline.BackgroundRounds`).
    """

    def __init__(
        self,
        session: Session,
        *,
        training: bool = True,
        pipelined: bool = True,
        observation_key: str = "observation",
        chunk: int | None = None,
        merge_rounds: bool = False,
    ) -> None:
        super().__init__(in_keys=[("next", "reward")], out_keys=[("next", "reward")])
        self.session = session
        self.corrector = StepCorrector(
            session, training=training, pipelined=pipelined, chunk=chunk, merge_rounds=merge_rounds, hook="RewardCorrection"
        )
        if training and self.corrector.chunk is None:
            raise ValueError("RewardCorrection trains in rounds: create the session with round_size=... (or pass chunk=)")
        self.observation_key = observation_key
        self._uses_next_obs = "next_obs" in list(session.config.features)

    @property
    def training_on(self) -> bool:
        """Send transitions for training (``training=``; torch's ``training`` is the module's mode)."""
        return self.corrector.training

    @training_on.setter
    def training_on(self, value: bool) -> None:
        self.corrector.training = bool(value)

    @property
    def pipelined(self) -> bool:
        return self.corrector.pipelined

    # -- in an env ------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        dims = tensordict.batch_dims
        obs = _rows(tensordict.get(self.observation_key), dims)
        actions = _rows(tensordict.get("action"), dims)
        reward = next_tensordict.get("reward")
        observed = _rows(reward, dims).reshape(-1)
        nxt = _rows(next_tensordict.get(self.observation_key), dims) if self._uses_next_obs else None
        answer = self.corrector.correct(
            obs, actions, observed, nxt, terminated=_flags(next_tensordict, "terminated", dims), truncated=_flags(next_tensordict, "truncated", dims)
        )
        next_tensordict.set("reward", torch.as_tensor(answer.rewards, dtype=reward.dtype).reshape(reward.shape))
        return next_tensordict

    # -- on a replay buffer -----------------------------------------------------------
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``extend``: queue the new transitions for training; the data is left as it is.
        (In an env this runs on each step's input, which holds no reward yet: passed through.)"""
        if self.corrector.training and ("next", "reward") in tensordict.keys(True):
            obs, actions, observed, nxt = self._transitions(tensordict, ("next", "reward"))
            self.corrector.submit(obs=obs, actions=actions, rewards=observed, next_obs=nxt)
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``sample``: the batch's rewards corrected by the committed critic."""
        source = ("next", "observed_reward") if ("next", "observed_reward") in tensordict.keys(True) else ("next", "reward")
        obs, actions, observed, nxt = self._transitions(tensordict, source)
        reward = tensordict.get(("next", "reward"))
        answer = self.session.correction(obs, actions, observed, nxt, False)
        self.corrector.count(observed, answer)
        tensordict.set(("next", "observed_reward"), torch.as_tensor(observed, dtype=reward.dtype).reshape(reward.shape))
        tensordict.set(("next", "reward"), torch.as_tensor(answer.rewards, dtype=reward.dtype).reshape(reward.shape))
        return tensordict

    def _transitions(self, td: TensorDictBase, reward_key: Any) -> tuple[Any, Any, Any, Any]:
        dims = td.batch_dims
        obs = _rows(td.get(self.observation_key), dims)
        actions = _rows(td.get("action"), dims)
        observed = _rows(td.get(reward_key), dims).reshape(-1)
        nxt = _rows(td.get(("next", self.observation_key)), dims) if self._uses_next_obs else None
        return obs, actions, observed, nxt

    def flush(self) -> None:
        """Sends the transitions still queued for training and waits for them."""
        self.corrector.flush()

    def close(self) -> None:
        self.corrector.close()


__all__ = ["RewardCorrection"]

"""A gymnasium 1.x vector wrapper that corrects rewards, for any loop that steps a
``gymnasium.vector.VectorEnv`` (CleanRL-style scripts, Tianshou, hand-written loops).

:class:`VectorRewardCorrection` keeps each sub-env's last observation, so every step's
``(obs, action, reward[, next_obs])`` reaches the session as one transition, and returns
the rewards corrected. It subclasses ``VectorWrapper``: a ``VectorRewardWrapper`` sees
rewards only, and the critic needs observations and actions too.

Episode ends, by the env's ``metadata["autoreset_mode"]``:

- ``NEXT_STEP`` (gymnasium's default): the step after a sub-env's episode ends resets it,
  ignores its action and returns the reset observation with reward 0. That row is not a
  transition: it is not sent, and its reward is returned as it came.
- ``SAME_STEP``: the ending step resets at once and returns the new episode's first
  observation; the real final observation (``next_obs`` of that transition) is in
  ``info["final_obs"]``.
- ``DISABLED``: the loop resets ended sub-envs itself (``reset(options={"reset_mask": m})``);
  every stepped row is a transition.

Pipelined (the default): each step is corrected at once by the critic the server has
committed, and the transitions go to the server for training from a background thread,
one round at a time (:mod:`reward_critic.pipeline`), so the loop never waits for a round
unless the next is due before the last has finished. ``pipelined=False`` sends every step
as a training call instead, which waits whenever a step completes a round.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import numpy.typing as npt
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from .client import Session
from .features import action_features, check_dims, flat_obs, trusted_rewards
from .steps import StepCorrector, StepModes


class VectorRewardCorrection(StepModes, VectorWrapper):
    """Corrects the rewards of a gymnasium ``VectorEnv`` through a reward-critic session.

    :param env: the vector env (any autoreset mode).
    :param session: the session; with ``training``, give it a ``round_size`` (the samples
        of one training round), or give ``chunk``.
    :param training: send transitions for training; False corrects only (evaluation).
    :param pipelined: correct with the committed critic while rounds train in the
        background (default); False: each step is a training call.
    :param chunk: samples per background training call; default the session's ``round_size``.
    :param merge_rounds: pipelined: never wait for a round; chunks that come while one
        trains go with the next call (:class:`~reward_critic.pipeline.BackgroundRounds`).

    Trusted anchors: a step whose ``infos["trusted_reward"]`` (with its mask
    ``infos["_trusted_reward"]``, gymnasium's vector form) holds a sub-env's true reward
    sends that reward as trusted (``Session.correct(..., trusted=)``); it comes back as
    given, and the session keeps it as an anchor.
    """

    def __init__(
        self,
        env: VectorEnv[Any, Any, Any],
        session: Session,
        *,
        training: bool = True,
        pipelined: bool = True,
        chunk: int | None = None,
        merge_rounds: bool = False,
    ) -> None:
        super().__init__(env)
        check_dims(session.config, env.single_observation_space, env.single_action_space, "VectorRewardCorrection")
        self.session = session
        self.corrector = StepCorrector(
            session, training=training, pipelined=pipelined, chunk=chunk, merge_rounds=merge_rounds, hook="VectorRewardCorrection"
        )
        self.corrector.require_rounds()
        self.autoreset_mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        self._uses_next_obs = "next_obs" in list(session.config.features)
        # NEXT_STEP: sub-envs whose next step is the reset step (not a transition).
        self._resets_next = np.zeros(self.num_envs, dtype=bool)
        self._original: npt.NDArray[np.float32] | None = None

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        # gymnasium 1.2 types seed as int | list[int], later versions as int only
        obs, info = self.env.reset(seed=seed, options=options)  # type: ignore[arg-type, unused-ignore]
        mask = (options or {}).get("reset_mask")
        self.corrector.reset(flat_obs(obs, self.num_envs), None if mask is None else np.asarray(mask, dtype=bool))
        if mask is None:
            self._resets_next[:] = False
        else:
            self._resets_next[mask] = False
        return obs, info

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        self.corrector.check_reset()
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        n = self.num_envs
        new_obs = flat_obs(obs, n)
        observed = np.asarray(rewards, dtype=np.float32).reshape(n)
        real = ~self._resets_next  # rows that are transitions
        trusted, given = trusted_rewards(infos, observed)
        corrected = self.corrector.step(
            action_features(np.asarray(actions), self.single_action_space),
            new_obs,
            given,
            real=real,
            next_obs=self._next_obs(new_obs, terminations, truncations, infos) if self._uses_next_obs else None,
            terminated=terminations,
            truncated=truncations,
            trusted=trusted,
        )
        corrected[~real] = observed[~real]  # not a transition: its reward as it came
        ended = np.asarray(terminations, dtype=bool) | np.asarray(truncations, dtype=bool)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._resets_next = ended & real
        self._original = observed
        infos = dict(infos)
        infos["observed_reward"], infos["_observed_reward"] = observed.copy(), real.copy()
        return obs, corrected.astype(np.asarray(rewards).dtype, copy=False), terminations, truncations, infos

    def _next_obs(self, new_obs: npt.NDArray[np.float32], terminations: Any, truncations: Any, infos: dict[str, Any]) -> npt.NDArray[np.float32]:
        """Each row's next observation: SAME_STEP keeps an ended episode's real last one in infos."""
        if self.autoreset_mode != AutoresetMode.SAME_STEP or "final_obs" not in infos:
            return new_obs
        nxt = new_obs.copy()
        for i in np.flatnonzero(infos.get("_final_obs", np.zeros(self.num_envs, dtype=bool))):
            nxt[i] = np.asarray(infos["final_obs"][i], dtype=np.float32).reshape(-1)
        return cast(npt.NDArray[np.float32], nxt)

    def get_original_reward(self) -> npt.NDArray[np.float32]:
        """The observed rewards of the latest step (as ``infos["observed_reward"]``)."""
        if self._original is None:
            raise RuntimeError("get_original_reward() before the first step")
        # cast: numpy's stubs type copy() with typing.Self, which a Python 3.10 target lacks
        return cast(npt.NDArray[np.float32], self._original.copy())

    def flush(self) -> None:
        """Sends the transitions still queued for training and waits for them (pipelined)."""
        self.corrector.flush()

    def close(self, **kwargs: Any) -> None:
        try:
            # getattr: gymnasium's __del__ calls close() also when __init__ raised early.
            corrector = getattr(self, "corrector", None)
            if corrector is not None:
                corrector.close()
        finally:
            super().close(**kwargs)


__all__ = ["VectorRewardCorrection"]

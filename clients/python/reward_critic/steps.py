"""The step protocol every env hook shares, with no framework imported.

A :class:`StepCorrector` takes a loop's steps and returns their rewards corrected. It

- keeps each env's last observation, so a step's ``(obs, action, reward, next_obs)``
  reaches the session as one transition (:meth:`reset`, :meth:`step`), and leaves rows
  that are not transitions (an autoreset step) out and their rewards as they came;
- corrects synchronously (each step a training call, which waits for the round it
  completes) or pipelined (each step corrected by the critic the server has committed,
  the transitions sent for training from a background thread, one round at a time:
  :mod:`reward_critic.pipeline`);
- carries ``terminated``/``truncated`` and ``trusted`` rows to the server;
- counts what it did, under the same names in every hook: ``seen``, ``changed``,
  ``held``, ``unsure``, ``trained``, and ``last_answer``.

The SB3 wrapper, the gymnasium vector wrapper, the TorchRL transform and the RLlib
connector are adapters over it: each turns its framework's step into arrays and back.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from .client import Correction, Session
from .features import changed
from .pipeline import BackgroundRounds


class StepCorrector:
    """Corrects a loop's steps through ``session``.

    :param session: the session. Training pipelined needs its ``round_size`` (or
        ``chunk``); training synchronously needs ``round_size`` (each step is a training
        call, and without rounds each call would be one).
    :param training: send transitions for training; False corrects only (evaluation).
        It can be switched at any time (``hook.training = False``).
    :param pipelined: correct with the committed critic while rounds train in the
        background; False: each step is a training call.
    :param chunk: samples per background training call; default the session's ``round_size``.
    :param merge_rounds: pipelined: never wait for a round; chunks that come while one
        trains go with the next call.
    :param calls_are_rounds: each :meth:`correct` call is one round (an RLlib Learner's
        batch, a rollout): synchronous calls train without ``round_size``, and pipelined
        ones go to the background one call each. False (a loop's steps): rounds come from
        ``round_size`` or ``chunk``.
    :param hook: the adapter's name, for error messages.
    """

    def __init__(
        self,
        session: Session,
        *,
        training: bool = True,
        pipelined: bool = True,
        chunk: int | None = None,
        merge_rounds: bool = False,
        calls_are_rounds: bool = False,
        hook: str = "StepCorrector",
    ) -> None:
        self._rounds: BackgroundRounds | None = None  # first, so a half-built corrector closes
        if merge_rounds and not pipelined:
            raise ValueError(f"{hook}: merge_rounds needs pipelined=True (a synchronous step trains its own round)")
        self.session = session
        self.training = training
        self.pipelined = pipelined
        self.chunk = chunk if chunk is not None else session.round_size
        self.merge_rounds = merge_rounds
        self.hook = hook
        self.calls_are_rounds = calls_are_rounds
        if calls_are_rounds and training and self.chunk is not None:
            raise ValueError(f"{hook}: each call is one round: create the session without round_size (and pass no chunk)")
        if training and pipelined and self.chunk is None and not calls_are_rounds:
            raise ValueError(f"{hook} trains in rounds: create the session with round_size=... (or pass chunk=)")
        self._trained_in_step = 0  # samples sent by synchronous training calls
        self._obs: npt.NDArray[np.float32] | None = None
        #: Transitions corrected; rewards changed; held by the session's margin; changed with
        #: low confidence (the new bin less than twice as likely as the observed one).
        self.seen = self.changed = self.held = self.unsure = 0
        #: The server's whole answer for the latest step.
        self.last_answer: Correction | None = None

    def require_rounds(self) -> None:
        """Raises ``ValueError`` unless the session trains in rounds when this corrector
        trains synchronously (an adapter that knows it will step calls it at construction)."""
        if self.training and not self.pipelined and self.session.round_size is None and not self.calls_are_rounds:
            raise ValueError(f"{self.hook}: pipelined=False sends every step for training: the session needs round_size=...")

    def check_reset(self) -> npt.NDArray[np.float32]:
        """The kept observations; ``RuntimeError`` while there are none (a step before reset)."""
        if self._obs is None:
            raise RuntimeError("step() before reset()")
        return self._obs

    @property
    def trained(self) -> int:
        """Samples sent for training so far (pipelined: queued ones not yet counted)."""
        return self._trained_in_step + (self._rounds.sent if self._rounds is not None else 0)

    # -- a loop's steps ---------------------------------------------------------------
    def reset(self, obs: npt.NDArray[np.float32], mask: npt.NDArray[np.bool_] | None = None) -> None:
        """Keeps the observations ``[n_envs, obs_dim]`` the next actions are taken in
        (only the rows of ``mask``, when given and observations are kept already)."""
        if mask is None or self._obs is None:
            self._obs = np.array(obs, dtype=np.float32, copy=True)
        else:
            self._obs[mask] = obs[mask]

    def step(
        self,
        actions: npt.NDArray[np.float32],
        new_obs: npt.NDArray[np.float32],
        rewards: npt.NDArray[np.float32],
        *,
        real: npt.NDArray[np.bool_] | None = None,
        next_obs: npt.NDArray[np.float32] | None = None,
        terminated: npt.ArrayLike | None = None,
        truncated: npt.ArrayLike | None = None,
        trusted: npt.NDArray[np.bool_] | None = None,
    ) -> npt.NDArray[np.float32]:
        """One step of ``n_envs`` rows: the rewards corrected (rows not ``real`` as they came).

        :param actions: ``[n_envs, act_dim]`` critic features of the actions taken in the
            kept observations.
        :param new_obs: the observations the step returned; kept for the next step.
        :param rewards: the rewards to send (a trusted row's true one in its place).
        :param real: which rows are transitions (default all).
        :param next_obs: each row's next observation, when the session reads it (default
            ``new_obs``; differs where the env reset an ended episode in the same step).
        """
        obs = self.check_reset()
        rewards = np.asarray(rewards, dtype=np.float32)
        corrected: npt.NDArray[np.float32] = rewards.copy()
        rows = np.arange(len(rewards)) if real is None else np.flatnonzero(real)
        if len(rows):
            answer = self.correct(
                obs[rows],
                actions[rows],
                rewards[rows],
                None if next_obs is None else next_obs[rows],
                terminated=None if terminated is None else np.asarray(terminated, dtype=bool)[rows],
                truncated=None if truncated is None else np.asarray(truncated, dtype=bool)[rows],
                trusted=None if trusted is None else trusted[rows],
            )
            corrected[rows] = answer.rewards
        self._obs = np.array(new_obs, dtype=np.float32, copy=True)
        return corrected

    # -- transitions ------------------------------------------------------------------
    def correct(
        self,
        obs: npt.NDArray[np.float32],
        actions: npt.NDArray[np.float32],
        rewards: npt.NDArray[np.float32],
        next_obs: npt.NDArray[np.float32] | None = None,
        *,
        terminated: npt.ArrayLike | None = None,
        truncated: npt.ArrayLike | None = None,
        trusted: npt.ArrayLike | None = None,
    ) -> Correction:
        """Corrects a batch of transitions, trains on it as the mode says, and counts it."""
        synchronous = self.training and not self.pipelined
        if synchronous:
            self.require_rounds()
        terminated, truncated, trusted = _flags(terminated), _flags(truncated), _flags(trusted)
        answer = self.session.correction(
            obs, actions, rewards, next_obs, synchronous, terminated=terminated, truncated=truncated, trusted=trusted
        )
        if self.training and self.pipelined:
            self._background().submit(
                obs=obs, actions=actions, rewards=rewards, next_obs=next_obs, terminated=terminated, truncated=truncated, trusted=trusted
            )
        elif synchronous:
            self._trained_in_step += len(rewards)
        self.count(rewards, answer)
        return answer

    def submit(self, **arrays: npt.NDArray[Any] | None) -> None:
        """Queues transitions for background training without correcting them (a replay
        buffer's ``extend``); nothing while not ``training``."""
        if self.training:
            self._background().submit(**arrays)

    def count(self, observed: npt.NDArray[np.float32], answer: Correction) -> None:
        """Adds one answer to the counters."""
        self.seen += len(observed)
        self.changed += int(np.count_nonzero(changed(answer.rewards, observed)))
        self.held += answer.held
        self.unsure += answer.unsure
        self.last_answer = answer

    def _background(self) -> BackgroundRounds:
        if self._rounds is None:
            if self.chunk is None and not self.calls_are_rounds:
                raise ValueError(f"{self.hook} trains in rounds: create the session with round_size=... (or pass chunk=)")
            self._rounds = BackgroundRounds(self.session, self.chunk, merge=self.merge_rounds)
        return self._rounds

    def wait(self) -> Correction | None:
        """Waits for the background training call that is running, if any; its answer."""
        return self._rounds.wait() if self._rounds is not None else None

    def flush(self) -> None:
        """Sends the transitions still queued for training and waits for them."""
        if self._rounds is not None:
            self._rounds.flush()

    def close(self) -> None:
        """Flushes and stops the background thread (a later step starts a new one)."""
        rounds, self._rounds = self._rounds, None
        if rounds is not None:
            try:
                rounds.close()
            finally:
                self._trained_in_step += rounds.sent  # `trained` keeps counting what was sent


def _flags(values: npt.ArrayLike | None) -> npt.NDArray[np.bool_] | None:
    return None if values is None else np.asarray(values, dtype=bool)


class StepCounters:
    """The counters of the :class:`StepCorrector` an adapter holds as ``self.corrector``,
    read through the adapter (``hook.seen``, ``hook.trained``, ...)."""

    corrector: StepCorrector

    @property
    def seen(self) -> int:
        """Transitions corrected."""
        return self.corrector.seen

    @property
    def changed(self) -> int:
        """Rewards the correction changed."""
        return self.corrector.changed

    @property
    def held(self) -> int:
        """Rewards the session's margin kept although the critic's mode differed."""
        return self.corrector.held

    @property
    def unsure(self) -> int:
        """Rewards changed with low confidence (the new bin less than twice as likely)."""
        return self.corrector.unsure

    @property
    def trained(self) -> int:
        """Samples sent for training so far (pipelined: queued ones not yet counted)."""
        return self.corrector.trained

    @property
    def last_answer(self) -> Correction | None:
        """The server's whole answer for the latest step."""
        return self.corrector.last_answer


class StepModes(StepCounters):
    """:class:`StepCounters` plus the corrector's ``training`` and ``pipelined`` switches,
    for adapters whose framework does not own a ``training`` attribute (torch modules do)."""

    @property
    def training(self) -> bool:
        """Send transitions for training; False corrects only (evaluation)."""
        return self.corrector.training

    @training.setter
    def training(self, value: bool) -> None:
        self.corrector.training = bool(value)

    @property
    def pipelined(self) -> bool:
        return self.corrector.pipelined


__all__ = ["StepCorrector", "StepCounters", "StepModes"]

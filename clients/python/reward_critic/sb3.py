"""Stable-Baselines3 integration: correct rewards before the agent learns from them.

- :class:`RewardCorrectionCallback` for on-policy algorithms (PPO, A2C): each finished
  rollout is one training round; the corrections are written into the rollout buffer and
  returns/advantages recomputed before the update.
- :class:`VecRewardCorrection` for any algorithm: a ``VecEnvWrapper`` that corrects
  rewards step by step (give the session a ``round_size``). Place it inside
  ``VecNormalize`` so that normalisation sees corrected rewards.
- :class:`ReplayRelabelCallback` for off-policy algorithms (DQN, DDPG, SAC, TD3): the
  replay buffer keeps the observed rewards; every ``every`` steps the critic trains on a
  large recent window of the buffer and relabels every stored reward, so old transitions
  benefit from the improved critic.

Discrete actions are one-hot encoded for the critic; Box actions are flattened.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from tqdm.auto import tqdm

from .client import Correction, Session
from .features import action_dim, action_features, changed, check_dims, flat_obs, trusted_rewards
from .pipeline import BackgroundRounds
from .steps import StepCorrector, StepModes


def _uses_next_obs(session: Session) -> bool:
    return "next_obs" in list(session.config.features)


def _next_obs(new_obs: VecEnvObs, dones: np.ndarray, infos: list[dict[str, Any]]) -> npt.NDArray[np.float32]:
    """The true next observations: SB3 VecEnvs reset done envs and keep the terminal one in infos."""
    nxt = np.array(new_obs, dtype=np.float32, copy=True)
    for i, done in enumerate(dones):
        if done and infos[i].get("terminal_observation") is not None:
            nxt[i] = infos[i]["terminal_observation"]
    return nxt


def _record(logger: Any, answer: Correction, observed: np.ndarray, corrected: np.ndarray, held: int | None = None, unsure: int | None = None) -> None:
    """Logs what the correction did; ``held`` and ``unsure`` default to ``answer``'s counts."""
    logger.record("reward_critic/changed_fraction", float(np.mean(changed(corrected, observed))))
    logger.record("reward_critic/mean_abs_change", float(np.mean(np.abs(corrected - observed))))
    # Rewards the session's margin kept although the critic's mode differed.
    logger.record("reward_critic/held_fraction", (answer.held if held is None else held) / max(1, observed.size))
    # Rewards changed although the critic found the new bin less than twice as likely (low confidence).
    logger.record("reward_critic/unsure_fraction", (answer.unsure if unsure is None else unsure) / max(1, observed.size))
    logger.record("reward_critic/rounds", answer.rounds)
    if answer.chosen_bins is not None:
        logger.record("reward_critic/chosen_bins", answer.chosen_bins)


def _record_stats(logger: Any, session: Session) -> None:
    st = session.stats()
    if st.reward_range is not None:
        logger.record("reward_critic/range_lo", st.reward_range[0])
        logger.record("reward_critic/range_hi", st.reward_range[1])
    if st.cross_entropy:
        k = st.candidates.index(st.chosen_bins) if st.chosen_bins in st.candidates else 0
        logger.record("reward_critic/cross_entropy", st.cross_entropy[k])
    if st.train_loss is not None:
        logger.record("reward_critic/train_loss", st.train_loss)


class RewardCorrectionCallback(BaseCallback):
    """Corrects each on-policy rollout as one training round (the paper's PPO flow).

    SB3 computes advantages before ``on_rollout_end``, after adding ``gamma * V(terminal)``
    to the rewards of truncated steps. So this callback records the observed rewards at
    each step, sends the finished rollout as one round, adds the correction *delta* to the
    buffer's rewards (keeping the bootstrap) and recomputes returns and advantages.

    With ``VecNormalize`` the rewards seen here are the normalised ones; prefer
    :class:`VecRewardCorrection` inside ``VecNormalize`` then.

    Pipelined (``pipelined=True``): each rollout is corrected at once by the critic the
    server has committed, trained on the rollouts before it, and the rollout then trains
    on the server while the next one is collected (:mod:`reward_critic.pipeline`); the
    loop waits only if a round outlasts a rollout. The first rollout is corrected by an
    untrained critic (GDRC passes it through). With ``merge_rounds`` it never waits: a
    rollout that ends while a round trains goes with the next rollout's round.

    Trusted anchors: a step whose ``infos[i]["trusted_reward"]`` holds env ``i``'s true
    reward sends it as trusted; the buffer then holds that true reward for the step.

    :param session: a session without ``round_size`` (one round per rollout).
    :param pipelined: train each round in the background (see above).
    :param merge_rounds: pipelined: never wait for a round (rounds may hold several rollouts).
    """

    model: OnPolicyAlgorithm  # PPO, A2C: the algorithms with a rollout buffer

    def __init__(self, session: Session, verbose: int = 0, *, pipelined: bool = False, merge_rounds: bool = False) -> None:
        super().__init__(verbose)
        if merge_rounds and not pipelined:
            raise ValueError("merge_rounds needs pipelined=True: a synchronous round is the rollout's own")
        self.session = session
        self.pipelined = pipelined
        self.merge_rounds = merge_rounds
        self._rounds: BackgroundRounds | None = None
        # Per step: obs, action features, the rewards SB3 stored, next_obs, the rewards to
        # send (a trusted step's true one) and the trusted mask.
        self._steps: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]] = []
        #: Observed and corrected rewards of the latest rollout, ``[n_steps, n_envs]``, and the
        #: server's whole answer for it.
        self.last_observed: np.ndarray | None = None
        self.last_corrected: np.ndarray | None = None
        self.last_answer: Correction | None = None

    def _on_training_start(self) -> None:
        if self.session.round_size is not None:
            raise ValueError("RewardCorrectionCallback needs a session without round_size: each rollout is one round")
        if self.pipelined and self._rounds is None:
            self._rounds = BackgroundRounds(self.session, merge=self.merge_rounds)

    def _on_training_end(self) -> None:
        if self._rounds is not None:
            self._rounds.flush()  # the last rollout's round: on the server before learn() returns

    def _on_rollout_start(self) -> None:
        self._steps = []

    def _on_step(self) -> bool:
        loc = self.locals
        n = self.training_env.num_envs
        obs = flat_obs(self.model._last_obs, n)  # the observation the action was taken in
        acts = action_features(loc["clipped_actions"], self.model.action_space)
        # Copy: SB3 adds the timeout bootstrap to this very array after this call.
        rewards = np.array(loc["rewards"], dtype=np.float32, copy=True)
        nxt = flat_obs(_next_obs(loc["new_obs"], loc["dones"], loc["infos"]), n) if _uses_next_obs(self.session) else None
        trusted, given = trusted_rewards(loc["infos"], rewards)
        self._steps.append((obs, acts, rewards, nxt, given, trusted if trusted is not None else np.zeros(n, dtype=bool)))
        return True

    def _on_rollout_end(self) -> None:
        if not self._steps:
            return
        obs = np.concatenate([s[0] for s in self._steps])
        acts = np.concatenate([s[1] for s in self._steps])
        observed = np.stack([s[2] for s in self._steps])  # [n_steps, n_envs]
        nxt = np.concatenate([s[3] for s in self._steps]) if self._steps[0][3] is not None else None
        # What is sent: the observed rewards, a trusted step's true one in its place.
        flat = np.stack([s[4] for s in self._steps]).reshape(-1)
        mask = np.stack([s[5] for s in self._steps]).reshape(-1)
        trusted = mask if mask.any() else None
        answer = self.session.correction(obs, acts, flat, next_obs=nxt, train=self._rounds is None, trusted=trusted)
        if self._rounds is not None:
            self._rounds.submit(obs=obs, actions=acts, rewards=flat, next_obs=nxt, trusted=trusted)
        self.last_answer = answer
        corrected = answer.rewards.reshape(observed.shape)
        buffer = self.model.rollout_buffer
        buffer.rewards += corrected - observed
        last_values = self.locals["values"]
        if not isinstance(last_values, th.Tensor):  # SBX keeps them as a numpy array; the buffer takes a tensor
            last_values = th.as_tensor(np.asarray(last_values))
        buffer.compute_returns_and_advantage(last_values=last_values, dones=self.locals["dones"])
        self.last_observed, self.last_corrected = observed, corrected
        _record(self.logger, answer, observed, corrected)
        _record_stats(self.logger, self.session)


class VecRewardCorrection(StepModes, VecEnvWrapper):
    """Corrects rewards step by step, for any algorithm.

    Each step's ``(obs, action, reward[, next_obs])`` goes to the session: with
    ``training`` True it trains (the session's ``round_size`` sets how often a round runs),
    and every step's rewards come back corrected by the current critic. Evaluation: set
    ``training = False``; nothing is then stored or trained. The observed rewards stay
    available from :meth:`get_original_reward` and in ``infos[i]["observed_reward"]``.

    Wrap it inside ``VecNormalize`` (``VecNormalize(VecRewardCorrection(venv, s))``).

    Trusted anchors: a step whose ``infos[i]["trusted_reward"]`` holds env ``i``'s true
    reward sends it as trusted (``Session.correct(..., trusted=)``): it comes back as
    given, and the session keeps it as an anchor.

    Pipelined (``pipelined=True``, opt-in): each step is corrected at once by the critic the
    server has committed (an inference call), and the steps go to the server for training
    from a background thread, one round (``round_size`` steps) per call
    (:mod:`reward_critic.pipeline`). A step that completes a round then no longer waits for
    it; the price is that no step is corrected by a critic trained on itself. Call
    :meth:`close` (or :meth:`flush`) to send the steps still queued.

    :param session: a session with ``round_size`` while ``training`` (pipelined: or ``chunk``).
    :param pipelined: train in the background (see above); default False, each step a
        training call that waits for the round it completes.
    :param chunk: pipelined: samples per background training call; default ``round_size``.
    :param merge_rounds: pipelined: never wait for a round; steps that come while one
        trains go with the next call (:class:`~reward_critic.pipeline.BackgroundRounds`).

    Each step also tells the server which envs' episodes ended (``terminated``) and which
    were cut by a time limit (``truncated``, from ``infos[i]["TimeLimit.truncated"]``).
    The step protocol is :class:`~reward_critic.steps.StepCorrector`'s (``self.corrector``).
    """

    def __init__(
        self,
        venv: VecEnv,
        session: Session,
        training: bool = True,
        *,
        pipelined: bool = False,
        chunk: int | None = None,
        merge_rounds: bool = False,
    ) -> None:
        super().__init__(venv)
        check_dims(session.config, venv.observation_space, venv.action_space, "VecRewardCorrection")
        if training and not pipelined and session.round_size is None:
            raise ValueError("VecRewardCorrection trains per step: create the session with round_size=...")
        self.session = session
        self.corrector = StepCorrector(
            session, training=training, pipelined=pipelined, chunk=chunk, merge_rounds=merge_rounds, hook="VecRewardCorrection"
        )
        self._actions: np.ndarray | None = None
        self._original: npt.NDArray[np.float32] | None = None

    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        self.corrector.reset(flat_obs(obs, self.num_envs))
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.array(actions, copy=True)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        new_obs, rewards, dones, infos = self.venv.step_wait()
        n = self.num_envs
        observed = np.asarray(rewards, dtype=np.float32)
        assert self._actions is not None, "step_async sets the actions before step_wait"
        trusted, given = trusted_rewards(infos, observed)
        # SB3 VecEnvs reset ended envs in the same step; a time limit says so in infos.
        truncated = np.array([bool(done) and bool(info.get("TimeLimit.truncated", False)) for done, info in zip(dones, infos)])
        corrected = self.corrector.step(
            action_features(self._actions, self.action_space),
            flat_obs(new_obs, n),
            given,
            next_obs=flat_obs(_next_obs(new_obs, dones, infos), n) if _uses_next_obs(self.session) else None,
            terminated=np.asarray(dones, dtype=bool) & ~truncated,
            truncated=truncated,
            trusted=trusted,
        )
        for i in range(n):
            infos[i]["observed_reward"] = float(observed[i])
        self._original = observed
        return new_obs, corrected.astype(np.float32), dones, infos

    def flush(self) -> None:
        """Pipelined: sends the steps still queued for training and waits for them."""
        self.corrector.flush()

    def close(self) -> None:
        try:
            self.corrector.close()
        finally:
            self.venv.close()

    def get_original_reward(self) -> npt.NDArray[np.float32]:
        """The observed rewards of the latest step."""
        if self._original is None:
            raise RuntimeError("get_original_reward() before the first step")
        # cast: numpy's stubs type copy() with typing.Self, which a Python 3.10 target lacks
        return cast(npt.NDArray[np.float32], self._original.copy())


@dataclasses.dataclass(frozen=True)
class _Labels:
    """One relabelling round: the training call's answer and the stored rows' new rewards."""

    trained: Correction
    rewards: npt.NDArray[np.float32]  # [stored, n_envs]
    held: int
    unsure: int


class ReplayRelabelCallback(BaseCallback):
    """Off-policy correction by relabelling the replay buffer.

    The callback keeps the observed reward of every stored transition. Every ``every``
    environment steps it trains one round on the most recent ``window`` stored
    transitions, then relabels every stored reward with the critic's correction of its
    observed reward. So a transition stored early is re-corrected as the critic improves
    (a reward corrected once, at insertion, stays wrong if the critic was still poor).

    Use it on an algorithm whose env has no :class:`VecRewardCorrection`; with
    ``VecNormalize``, SB3 stores the unnormalised rewards, which is what is relabelled.

    Pipelined (``pipelined=True``): the round and the relabelling run on a background
    thread while the algorithm goes on stepping and learning; the new labels are written
    into the buffer at the first step after they are ready (rows the buffer overwrote in
    the meantime keep their observed rewards until the next round). A round that falls due
    while the last still runs starts when the last is written, so the loop never waits for
    the server. ``learn()`` returns after the last round's labels are written.

    :param session: a session without ``round_size`` (each call here is one round).
    :param every: environment steps between rounds.
    :param window: transitions per training round (most recent first).
    :param relabel_batch: transitions per inference call when relabelling.
    :param verbose: 1 shows a progress bar while a large buffer is relabelled (synchronous).
    :param pipelined: train and relabel in the background (see above).
    """

    model: OffPolicyAlgorithm  # DQN, DDPG, SAC, TD3: the algorithms with a replay buffer

    def __init__(
        self, session: Session, every: int = 1000, window: int = 20_000, relabel_batch: int = 50_000, verbose: int = 0, *, pipelined: bool = False
    ) -> None:
        super().__init__(verbose)
        if session.round_size is not None:
            raise ValueError("ReplayRelabelCallback runs its own rounds: create the session without round_size")
        self.session = session
        self.every = int(every)
        self.window = int(window)
        self.relabel_batch = int(relabel_batch)
        self.pipelined = pipelined
        self._observed: npt.NDArray[np.float32] | None = None
        self._pos = 0  # replay-buffer position up to which _observed is filled
        self._buffer: ReplayBuffer | None = None  # the replay buffer _observed mirrors
        self._last_round = 0
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="reward-critic-relabel") if pipelined else None
        # The background round running: its labels, and the buffer position and step count
        # it started at.
        self._job: tuple[concurrent.futures.Future[_Labels], int, int] | None = None
        #: Rounds whose labels were written into the buffer.
        self.relabelled = 0

    def _replay_buffer(self) -> ReplayBuffer:
        b = self.model.replay_buffer
        assert b is not None, "the algorithm creates its replay buffer before learning"
        return b

    def _stored(self) -> int:
        b = self._replay_buffer()
        return b.buffer_size if b.full else b.pos

    def _on_training_start(self) -> None:
        if self._job is not None:
            # A round of a learn() that ended in an exception: its labels belong to that
            # buffer and step count, so drop them (its error too, which that learn() beat).
            self._job[0].exception()
            self._job = None
        b = self._replay_buffer()
        if self._observed is None or self._observed.shape != b.rewards.shape or self._buffer is not b:
            # A new buffer: rows already stored count as observed.
            self._observed = np.array(b.rewards, copy=True)
            self._pos = b.pos
            self._buffer = b
        else:
            # Another learn() on the same buffer: its rows were relabelled by us, so keep
            # their observed rewards and only take the rows stored since.
            self._capture_new()
        # learn(reset_num_timesteps=True) restarts the step count: rounds follow it.
        self._last_round = min(self._last_round, self.model.num_timesteps)

    def _on_training_end(self) -> None:
        if self._job is not None:
            self._write(*self._finish())  # the last round's labels are in the buffer when learn() returns

    def _capture_new(self) -> None:
        """Copies the observed rewards of rows stored since the last call. Called every
        step, and SB3 stores one row per step, so the position difference is exact."""
        b = self._replay_buffer()
        assert self._observed is not None, "_on_training_start fills _observed"
        while self._pos != b.pos:
            self._observed[self._pos] = b.rewards[self._pos]
            self._pos = (self._pos + 1) % b.buffer_size

    def _rows(self, rows: np.ndarray) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32] | None]:
        b = self._replay_buffer()
        n = len(rows) * b.n_envs
        obs = flat_obs(b.observations[rows], n)
        acts = action_features(b.actions[rows], self.model.action_space)
        nxt = None
        if _uses_next_obs(self.session):
            if b.optimize_memory_usage:
                raise ValueError("next_obs features need a replay buffer without optimize_memory_usage")
            nxt = flat_obs(b.next_observations[rows], n)
        return obs, acts, nxt

    def _on_step(self) -> bool:
        # SB3 calls on_step before it stores the current step: the buffer holds the ones before.
        self._capture_new()
        if self._job is not None and self._job[0].done():
            self._write(*self._finish())
        if self.model.num_timesteps - self._last_round < self.every or self._job is not None:
            return True
        self._last_round = self.model.num_timesteps
        b = self._replay_buffer()
        stored = self._stored()
        if stored == 0:
            return True
        assert self._observed is not None, "_on_training_start fills _observed"
        newest = (b.pos - 1) % b.buffer_size
        recent = np.arange(newest - min(self.window // b.n_envs, stored) + 1, newest + 1) % b.buffer_size
        obs, acts, nxt = self._rows(recent)
        window = (obs, acts, self._observed[recent].reshape(-1), nxt)  # copies: the loop goes on writing
        if self._pool is None:
            self._write(self._round(window, stored), b.pos, self.model.num_timesteps)
        else:
            self._job = (self._pool.submit(self._round, window, stored), b.pos, self.model.num_timesteps)
        return True

    def _round(self, window: tuple[Any, Any, Any, Any], stored: int) -> _Labels:
        """Trains one round on ``window``, then corrects the first ``stored`` rows' observed
        rewards (on the loop's thread, or pipelined on the background one)."""
        b = self._replay_buffer()
        assert self._observed is not None, "_on_training_start fills _observed"
        obs, acts, observed, nxt = window
        trained = self.session.correction(obs, acts, observed, next_obs=nxt, train=True)
        labels = np.empty((stored, b.n_envs), dtype=np.float32)
        step = max(1, self.relabel_batch // b.n_envs)
        starts = range(0, stored, step)
        held = unsure = 0
        # Relabelling a large buffer takes a while: a progress bar with verbose > 0.
        quiet = self.verbose == 0 or len(starts) < 2 or self._pool is not None
        for start in tqdm(starts, desc="relabel replay buffer", unit="batch", disable=quiet, leave=False):
            rows = np.arange(start, min(start + step, stored))
            obs, acts, nxt = self._rows(rows)
            answer = self.session.correction(obs, acts, self._observed[rows].reshape(-1), next_obs=nxt, train=False)
            held += answer.held
            unsure += answer.unsure
            labels[rows] = answer.rewards.reshape(len(rows), b.n_envs)
        return _Labels(trained, labels, held, unsure)

    def _finish(self) -> tuple[_Labels, int, int]:
        """The background round's labels (its error raised here, in the loop's thread)."""
        assert self._job is not None
        future, pos, steps = self._job
        self._job = None
        return future.result(), pos, steps

    def _write(self, labels: _Labels, pos: int, steps: int) -> None:
        """Writes a round's labels into the buffer, but not into rows stored since the round
        started at buffer position ``pos`` and step count ``steps`` (pipelined: the buffer
        may have overwritten them with new transitions)."""
        b = self._replay_buffer()
        assert self._observed is not None, "_on_training_start fills _observed"
        if self._pool is not None and (self.model.num_timesteps - steps) // b.n_envs + 1 >= b.buffer_size:
            return  # the buffer went round: every labelled row may hold a new transition
        stored = len(labels.rewards)
        keep = np.ones(stored, dtype=bool)
        newer = np.arange(pos, pos + (b.pos - pos) % b.buffer_size) % b.buffer_size  # SB3 stored these since
        keep[newer[newer < stored]] = False
        b.rewards[:stored][keep] = labels.rewards[keep]
        self.relabelled += 1
        _record(self.logger, labels.trained, self._observed[:stored], b.rewards[:stored], labels.held, labels.unsure)
        _record_stats(self.logger, self.session)

    def observed_rewards(self) -> npt.NDArray[np.float32]:
        """The observed rewards of the stored transitions (``[stored, n_envs]``)."""
        if self._observed is None:
            raise RuntimeError("observed_rewards() before training started (call learn() first)")
        self._capture_new()
        # cast: numpy's stubs type copy() with typing.Self, which a Python 3.10 target lacks
        return cast(npt.NDArray[np.float32], self._observed[: self._stored()].copy())


__all__ = ["ReplayRelabelCallback", "RewardCorrectionCallback", "VecRewardCorrection", "action_dim", "action_features"]

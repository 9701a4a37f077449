"""One run: train an SB3 agent on perturbed rewards, corrected through a reward-critic
session, then evaluate it on the true reward.

Every method, ``none`` included, goes through the server and the same hook, so a
comparison differs only in the method. The hook is the one the package recommends:
:class:`~reward_critic.sb3.RewardCorrectionCallback` (one round per rollout) for PPO,
:class:`~reward_critic.sb3.VecRewardCorrection` (streaming rounds) for DQN/DDPG, and
:class:`~reward_critic.sb3.ReplayRelabelCallback` for the relabelling methods
(``methods.RELABEL``; their ``windows`` hold the rewards as stored, before relabelling).

What a run records besides the final evaluation:
- ``episodes``: ``[timestep, true return]`` of every training episode (the learning curve;
  SB3's ``Monitor`` sits below the perturbation, so it sums true rewards);
- ``windows``: per round (rollout, or ``round_size`` steps), the reconstruction error of the
  corrected rewards against the true ones, next to the observed rewards' error, and GDRC's
  chosen ``n_o``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from reward_critic import perturb
from reward_critic.client import Client, Correction, Session
from reward_critic.sb3 import ReplayRelabelCallback, RewardCorrectionCallback, VecRewardCorrection, action_dim
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from tqdm.auto import tqdm

from . import algos, methods
from .spec import RunSpec


def _errors(true: np.ndarray, observed: np.ndarray, corrected: np.ndarray, tol: float | None) -> dict[str, float | None]:
    out: dict[str, float | None] = {
        "mae_observed": float(np.mean(np.abs(observed - true))),
        "mae_corrected": float(np.mean(np.abs(corrected - true))),
        "recovered": None,
        "observed_true": None,
    }
    if tol is not None:
        out["recovered"] = float(np.mean(np.abs(corrected - true) <= tol))
        out["observed_true"] = float(np.mean(np.abs(observed - true) <= tol))
    return out


class RunRecorder(BaseCallback):
    """Collects the learning curve and per-round reconstruction errors of a run.

    Off-policy (``rollout_hook`` None): the rewards SB3 sees are already corrected by
    ``VecRewardCorrection``; a window closes every ``window`` steps, in step with the
    session's streaming rounds. Its rewards were corrected at insert time by the critic of
    the rounds *before* it (the first window's by an untrained critic), while its
    ``rounds``/``chosen_bins`` are those after the round it triggered. On-policy: the
    corrections are those of ``rollout_hook`` at each rollout's end, by the critic just
    trained on that rollout (this callback must come after it in the ``CallbackList``).
    """

    def __init__(
        self, latest: Callable[[], Correction | None], tol: float | None, window: int, rollout_hook: RewardCorrectionCallback | None, bar: Any = None
    ) -> None:
        super().__init__()
        # latest(): the hook's latest answer from the server (rounds, chosen bins).
        self.latest, self.tol, self.window, self.rollout_hook, self.bar = latest, tol, window, rollout_hook, bar
        self.episodes: list[list[float]] = []
        self.windows: list[dict[str, Any]] = []
        self._true: list[np.ndarray] = []
        self._observed: list[np.ndarray] = []
        self._corrected: list[np.ndarray] = []
        self._pending = 0  # steps in the open window

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        rewards = np.asarray(self.locals["rewards"], dtype=np.float32)
        self._true.append(np.array([i["true_reward"] for i in infos], dtype=np.float32))
        self._observed.append(np.array([i.get("observed_reward", r) for i, r in zip(infos, rewards)], dtype=np.float32))
        if self.rollout_hook is None:
            self._corrected.append(rewards.copy())
        for info in infos:
            if "episode" in info:
                self.episodes.append([self.num_timesteps, round(float(info["episode"]["r"]), 4)])
        if self.bar is not None:
            self.bar.update(len(infos))
        self._pending += len(infos)
        if self.rollout_hook is None and self._pending >= self.window:
            self._close(np.concatenate(self._corrected))
        return True

    def _on_training_end(self) -> None:
        if self.rollout_hook is None and self._pending:  # the last, partial window
            self._close(np.concatenate(self._corrected))

    def _on_rollout_end(self) -> None:
        if self.rollout_hook is not None and self._true and self.rollout_hook.last_corrected is not None:
            # last_corrected is [n_steps, n_envs], the order the steps were collected in.
            self._close(self.rollout_hook.last_corrected.reshape(-1))

    def _close(self, corrected: np.ndarray) -> None:
        true, observed = np.concatenate(self._true), np.concatenate(self._observed)
        last = self.latest()
        self.windows.append(
            {
                "step": self.num_timesteps,
                "rounds": last.rounds if last is not None else 0,
                "chosen_bins": last.chosen_bins if last is not None else None,
                **_errors(true, observed, corrected, self.tol),
            }
        )
        self._true, self._observed, self._corrected, self._pending = [], [], [], 0


def evaluate(model: Any, env_id: str, episodes: int, seed: int) -> list[float]:
    """True returns of the deterministic policy on the clean env, one seed per episode."""
    env = gym.make(env_id)
    returns = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + 100 * seed + ep)
        done, total = False, 0.0
        while not done:
            obs, r, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
            total += float(r)
            done = terminated or truncated
        returns.append(round(total, 4))
    env.close()  # type: ignore[no-untyped-call, unused-ignore]  # untyped in gymnasium 1.2
    return returns


def resolved(spec: RunSpec) -> dict[str, Any]:
    """The settings ``spec`` leaves to defaults: the agent's hyperparameters and the session's."""
    off_policy = spec.algo in algos.OFF_POLICY
    session = methods.session_kwargs(spec, off_policy)
    if "confusion_matrix" in session:
        session["confusion_matrix"] = session["confusion_matrix"].tolist()
    return {"algo": {**algos.defaults(spec.algo, spec.env), **spec.algo_kwargs}, "session": session}


def run_key(spec: RunSpec) -> str:
    """The id of ``spec`` in a results file."""
    return spec.key(resolved(spec))


class TrueReward(gym.Wrapper[Any, Any, Any, Any]):
    """Above a perturbation: hands the agent the true reward it recorded (the ``clean``
    method), keeping the perturbation's ``info`` so the run records as every other."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        return obs, float(info["true_reward"]), terminated, truncated, info


def _wrapper(spec: RunSpec) -> Any:
    def wrap(env: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
        perturbed: gym.Env[Any, Any] = spec.perturbation.wrap(env, spec.seed)
        if spec.trusted_share > 0:
            # Its own stream, so that the checked steps do not change the perturbation's draws.
            perturbed = perturb.TrustedRewards(perturbed, spec.trusted_share, seed=10_000 + spec.seed)
        return TrueReward(perturbed) if spec.method == "clean" else perturbed

    return wrap


def run(spec: RunSpec, client: Client, progress: bool = True) -> dict[str, Any]:
    """Trains and evaluates ``spec``; the session is deleted afterwards. Returns the result record."""
    off_policy = spec.algo in algos.OFF_POLICY
    venv = make_vec_env(spec.env, n_envs=1, seed=spec.seed, wrapper_class=_wrapper(spec))
    with contextlib.ExitStack() as cleanup:
        cleanup.callback(venv.close)
        obs_shape = venv.observation_space.shape
        assert obs_shape is not None, "the paper's envs have Box observations"
        obs_dim = int(np.prod(obs_shape))
        session = client.create_session(obs_dim=obs_dim, act_dim=action_dim(venv.action_space), seed=spec.seed, **methods.session_kwargs(spec, off_policy))
        cleanup.callback(_delete_quietly, session)
        return _train_and_evaluate(spec, venv, session, off_policy, progress)


def _delete_quietly(session: Session) -> None:
    """Deletes the run's session; a failure here must not hide the run's own error."""
    try:
        session.delete()
    except Exception as e:  # noqa: BLE001
        print(f"could not delete session {session.id}: {e}", file=sys.stderr)


def _train_and_evaluate(spec: RunSpec, venv: Any, session: Session, off_policy: bool, progress: bool) -> dict[str, Any]:
    started = time.monotonic()
    hook: RewardCorrectionCallback | None = None
    relabel: ReplayRelabelCallback | None = None
    latest: Callable[[], Correction | None]
    if off_policy and spec.method in methods.RELABEL:
        relabel = ReplayRelabelCallback(session, every=methods.RELABEL_ROUNDS["every"], window=methods.RELABEL_ROUNDS["window"])
        window = methods.RELABEL_ROUNDS["every"]
        latest = lambda: None  # noqa: E731  # the relabelling callback keeps no answer
    elif off_policy:
        venv = wrapper = VecRewardCorrection(venv, session)
        window = session.round_size or methods.OFF_POLICY_STREAM["round_size"]
        latest = lambda: wrapper.last_answer  # noqa: E731
    else:
        hook = on_policy = RewardCorrectionCallback(session)
        latest = lambda: on_policy.last_answer  # noqa: E731
    model = algos.make_model(spec.algo, spec.env, venv, spec.seed, spec.algo_kwargs)
    if not off_policy:
        assert isinstance(model, OnPolicyAlgorithm), "algos other than OFF_POLICY are on-policy (PPO)"
        window = model.n_steps
    with tqdm(total=spec.steps, desc=f"{spec.env} {spec.method} s{spec.seed}", leave=False, disable=not progress, unit="step") as bar:
        recorder = RunRecorder(latest, methods.recovery_tolerance(spec), window, hook, bar)
        model.learn(total_timesteps=spec.steps, callback=CallbackList([c for c in (hook, relabel, recorder) if c is not None]))
    train_seconds = time.monotonic() - started
    returns = evaluate(model, spec.env, spec.eval_episodes, spec.seed)
    stats = session.stats()
    return {
        "key": run_key(spec),
        "spec": spec.to_dict(),
        "resolved": resolved(spec),
        "session_config": session.config.to_dict(),
        "eval_returns": returns,
        "eval_mean": float(np.mean(returns)),
        "episodes": recorder.episodes,
        "windows": recorder.windows,
        "final_stats": {"rounds": stats.rounds, "samples_seen": stats.samples_seen, "chosen_bins": stats.chosen_bins,
                        "candidates": list(stats.candidates), "votes": list(stats.votes),
                        "cross_entropy": list(stats.cross_entropy), "reward_range": stats.reward_range},
        # The session's per-round record (rc.plot.session draws it; so does the report).
        "history": [dataclasses.asdict(r) for r in session.history()],
        "train_seconds": round(train_seconds, 1),
        "finished_unix": int(time.time()),
    }

"""RLlib integration (the new API stack): a Learner connector piece that corrects the
rewards of the episodes a Learner trains on, before PPO's advantage estimation.

    session = client.create_session(obs_dim=4, act_dim=2, method="gdrc")
    config.learners(learner_connector=lambda obs_space, act_space: RewardCorrectionConnector(
        address=client.address, session_id=session.id, action_space=env.action_space))

One session serves a training run: every Learner's copy of the piece attaches to it by
id, and each Learner call is one training round on the real timesteps of its episodes.
The config lambda is shipped to remote Learner actors, so the piece holds only the
address, token and session id, and opens its channel on first use, in the process it
runs in.

Traps handled:

- PPO's Learner pipeline first adds one artificial timestep to every episode chunk
  (reward 0, truncated: `AddOneTsToEpisodesAndTruncate`), for the value bootstrap. That
  step is not a transition: it is neither sent nor changed.
- The corrected rewards are written back into the episodes, so every later piece (the
  batch's reward column, GAE's advantages and value targets) sees them.
- Off-policy algorithms sample n-step transitions from a replay buffer, whose rewards are
  sums over several steps: this piece refuses a batch that carries an ``n_step`` column
  other than 1 (correct those rewards before they enter the buffer instead).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from ray.rllib.connectors.connector_v2 import ConnectorV2

from .client import Client
from .features import action_features
from .steps import StepCorrector, StepCounters

#: Set by RLlib's AddOneTsToEpisodesAndTruncate once it appended the artificial step.
_ADDED_ONE_TS = "_added_loss_mask_for_valid_episode_ts"


class RewardCorrectionConnector(StepCounters, ConnectorV2):
    """Corrects the rewards of a Learner's episodes through a reward-critic session.

    :param address: the server's ``host:port``.
    :param session_id: the training run's session (create it once, on the driver).
    :param action_space: the env's action space (discrete actions become one-hot features).
        Required: RLlib hands a Learner connector no action space.
    :param token: the bearer token, when the server requires one.
    :param training: each call is a training round (False: correct only). ``train=`` is
        the old name, still accepted.
    :param pipelined: correct each call with the critic the server has committed and
        train its round in the background: a Learner waits for a round only when its next
        batch comes before the last round has finished. The price is that a batch is
        corrected by the rounds before it, never its own. The last round still training
        when the process exits finishes on the server (``corrector.flush()`` waits for it
        and raises its error).

    The counters (``seen``, ``changed``, ``held``, ``unsure``, ``trained``,
    ``last_answer``) are this copy's: each Learner keeps its own.
    """

    def __init__(
        self,
        input_observation_space: spaces.Space[Any] | None = None,
        input_action_space: spaces.Space[Any] | None = None,
        *,
        address: str,
        session_id: str,
        action_space: spaces.Space[Any] | None = None,
        token: str | None = None,
        training: bool = True,
        pipelined: bool = False,
        train: bool | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(input_observation_space, input_action_space, **kwargs)
        if train is not None:
            warnings.warn("RewardCorrectionConnector(train=) is now training=, as in the other hooks", DeprecationWarning, stacklevel=2)
            training = train
        self.address, self.session_id, self.token = address, session_id, token
        self._training, self.pipelined = training, pipelined
        self.critic_action_space = action_space if action_space is not None else input_action_space
        self._client: Client | None = None
        self._corrector: StepCorrector | None = None

    @property
    def training(self) -> bool:
        return self._corrector.training if self._corrector is not None else self._training

    @training.setter
    def training(self, value: bool) -> None:
        self._training = bool(value)
        if self._corrector is not None:
            self._corrector.training = self._training

    @property
    def train(self) -> bool:
        """The old name of :attr:`training`."""
        return self.training

    @train.setter
    def train(self, value: bool) -> None:
        self.training = value

    # StepCounters declares `corrector` an attribute; here it is made on first use.
    @property
    def corrector(self) -> StepCorrector:  # type: ignore[override]
        """The step corrector on the session; attaches on first use, in this process (a
        remote Learner's, too): the piece is pickled to Learner actors without a channel."""
        if self._corrector is None:
            self._client = Client(self.address, token=self.token)
            session = self._client.get_session(self.session_id)
            self._corrector = StepCorrector(
                session, training=self._training, pipelined=self.pipelined, calls_are_rounds=True, hook="RewardCorrectionConnector"
            )
        return self._corrector

    def __call__(self, *, rl_module: Any, batch: dict[str, Any], episodes: list[Any], shared_data: dict[str, Any] | None = None, **kwargs: Any) -> Any:
        n_step = batch.get("n_step")
        if n_step is not None and np.any(np.asarray(n_step) != 1):
            raise ValueError("RewardCorrectionConnector: n-step rewards are sums over steps; correct them before the replay buffer")
        artificial = 1 if (shared_data or {}).get(_ADDED_ONE_TS) else 0
        parts: list[tuple[Any, int, npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float32]]] = []
        for episode in self.single_agent_episode_iterator(episodes, agents_that_stepped_only=False):
            real = len(episode) - artificial
            if real <= 0:
                continue
            obs = np.asarray(episode.get_observations(slice(0, real)), dtype=np.float32).reshape(real, -1)
            acts = np.asarray(episode.get_actions(slice(0, real)))
            if self.critic_action_space is None:
                raise ValueError("RewardCorrectionConnector: pass action_space= (the env's; RLlib gives a Learner connector none)")
            feats = action_features(acts, self.critic_action_space)
            rewards = np.asarray(episode.get_rewards(slice(0, real)), dtype=np.float32).reshape(real)
            parts.append((episode, real, obs, feats, rewards))
        if not parts:
            return batch
        observed = np.concatenate([p[4] for p in parts])
        answer = self.corrector.correct(np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]), observed)
        at = 0
        for episode, real, *_ in parts:
            new = answer.rewards[at : at + real].astype(np.float32)
            episode.set_rewards(new_data=new if episode.is_numpy else new.tolist(), at_indices=slice(0, real))
            at += real
        return batch


__all__ = ["RewardCorrectionConnector"]

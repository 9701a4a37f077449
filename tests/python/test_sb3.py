"""Stable-Baselines3 integration on real envs (MuJoCo Hopper, CartPole) and the real server."""

import threading

import numpy as np
import pytest
import torch
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from reward_critic import perturb
from reward_critic.sb3 import ReplayRelabelCallback, RewardCorrectionCallback, VecRewardCorrection, action_dim

torch.set_num_threads(1)

DQN_KW = dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=200, train_freq=4, gradient_steps=1,
              exploration_fraction=0.16, exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[64]), seed=0)


def cartpole_flip(omega=0.3):
    return make_vec_env("CartPole-v1", n_envs=1, seed=0, wrapper_class=lambda e: perturb.FlipPerturbation(e, omega=omega))


class SnapshotCallback(RewardCorrectionCallback):
    """Snapshots the rollout buffer around the correction (SB3 flattens it for training later)."""

    def _on_rollout_end(self):
        buf = self.model.rollout_buffer
        self.before = buf.rewards.copy()
        super()._on_rollout_end()
        self.after = {k: getattr(buf, k).copy() for k in ("rewards", "advantages", "returns", "values", "episode_starts")}
        self.answer = self.last_answer.rewards.reshape(self.before.shape)
        values = self.locals["values"]  # a torch tensor under SB3, a numpy array under SBX
        self.last_values = (values.cpu().numpy() if torch.is_tensor(values) else np.asarray(values)).reshape(-1)
        self.dones = self.locals["dones"].astype(np.float32)


def gae(rewards, values, episode_starts, last_values, dones, gamma, lam):
    adv = np.zeros_like(rewards)
    last = 0.0
    for t in reversed(range(len(rewards))):
        non_terminal = 1.0 - (dones if t == len(rewards) - 1 else episode_starts[t + 1])
        next_v = last_values if t == len(rewards) - 1 else values[t + 1]
        delta = rewards[t] + gamma * next_v * non_terminal - values[t]
        last = delta + gamma * lam * non_terminal * last
        adv[t] = last
    return adv


def test_ppo_hopper_rollouts_are_corrected_before_the_update(client):
    venv = make_vec_env("Hopper-v5", n_envs=2, seed=0, wrapper_class=lambda e: perturb.GCMPerturbation(e, n_bins=10, omega=0.3, seed=1))
    session = client.create_session(obs_dim=11, act_dim=action_dim(venv.action_space), method="gdrc", hidden=(64, 64), train_steps=10)
    cb = SnapshotCallback(session)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=2, gamma=0.99, gae_lambda=0.97, seed=0)
    model.learn(total_timesteps=2048, callback=cb)
    assert session.stats().rounds == 2 and session.stats().samples_seen == 2048

    buf = cb.after
    assert np.array_equal(cb.last_corrected, cb.answer), "the server's corrections of the last rollout"
    # The delta went in, so SB3's timeout bootstrap (in `before`) survives.
    assert np.allclose(buf["rewards"], cb.before + cb.answer - cb.last_observed, atol=1e-5)
    assert not np.allclose(buf["rewards"], cb.before), "the critic changed some rewards"
    # Returns and advantages were recomputed from the corrected rewards.
    adv = gae(buf["rewards"], buf["values"], buf["episode_starts"], cb.last_values, cb.dones, model.gamma, model.gae_lambda)
    assert np.allclose(buf["advantages"], adv, atol=1e-4)
    assert np.allclose(buf["returns"], buf["advantages"] + buf["values"], atol=1e-5)


class StaleCheck(RewardCorrectionCallback):
    """Pipelined: before each correction, asks the server (inference) what the committed
    critic says of the rollout, which the pipelined hook must have used."""

    def __init__(self, session):
        super().__init__(session, pipelined=True)
        self.expected, self.rounds_before, self.given = [], [], []

    def _on_rollout_end(self):
        if self._rounds is not None:
            self._rounds.wait()  # the previous rollout's round has committed (the hook waits too, later)
        obs = np.concatenate([s[0] for s in self._steps])
        acts = np.concatenate([s[1] for s in self._steps])
        observed = np.stack([s[2] for s in self._steps]).reshape(-1)
        self.rounds_before.append(self.session.stats().rounds)
        self.expected.append(self.session.correct(obs, acts, observed, train=False))
        super()._on_rollout_end()
        self.given.append(self.last_corrected.reshape(-1).copy())


def test_pipelined_ppo_corrects_with_the_committed_critic_and_trains_every_rollout(client):
    venv = make_vec_env("Hopper-v5", n_envs=2, seed=0, wrapper_class=lambda e: perturb.GCMPerturbation(e, n_bins=10, omega=0.3, seed=1))
    session = client.create_session(obs_dim=11, act_dim=action_dim(venv.action_space), method="drc", n_bins=10, reward_range=(0.5, 6.5),
                                    hidden=(64, 64), train_steps=10)
    cb = StaleCheck(session)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=2, seed=0)
    model.learn(total_timesteps=3072, callback=cb)
    # learn() returns after the last rollout's round: every rollout trained, once.
    assert session.stats().rounds == 3 and session.stats().samples_seen == 3072
    assert cb.rounds_before == [0, 1, 2], "each rollout is corrected by the rounds before it"
    for expected, given in zip(cb.expected, cb.given):
        assert np.array_equal(expected, given)
    assert not np.array_equal(cb.given[-1], cb.last_observed.reshape(-1)), "the trained critic moved rewards"


class Record(BaseCallback):
    """Records what the agent is given each step (after VecRewardCorrection) and the truth."""

    def __init__(self):
        super().__init__()
        self.given, self.true, self.observed = [], [], []

    def _on_step(self):
        self.given.append(float(self.locals["rewards"][0]))
        self.true.append(self.locals["infos"][0]["true_reward"])
        self.observed.append(self.locals["infos"][0].get("observed_reward", np.nan))
        return True


def test_dqn_cartpole_flip_through_the_vec_wrapper(client):
    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(64, 64), round_size=500)
    venv = VecRewardCorrection(cartpole_flip(), session)
    rec = Record()
    model = DQN("MlpPolicy", venv, **DQN_KW)
    model.learn(total_timesteps=3000, callback=rec)
    given, true, observed = (np.array(v[500:]) for v in (rec.given, rec.true, rec.observed))  # after the first round
    assert session.stats().rounds == 6
    assert np.mean(given == true) > 0.97 and np.mean(observed == true) < 0.8, (np.mean(given == true), np.mean(observed == true))
    # The replay buffer holds exactly what the wrapper returned (the server's answers).
    stored = model.replay_buffer.rewards[: model.replay_buffer.pos, 0]
    assert np.array_equal(stored, np.array(rec.given[: len(stored)], dtype=np.float32))
    assert np.array_equal(venv.get_original_reward(), np.array([rec.observed[-1]], dtype=np.float32))
    # The wrapper's counters: every step seen, the changes it made, and how many were low-confidence.
    assert venv.seen == len(rec.given)
    assert venv.changed == int(np.count_nonzero(np.array(rec.given) != np.array(rec.observed)))
    assert venv.held == 0 and 0 <= venv.unsure < venv.changed

    venv.training = False  # evaluation: nothing trains or is stored
    rounds = session.stats().rounds
    obs = venv.reset()
    for _ in range(100):
        obs, *_ = venv.step(model.predict(obs, deterministic=True)[0])
    st = session.stats()
    assert st.rounds == rounds and st.pending_samples == session.stats().pending_samples


def test_pipelined_vec_wrapper_trains_in_the_background_and_corrects_with_the_committed_critic(client):
    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(64, 64), round_size=500)
    venv = VecRewardCorrection(cartpole_flip(), session, pipelined=True)
    calls = []
    real = session.correction
    session.correction = lambda *a, **kw: calls.append(kw.get("train", a[4] if len(a) > 4 else True)) or real(*a, **kw)
    rec = Record()
    model = DQN("MlpPolicy", venv, **DQN_KW)
    model.learn(total_timesteps=3000, callback=rec)
    venv.flush()
    # Every step was an inference call; training went as background calls of one round each.
    st = session.stats()
    assert st.rounds == 6 and st.samples_seen == 3000 and venv.trained == 3000
    assert calls.count(False) == 3000 and calls.count(True) == 6, (calls.count(False), calls.count(True))
    given, true, observed = (np.array(v[1500:]) for v in (rec.given, rec.true, rec.observed))  # the critic has trained
    assert np.mean(given == true) > 0.95 and np.mean(observed == true) < 0.8, (np.mean(given == true), np.mean(observed == true))
    stored = model.replay_buffer.rewards[: model.replay_buffer.pos, 0]
    assert np.array_equal(stored, np.array(rec.given[: len(stored)], dtype=np.float32))
    venv.close()


def test_replay_relabelling_dqn_cartpole(client):
    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(64, 64))
    cb = ReplayRelabelCallback(session, every=1000, window=4000)
    rec = Record()
    model = DQN("MlpPolicy", cartpole_flip(), **DQN_KW)
    model.learn(total_timesteps=3001, callback=[rec, cb])
    assert session.stats().rounds == 3
    b = model.replay_buffer
    n = b.pos
    stored = b.rewards[:n, 0]
    true = np.array(rec.true[:n], dtype=np.float32)
    observed = cb.observed_rewards()[:, 0]
    assert np.array_equal(observed, np.array(rec.given[:n], dtype=np.float32)), "the observed rewards are kept"
    # The last round ran at step 3000, when rows 0..2998 were stored: all relabelled.
    relabelled = stored[:2999]
    assert np.mean(relabelled == true[:2999]) > 0.97 and np.mean(observed[:2999] == true[:2999]) < 0.8
    with pytest.raises(ValueError, match="round_size"):
        ReplayRelabelCallback(client.create_session(obs_dim=4, act_dim=2, round_size=10))


def test_replay_relabelling_across_learn_calls_keeps_the_observed_rewards(client):
    """Issue 15, defect 1: a second learn() took the relabelled buffer for observed rewards
    (the critic then trained on its own output), and after reset_num_timesteps=True no
    round ran until the step count passed the old one."""
    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(32,))
    cb = ReplayRelabelCallback(session, every=500, window=2000)
    rec = Record()
    model = DQN("MlpPolicy", cartpole_flip(), **DQN_KW)
    model.learn(total_timesteps=1001, callback=[rec, cb])
    assert session.stats().rounds == 2
    model.learn(total_timesteps=1001, callback=[rec, cb], reset_num_timesteps=True)
    assert session.stats().rounds == 4, "rounds follow the restarted step count"
    n = model.replay_buffer.pos
    observed = cb.observed_rewards()[:n, 0]
    # What the env gave (flips included) for every stored row, from both learn() calls.
    assert np.array_equal(observed, np.array(rec.given[:n], dtype=np.float32))
    assert np.mean(observed == -1.0) > 0.2, "the flips are still in the observed rewards"
    session.delete()


def test_pipelined_replay_relabelling_trains_in_the_background_and_writes_every_round(client):
    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(64, 64))
    cb = ReplayRelabelCallback(session, every=1000, window=4000, pipelined=True)
    training_threads = []
    real = session.correction

    def recording(*a, **kw):
        if kw.get("train"):
            training_threads.append(threading.current_thread().name)
        return real(*a, **kw)

    session.correction = recording
    rec = Record()
    model = DQN("MlpPolicy", cartpole_flip(), **DQN_KW)
    model.learn(total_timesteps=3001, callback=[rec, cb])
    rounds = session.stats().rounds
    # A round due while the last runs waits for it: 3 are due (steps 1000, 2000, 3000).
    assert 2 <= rounds <= 3 and cb.relabelled == rounds == len(training_threads)
    assert all(name.startswith("reward-critic-relabel") for name in training_threads), training_threads
    b = model.replay_buffer
    n = b.pos
    true = np.array(rec.true[:n], dtype=np.float32)
    observed = cb.observed_rewards()[:, 0]
    assert np.array_equal(observed, np.array(rec.given[:n], dtype=np.float32)), "the observed rewards are kept"
    # The rows stored before the second round started were all relabelled by a trained critic.
    stored = b.rewards[:1999, 0]
    assert np.mean(stored == true[:1999]) > 0.97 and np.mean(observed[:1999] == true[:1999]) < 0.8
    # Rows stored after the last round started keep what the env gave, until the next round.
    assert np.array_equal(b.rewards[3000:n, 0], observed[3000:n])


def test_the_vec_wrapper_tells_the_server_which_episodes_ended_and_how(client):
    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(32,), round_size=200)
    flags = []
    real = session.correction
    session.correction = lambda *a, **kw: flags.append((kw["terminated"], kw["truncated"])) or real(*a, **kw)
    # A 30-step time limit: episodes end by truncation as well as by the pole falling.
    venv = VecRewardCorrection(make_vec_env("CartPole-v1", n_envs=2, seed=0, env_kwargs={"max_episode_steps": 30}), session)
    venv.reset()
    ended = []
    for _ in range(300):
        _, _, dones, infos = venv.step(np.random.default_rng(len(ended)).integers(0, 2, size=2))
        ended.append([(bool(d) and not i.get("TimeLimit.truncated", False), bool(d) and i.get("TimeLimit.truncated", False)) for d, i in zip(dones, infos)])
    sent = [(list(t), list(u)) for t, u in flags]
    assert sent == [([e[0][0], e[1][0]], [e[0][1], e[1][1]]) for e in ended]
    terminated = sum(t for s in sent for t in s[0])
    truncated = sum(u for s in sent for u in s[1])
    assert terminated > 0 and truncated > 0, (terminated, truncated)
    venv.close()

"""Trusted anchors against the real server: ``trusted=`` on the client, the stream and
the hooks (``info["trusted_reward"]``), what the session reports, and a confusion row whose
mode is wrong decoded right once a few rewards are trusted."""

import gymnasium as gym
import numpy as np
import pytest
from conftest import wait_for_first_round
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.vec_env import DummyVecEnv

import reward_critic as rc
from reward_critic import perturb
from reward_critic.sb3 import VecRewardCorrection
from reward_critic.vector import VectorRewardCorrection

N_BINS, WRONG, TO = 6, 2, 5


class KeyedTask:
    """48 fixed feature vectors, each with a true reward on the bin centres of [0, 6); the
    observed bin drawn from a matrix that keeps 0.6 on the diagonal, except row ``WRONG``,
    which keeps 0.25 and sends 0.55 to bin ``TO`` (its mode is wrong)."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.keys = self.rng.uniform(-1, 1, size=(48, 4)).astype(np.float32)
        self.bins = np.arange(48) % N_BINS
        m = np.full((N_BINS, N_BINS), 0.08)
        np.fill_diagonal(m, 0.6)
        m[WRONG] = 0.05
        m[WRONG, WRONG], m[WRONG, TO] = 0.25, 0.55
        self.matrix = m

    def draw(self, rows):
        k = self.rng.integers(0, len(self.keys), size=rows)
        true_bins = self.bins[k]
        observed_bins = np.array([self.rng.choice(N_BINS, p=self.matrix[b]) for b in true_bins])
        return self.keys[k, :3], self.keys[k, 3:], (true_bins + 0.5).astype(np.float32), (observed_bins + 0.5).astype(np.float32)


def drc(client, **kw):
    return client.create_session(obs_dim=3, act_dim=1, method="drc", n_bins=N_BINS, reward_range=(0.0, 6.0), hidden=[64, 64], lr=3e-3, seed=1, **kw)


def train(session, task, share, rounds=8, rows=2000):
    for _ in range(rounds):
        obs, act, true, observed = task.draw(rows)
        trusted = task.rng.random(rows) < share
        given = np.where(trusted, true, observed)
        out = session.correction(obs, act, given, trusted=trusted if share > 0 else None)
        assert out.trusted == int(trusted.sum())
        np.testing.assert_array_equal(out.rewards[trusted], given[trusted], "trusted rewards come back as given")


def test_anchors_decode_a_row_whose_mode_is_wrong(client):
    right = {}
    for share in (0.0, 0.03):
        task = KeyedTask(seed=5)
        s = drc(client)
        train(s, task, share)
        obs, act, true, observed = task.draw(3000)
        corrected = s.correct(obs, act, observed, train=False)
        row = true == WRONG + 0.5
        right[share] = float(np.mean(np.abs(corrected[row] - true[row]) < 0.25))
        stats = s.stats()
        if share:
            assert stats.anchors == sum(stats.anchors_per_bin) > 0
            assert stats.anchor_matrix.shape == (N_BINS, N_BINS)
            assert int(np.argmax(stats.anchor_matrix[WRONG])) == TO, "the estimated row peaks where the true one does"
            assert s.history()[-1].anchors == stats.anchors
        else:
            assert stats.anchors == 0 and stats.anchor_matrix is None
    assert right[0.0] < 0.2, right
    assert right[0.03] > 0.8, right


def test_trusted_flags_are_checked_and_kept_across_a_kill(tmp_path):
    from conftest import Server

    server = Server(tmp_path, "--max-batch-samples", "50000")
    try:
        with rc.Client(server.address) as c:
            s = c.create_session(obs_dim=3, act_dim=1, method="gdrc", round_size=1000, seed=2, hidden=[32])
            task = KeyedTask(seed=6)
            obs, act, true, observed = task.draw(600)
            with pytest.raises(rc.InvalidArgument, match="trusted"):
                s.correct(obs, act, observed, trusted=np.ones(599, dtype=bool))
            trusted = np.arange(600) % 10 == 0
            # Short of a round: the samples wait in the buffer (and the sample log) with their flags.
            with s.stream() as stream:
                out = stream.correct(obs, act, np.where(trusted, true, observed), trusted=trusted)
            np.testing.assert_array_equal(out[trusted], true[trusted])
            sid = s.id
        # SIGKILL: nothing is saved on the way down, so the buffered flags come back from the sample log.
        server.proc.kill()
        server.proc.wait(timeout=30)
        server.start()
        with rc.Client(server.address) as c:
            s = c.get_session(sid)
            assert s.stats().pending_samples == 600
            obs2, act2, true2, observed2 = task.draw(600)
            s.correct(obs2, act2, observed2)  # completes the round
            assert s.stats().anchors == int(trusted.sum()), "the buffered anchors survived the restart"
    finally:
        server.stop()


class TrustedVecEnvFactory:
    """CartPole with 30% of rewards flipped and 5% of steps checked (``trusted_reward``)."""

    @staticmethod
    def make(i):
        return perturb.TrustedRewards(perturb.FlipPerturbation(gym.make("CartPole-v1"), omega=0.3, seed=i), share=0.05, seed=100 + i)


def cartpole_drc(client, **kw):
    return client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0), round_size=500, hidden=[32], seed=1, **kw)


def test_sb3_wrapper_sends_trusted_rewards_as_anchors(client):
    session = cartpole_drc(client)
    venv = VecRewardCorrection(DummyVecEnv([lambda i=i: TrustedVecEnvFactory.make(i) for i in range(2)]), session)
    venv.reset()
    checked = 0
    rng = np.random.default_rng(0)
    for _ in range(500):  # 1000 samples: two whole rounds, so every anchor was trained with
        _, rewards, _, infos = venv.step(rng.integers(0, 2, size=2))
        for i, info in enumerate(infos):
            if "trusted_reward" in info:
                checked += 1
                assert rewards[i] == info["trusted_reward"], "a trusted step returns its true reward"
    assert checked > 20
    assert venv.last_answer is not None
    assert session.stats().anchors == checked


@pytest.mark.parametrize("pipelined", [True, False])
def test_vector_wrapper_sends_trusted_rewards_as_anchors(client, pipelined):
    session = cartpole_drc(client)
    env = SyncVectorEnv([lambda i=i: TrustedVecEnvFactory.make(i) for i in range(4)], autoreset_mode=AutoresetMode.SAME_STEP)
    wrapped = VectorRewardCorrection(env, session, pipelined=pipelined)
    wrapped.reset(seed=0)
    rng = np.random.default_rng(1)
    checked, waited = 0, False
    for _ in range(500):  # 2000 transitions (SAME_STEP: every row is one): four whole rounds
        _, rewards, _, _, infos = wrapped.step(rng.integers(0, 2, size=4))
        if "trusted_reward" in infos:
            mask = infos["_trusted_reward"]
            checked += int(mask.sum())
            np.testing.assert_array_equal(rewards[mask], infos["trusted_reward"][mask])
        if not waited and wrapped.trained >= 500:
            wait_for_first_round(session)
            waited = True
    wrapped.flush()
    wrapped.close()
    assert checked > 20
    assert session.stats().anchors == checked


@pytest.mark.parametrize("pipelined", [False, True])
def test_ppo_callback_sends_trusted_rewards_as_anchors(client, pipelined):
    from stable_baselines3 import PPO

    from reward_critic.sb3 import RewardCorrectionCallback

    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0), hidden=[32], seed=1)
    venv = DummyVecEnv([lambda i=i: TrustedVecEnvFactory.make(i) for i in range(2)])
    callback = RewardCorrectionCallback(session, pipelined=pipelined)
    PPO("MlpPolicy", venv, n_steps=256, n_epochs=1, seed=0).learn(1024, callback=callback)  # two rollouts of 512
    given = np.stack([s[4] for s in callback._steps])
    mask = np.stack([s[5] for s in callback._steps])
    assert mask.sum() > 5
    np.testing.assert_array_equal(callback.last_corrected[mask], given[mask], "a trusted step keeps its true reward in the buffer")
    assert session.stats().anchors >= int(mask.sum()), "the last rollout's anchors were kept (and the first's)"

"""The TorchRL transform against the real server: in a TransformedEnv (synchronous and
pipelined) and on a replay buffer, with perturbed CartPole rewards checked against the
true ones and against the session's counters."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import wait_for_first_round
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import GymWrapper, TransformedEnv
from torchrl.envs.gym_like import default_info_dict_reader

from reward_critic import perturb
from reward_critic.torchrl import RewardCorrection

STEPS = 3000


class TrueRewardAsArray(gym.Wrapper):
    """TorchRL's info reader takes numpy values: the perturbation's true reward as one."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "true_reward": np.asarray(info["true_reward"], dtype=np.float32)}


def flip_env(seed=0):
    env = GymWrapper(TrueRewardAsArray(perturb.FlipPerturbation(gym.make("CartPole-v1"), omega=0.3, seed=seed)))
    env.set_info_dict_reader(default_info_dict_reader(["true_reward"]))
    env.set_seed(seed)
    return env


def drc_session(client):
    return client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0),
                                 round_size=1000, replay=4000, hidden=[64, 64], seed=1)


@pytest.mark.parametrize("pipelined", [False, True])
def test_in_an_env_every_step_is_corrected_and_trained_on(client, pipelined):
    session = drc_session(client)
    transform = RewardCorrection(session, pipelined=pipelined)
    env = TransformedEnv(flip_env(), transform)
    torch.manual_seed(0)
    waited = []

    def after_step(_env, _td):  # the steps judged below come after the first round
        if not waited and transform.trained >= 1000:
            wait_for_first_round(session)
            waited.append(True)

    td = env.rollout(STEPS, break_when_any_done=False, callback=after_step)  # random actions; resets inside
    assert waited
    transform.flush()
    given = td["next", "reward"].reshape(-1).numpy()
    true = td["next", "true_reward"].reshape(-1).numpy()
    assert transform.seen == STEPS == transform.trained
    st = session.stats()
    assert st.samples_seen + st.pending_samples == STEPS and st.rounds == 3
    late = slice(STEPS // 2, None)
    assert np.mean(given[late] == true[late]) > 0.95
    assert 0.15 * STEPS < transform.changed < 0.45 * STEPS, "about the flipped 30% were moved back"
    transform.close()


def test_on_a_replay_buffer_extend_trains_and_sample_corrects(client):
    session = drc_session(client)
    torch.manual_seed(0)
    data = flip_env(1).rollout(STEPS, break_when_any_done=False)
    observed = data["next", "reward"].reshape(-1).numpy()
    true = data["next", "true_reward"].reshape(-1).numpy()
    assert np.mean(observed == true) < 0.8
    transform = RewardCorrection(session)
    rb = ReplayBuffer(storage=LazyTensorStorage(STEPS))
    rb.append_transform(transform)
    rb.extend(data)
    transform.flush()
    st = session.stats()
    assert st.samples_seen + st.pending_samples == STEPS and st.rounds == 3
    batch = rb.sample(1024)
    got, kept, truth = (batch[k].reshape(-1).numpy() for k in (("next", "reward"), ("next", "observed_reward"), ("next", "true_reward")))
    assert np.mean(got == truth) > 0.95 and np.mean(kept == truth) < 0.8
    stored = rb.storage[:]["next", "reward"].reshape(-1).numpy()
    assert np.array_equal(stored, observed), "the buffer keeps the observed rewards"
    transform.close()


def test_training_needs_rounds(client):
    no_rounds = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0))
    for pipelined in (True, False):  # refused at construction either way, not at the first step
        with pytest.raises(ValueError, match="round_size"):
            RewardCorrection(no_rounds, pipelined=pipelined)
    RewardCorrection(no_rounds, training=False)  # correcting only needs no rounds
    # chunk= sizes background calls; stepping synchronously would make every step a round.
    env = TransformedEnv(flip_env(), RewardCorrection(no_rounds, pipelined=False, chunk=500))
    with pytest.raises(ValueError, match="pipelined=False sends every step"):
        env.rollout(5)
    assert no_rounds.stats().rounds == 0


def test_the_docs_example_runs_as_written(tmp_path):
    import os
    import re
    import subprocess
    import sys

    from conftest import REPO, server_bin

    text = (REPO / "docs" / "torchrl.md").read_text()
    block = re.search(r"<!-- example -->\n```python\n(.*?)```", text, re.S)
    assert block and len(block.group(1).splitlines()) <= 30, "a complete example under 30 lines"
    script = tmp_path / "example.py"
    script.write_text(block.group(1))
    env = {**os.environ, "REWARD_CRITIC_SERVER_BIN": server_bin()}
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    m = re.search(r"rewards right: (\d+)% observed, (\d+)% corrected", run.stdout)
    assert m, run.stdout
    assert int(m.group(1)) < 80 and int(m.group(2)) >= 95, run.stdout

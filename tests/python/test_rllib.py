"""The RLlib Learner connector on a local Ray cluster (2 CPUs, 2 remote env runners), PPO on
CartPole whose +1 rewards are flipped to -1 with probability 0.3, against the real server:
the rewards that reach PPO's loss are the corrected ones, and the session saw exactly the
timesteps the runners sampled (PPO's artificial bootstrap step never counted)."""

import sys

import gymnasium as gym
import numpy as np
import pytest
import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner
from ray.rllib.core.columns import Columns
from ray.tune.registry import register_env

from reward_critic import perturb
from reward_critic.rllib import RewardCorrectionConnector

#: Rewards of the loss's batches, recorded in this process (the Learner is local).
LOSS_REWARDS = []
ITERATIONS = 3
BATCH = 2000


class RecordingLearner(PPOTorchLearner):
    """PPO's Learner, recording the rewards its loss is computed from (real timesteps only)."""

    def compute_loss_for_module(self, *, module_id, config, batch, fwd_out):
        rewards = batch[Columns.REWARDS]
        if Columns.LOSS_MASK in batch:
            rewards = rewards[batch[Columns.LOSS_MASK]]
        LOSS_REWARDS.append(rewards.detach().cpu().numpy().copy())
        return super().compute_loss_for_module(module_id=module_id, config=config, batch=batch, fwd_out=fwd_out)


def flipped_cartpole(_config):
    return perturb.FlipPerturbation(gym.make("CartPole-v1"), omega=0.3, seed=None)


def test_the_docs_example_runs_as_written(tmp_path):
    # First in this file: it starts its own Ray cluster before the fixture's.
    import os
    import re
    import subprocess

    from conftest import REPO, server_bin

    text = (REPO / "docs" / "rllib.md").read_text()
    block = re.search(r"<!-- example -->\n```python\n(.*?)```", text, re.S)
    assert block and len(block.group(1).splitlines()) <= 30, "a complete example under 30 lines"
    script = tmp_path / "example.py"
    script.write_text(block.group(1))
    env = {**os.environ, "REWARD_CRITIC_SERVER_BIN": server_bin()}
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    m = re.search(r"(\d+) of (\d+) sampled steps trained the critic, in (\d+) rounds", run.stdout)
    assert m, run.stdout
    assert m.group(1) == m.group(2) and int(m.group(3)) == 2, run.stdout


@pytest.fixture(scope="module")
def ray_cluster():
    # The runners unpickle the env creator: by value, since this test module is not importable there.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    register_env("flipped-cartpole", flipped_cartpole)
    yield
    ray.shutdown()


def test_ppo_learns_from_corrected_rewards_sampled_by_two_runners(ray_cluster, client, server):
    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0), hidden=[64, 64], seed=0)
    address, session_id = server.address, session.id  # the lambda below runs in the Learner's process
    config = (
        PPOConfig()
        .environment("flipped-cartpole")
        .env_runners(num_env_runners=2, num_envs_per_env_runner=1, rollout_fragment_length=BATCH // 2)
        .learners(
            num_learners=0,
            learner_class=RecordingLearner,
            learner_connector=lambda obs_space, act_space: RewardCorrectionConnector(
                address=address, session_id=session_id, action_space=gym.spaces.Discrete(2)
            ),
        )
        .training(train_batch_size_per_learner=BATCH, minibatch_size=500, num_epochs=1)
        .debugging(seed=0)
    )
    algo = config.build_algo()
    try:
        sampled = 0
        for _ in range(ITERATIONS):
            result = algo.train()
        sampled = result["env_runners"]["num_env_steps_sampled_lifetime"]
    finally:
        algo.stop()
    st = session.stats()
    # Every sampled step, and nothing else (not PPO's appended bootstrap steps), trained the critic.
    assert st.samples_seen == sampled and st.rounds == ITERATIONS, (st.samples_seen, sampled, st.rounds)
    assert sampled >= ITERATIONS * BATCH
    # The rewards of the loss: after the first round, the flips are undone (the true reward is +1).
    first, later = LOSS_REWARDS[0], np.concatenate(LOSS_REWARDS[1:])
    assert set(np.unique(later)) <= {-1.0, 1.0}
    assert np.mean(later == 1.0) > 0.95, np.mean(later == 1.0)
    assert np.mean(first == 1.0) > 0.95, "the first round corrects its own batch (synchronous)"


def test_n_step_batches_are_refused():
    piece = RewardCorrectionConnector(address="127.0.0.1:1", session_id="unused")
    with pytest.raises(ValueError, match="n-step"):
        piece(rl_module=None, batch={"n_step": np.array([3, 3])}, episodes=[], shared_data={})


@pytest.mark.parametrize("pipelined", [False, True])
def test_the_connector_corrects_episodes_and_pipelined_trains_them_in_the_background(client, pipelined):
    """The piece on its own, on RLlib's episodes (no cluster): synchronous, each call is a
    round that corrects its own batch; pipelined, each call is corrected by the rounds
    before it, and its round trains on a background thread."""
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0), hidden=(64, 64))
    piece = RewardCorrectionConnector(address=client.address, session_id=session.id, action_space=gym.spaces.Discrete(2), pipelined=pipelined)
    rng = np.random.default_rng(0)

    def episodes(n=4, steps=250):
        out, truth = [], []
        for _ in range(n):
            obs = rng.normal(size=(steps + 1, 4)).astype(np.float32)
            actions = rng.integers(0, 2, size=steps)
            true = np.where(obs[:-1, 0] > 0, 1.0, -1.0).astype(np.float32)  # a reward the state decides
            flipped = np.where(rng.random(steps) < 0.2, -true, true)
            out.append(SingleAgentEpisode(observations=list(obs), actions=list(actions), rewards=list(flipped), len_lookback_buffer=0))
            truth.append(true)
        return out, np.concatenate(truth)

    right = []
    for _ in range(3):
        eps, truth = episodes()
        piece(rl_module=None, batch={}, episodes=eps, shared_data={})
        corrected = np.concatenate([np.asarray(e.get_rewards()) for e in eps])
        right.append(np.mean(corrected == truth))
    piece.corrector.flush()
    assert session.stats().rounds == 3 and piece.seen == piece.trained == 3000 and piece.training
    assert piece.last_answer is not None and piece.last_answer.trained is not pipelined
    if pipelined:
        assert right[0] < 0.9, "the first batch meets an untrained critic"
    else:
        assert right[0] > 0.95, "a synchronous round corrects its own batch"
    assert right[-1] > 0.95, right


def test_a_correcting_only_connector_works_on_a_session_that_trains_in_rounds(client):
    """A Learner that only corrects may share a session another hook trains in rounds."""
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0), round_size=500)
    piece = RewardCorrectionConnector(address=client.address, session_id=session.id, action_space=gym.spaces.Discrete(2), training=False)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(101, 4)).astype(np.float32)
    episode = SingleAgentEpisode(observations=list(obs), actions=list(rng.integers(0, 2, size=100)), rewards=[1.0] * 100, len_lookback_buffer=0)
    piece(rl_module=None, batch={}, episodes=[episode], shared_data={})
    assert piece.seen == 100 and piece.trained == 0 and session.stats().samples_seen == 0
    piece.train = True  # the old name still switches it
    assert piece.training and piece.corrector.training

"""The gymnasium vector wrapper against the real server: both autoreset modes, which rows
are transitions, next_obs at an episode's end, pipelined and synchronous training, and the
counters against the session's."""

import gymnasium as gym
import numpy as np
import pytest
from conftest import wait_for_first_round
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from reward_critic import perturb
from reward_critic.vector import VectorRewardCorrection

N_ENVS = 4
STEPS = 800  # vector steps: 3200 rows, three rounds of 1000


def make_env(mode):
    fns = [lambda i=i: perturb.FlipPerturbation(gym.make("CartPole-v1"), omega=0.3, seed=i) for i in range(N_ENVS)]
    return SyncVectorEnv(fns, autoreset_mode=mode)


def drc_session(client, **kw):
    return client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0),
                                 round_size=1000, replay=4000, hidden=[64, 64], seed=1, **kw)


class Spy:
    """Records what the wrapper sends (the real call still goes to the server)."""

    def __init__(self, session):
        self.calls, self._correction = [], session.correction
        session.correction = self

    def __call__(self, obs, actions, rewards, next_obs=None, train=True, **kw):
        self.calls.append({"obs": np.array(obs), "rewards": np.array(rewards), "next_obs": None if next_obs is None else np.array(next_obs), "train": train})
        return self._correction(obs, actions, rewards, next_obs, train, **kw)


def run(env, wrapped, steps=STEPS, seed=0):
    """Steps ``wrapped`` with random actions, waiting for the first round once its samples
    are sent (a pipelined one could still be training when the judged steps come)."""
    rng = np.random.default_rng(seed)
    obs, _ = wrapped.reset(seed=seed)
    log = []
    waited = False
    for _ in range(steps):
        actions = rng.integers(0, 2, size=N_ENVS)
        obs, rewards, term, trunc, infos = wrapped.step(actions)
        log.append({"obs": obs, "rewards": rewards, "ended": term | trunc, "infos": infos})
        if not waited and wrapped.trained >= 1000:
            wait_for_first_round(wrapped.session)
            waited = True
    wrapped.flush()
    return log


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("pipelined", [True, False])
def test_corrects_every_transition_and_only_transitions(client, mode, pipelined):
    env = make_env(mode)
    session = drc_session(client)
    wrapped = VectorRewardCorrection(env, session, pipelined=pipelined)
    spy = Spy(session)
    log = run(env, wrapped)
    ended = np.array([s["ended"] for s in log])
    # NEXT_STEP: the step after an episode's end is a reset, not a transition.
    resets = np.zeros_like(ended)
    if mode == AutoresetMode.NEXT_STEP:
        resets[1:] = ended[:-1]
    transitions = int((~resets).sum())
    assert ended.sum() > 50, "random CartPole episodes end often"
    assert wrapped.seen == transitions == wrapped.trained
    st = session.stats()  # trained in rounds, and received toward the next
    assert st.samples_seen + st.pending_samples == transitions and st.rounds == 3, "every transition reached the server once"
    rewards = np.array([s["rewards"] for s in log])
    observed = np.array([s["infos"]["observed_reward"] for s in log])
    masks = np.array([s["infos"]["_observed_reward"] for s in log])
    assert (masks == ~resets).all()
    assert (rewards[resets] == 0).all(), "reset steps pass through"
    true = np.array([s["infos"]["true_reward"] for s in log])
    late = slice(STEPS // 2, None)  # after the first round (run() waits for it at about step 250)
    keep = ~resets[late]
    observed_share = np.mean(observed[late][keep] == true[late][keep])
    recovered_share = np.mean(rewards[late][keep] == true[late][keep])
    assert observed_share < 0.8 and recovered_share > 0.95, (observed_share, recovered_share)
    sent_for_training = sum(len(c["rewards"]) for c in spy.calls if c["train"])
    assert sent_for_training == transitions
    if pipelined:  # every step's correction was an inference call; training went in rounds of 1000
        assert all(len(c["rewards"]) >= 1000 or c is spy.calls[-1] for c in spy.calls if c["train"])
    wrapped.close()


def test_same_step_sends_the_real_final_observation_as_next_obs(client):
    env = make_env(AutoresetMode.SAME_STEP)
    session = drc_session(client, features=["obs", "action", "next_obs"])
    wrapped = VectorRewardCorrection(env, session, pipelined=False)
    spy = Spy(session)
    log = run(env, wrapped, steps=200)
    checked = 0
    for step, call in zip(log, spy.calls):
        assert len(call["rewards"]) == N_ENVS  # SAME_STEP: every row is a transition
        for i in np.flatnonzero(step["ended"]):
            final = step["infos"]["final_obs"][i]
            assert np.allclose(call["next_obs"][i], final) and not np.allclose(call["next_obs"][i], step["obs"][i])
            checked += 1
    assert checked > 10
    wrapped.close()


def test_next_step_sends_the_returned_observation_and_skips_the_reset_row(client):
    env = make_env(AutoresetMode.NEXT_STEP)
    session = drc_session(client, features=["obs", "action", "next_obs"])
    wrapped = VectorRewardCorrection(env, session, pipelined=False)
    spy = Spy(session)
    log = run(env, wrapped, steps=200)
    calls = iter(spy.calls[1:])
    for prev, step in zip(log, log[1:]):
        rows = np.flatnonzero(~prev["ended"])  # the rows after an end are resets
        if len(rows) == 0:
            continue  # every row a reset: no call
        call = next(calls)
        assert len(call["rewards"]) == len(rows)
        assert np.allclose(call["next_obs"], step["obs"][rows])
        assert np.allclose(call["obs"], prev["obs"][rows]), "obs is what the action was taken in"
    assert next(calls, None) is None
    wrapped.close()


def test_training_needs_rounds_and_evaluation_sends_nothing(client):
    env = make_env(AutoresetMode.NEXT_STEP)
    no_rounds = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2.0, 2.0))
    with pytest.raises(ValueError, match="round_size") as refused:
        VectorRewardCorrection(make_env(AutoresetMode.NEXT_STEP), no_rounds)
    # The half-built wrapper's close (gymnasium's __del__ calls it) raises nothing.
    frames = [entry.frame.f_locals.get("self") for entry in refused.traceback]
    next(f for f in frames if isinstance(f, VectorRewardCorrection)).close()
    session = drc_session(client)
    wrapped = VectorRewardCorrection(env, session, training=False)
    with pytest.raises(RuntimeError, match="before reset"):
        wrapped.step(np.zeros(N_ENVS, dtype=np.int64))
    run(env, wrapped, steps=50)
    st = session.stats()
    assert wrapped.trained == 0 and st.samples_seen == 0 and st.pending_samples == 0
    wrapped.close()


def test_the_docs_example_runs_as_written(tmp_path):
    import os
    import re
    import subprocess
    import sys

    from conftest import REPO, server_bin

    text = (REPO / "docs" / "gymnasium.md").read_text()
    block = re.search(r"<!-- example -->\n```python\n(.*?)```", text, re.S)
    assert block and len(block.group(1).splitlines()) <= 30, "a complete example under 30 lines"
    script = tmp_path / "example.py"
    script.write_text(block.group(1))
    env = {**os.environ, "REWARD_CRITIC_SERVER_BIN": server_bin()}
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    m = re.search(r"rewards right: (\d+)% corrected, (\d+) transitions sent", run.stdout)
    assert m, run.stdout
    assert int(m.group(1)) >= 95 and 7000 < int(m.group(2)) <= 8000, run.stdout


def test_a_session_of_other_dims_is_refused_at_construction(client):
    import gymnasium as gym

    from reward_critic.sb3 import VecRewardCorrection
    from reward_critic.vector import VectorRewardCorrection
    from stable_baselines3.common.env_util import make_vec_env

    wrong = client.create_session(obs_dim=5, act_dim=2, method="none", round_size=100)
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
    with pytest.raises(ValueError, match="obs_dim=5"):
        VectorRewardCorrection(envs, wrong)
    with pytest.raises(ValueError, match="obs_dim=5"):
        VecRewardCorrection(make_vec_env("CartPole-v1", n_envs=1), wrong)
    wrong_actions = client.create_session(obs_dim=4, act_dim=1, method="none", round_size=100)
    with pytest.raises(ValueError, match="act_dim=2"):
        VectorRewardCorrection(envs, wrong_actions)

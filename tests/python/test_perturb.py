"""Statistical tests of the perturbation wrappers, on real gymnasium envs."""

import gymnasium as gym
import numpy as np
import pytest

from reward_critic import perturb


def run(env, steps, seed=0):
    env.reset(seed=seed)
    observed, true = [], []
    for _ in range(steps):
        _, r, terminated, truncated, info = env.step(env.action_space.sample())
        observed.append(r)
        true.append(info["true_reward"])
        if terminated or truncated:
            env.reset()
    return np.array(observed), np.array(true)


def test_flip_rate_matches_omega():
    env = perturb.FlipPerturbation(gym.make("CartPole-v1"), omega=0.3, seed=1)
    observed, true = run(env, 20_000)
    assert np.all(true == 1.0)
    rate = np.mean(observed == -1.0)
    assert abs(rate - 0.3) < 4 * np.sqrt(0.3 * 0.7 / 20_000), rate
    assert set(np.unique(observed)) == {-1.0, 1.0}


def test_gcm_rows_follow_the_matrix_and_keep_the_in_bin_offset():
    env = perturb.GCMPerturbation(gym.make("Pendulum-v1"), n_bins=17, omega=0.5, seed=2)
    assert (env.lo, env.hi) == (-17.0, 0.0), "Pendulum preset"
    assert np.allclose(env.matrix.sum(axis=1), 1.0) and np.allclose(np.diag(env.matrix), 0.5)
    observed, true = run(env, 30_000)
    shift = (observed - true) / env.width
    assert np.allclose(shift, np.round(shift), atol=1e-6), "moves by whole bins"
    y = np.array([env.label(t) for t in true])
    y_obs = y + np.round(shift).astype(int)
    for row in np.unique(y)[:3]:
        mask = y == row
        if mask.sum() < 2000:
            continue
        freq = np.bincount(y_obs[mask], minlength=17) / mask.sum()
        assert np.max(np.abs(freq - env.matrix[row])) < 5 * np.sqrt(0.25 / mask.sum()), (row, freq)


def test_gaussian_moments():
    env = perturb.GaussianPerturbation(gym.make("Pendulum-v1"), sigma=0.3, seed=3)
    observed, true = run(env, 20_000)
    noise = observed - true
    assert abs(noise.mean()) < 0.01 and abs(noise.std() - 0.3) < 0.01


def test_uniform_and_range_uniform():
    env = perturb.UniformPerturbation(gym.make("CartPole-v1"), omega=0.4, seed=4)
    observed, true = run(env, 20_000)
    changed = observed != true
    assert abs(changed.mean() - 0.4) < 0.015
    assert observed[changed].min() >= -1 and observed[changed].max() <= 1 and abs(observed[changed].mean()) < 0.03
    env = perturb.RangeUniformPerturbation(gym.make("Pendulum-v1"), omega=0.2, seed=5)
    observed, true = run(env, 20_000)
    changed = observed != true
    assert abs(changed.mean() - 0.2) < 0.015 and observed.min() >= -17 and observed.max() <= 0


def test_mujoco_clean_reward_terms_are_removed_and_seeds_repeat():
    env = perturb.GCMPerturbation(gym.make("Hopper-v5"), n_bins=10, omega=0.3, seed=6)
    assert (env.lo, env.hi) == (0.5, 6.5), "Hopper preset"
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert "true_reward" in info and not [k for k in info if "reward" in k and k != "true_reward"], info
    a = run(perturb.GaussianPerturbation(gym.make("CartPole-v1"), sigma=0.2), 200, seed=9)[0]
    b = run(perturb.GaussianPerturbation(gym.make("CartPole-v1"), sigma=0.2), 200, seed=9)[0]
    assert np.array_equal(a, b), "seeded by reset(seed=...) when seed is None"
    with pytest.raises(ValueError, match="no preset"):
        perturb.GCMPerturbation(gym.make("Acrobot-v1"), n_bins=4, omega=0.1)


def test_gcm_matrix_is_shared_by_vector_env_workers_and_apart_from_the_noise():
    """Issue 15, defect 2: the matrix and the noise came from one generator seed (the first
    n^2 noise draws repeated the matrix's), and with seed=None every worker drew its own
    matrix, so the one handed to sr_w/drc_w was wrong for the others."""
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("Pendulum-v1", n_envs=3, seed=0, wrapper_class=lambda e: perturb.GCMPerturbation(e, n_bins=5, omega=0.4))
    matrices = venv.get_attr("matrix")
    assert all(np.array_equal(m, matrices[0]) for m in matrices), "one matrix for every worker"
    seeded = perturb.GCMPerturbation(gym.make("Pendulum-v1"), n_bins=5, omega=0.4, seed=7)
    matrix_stream = np.random.default_rng(7).random(25)
    assert not np.allclose(seeded.rng.random(25), matrix_stream), "the noise is not the matrix's stream"
    given = perturb.gcm_matrix(5, 0.4, np.random.default_rng(1))
    assert np.array_equal(perturb.GCMPerturbation(gym.make("Pendulum-v1"), n_bins=5, omega=0.4, matrix=given).matrix, given)
    with pytest.raises(ValueError, match="rows summing to 1"):
        perturb.GCMPerturbation(gym.make("Pendulum-v1"), n_bins=5, omega=0.4, matrix=np.ones((5, 5)))

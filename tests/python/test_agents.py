"""Judging a correction by the agent: the clean method, fixed matrices, the targeted matrix,
and the agent statistics (IQM, intervals, gap closure, probability of improvement), the
runs through the real server."""

import itertools
import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

from reward_critic import perturb
from reward_critic_experiments import PRESETS, agents, results
from reward_critic_experiments.methods import confusion_matrix
from reward_critic_experiments.spec import Perturbation, RunSpec


def cli(*args):
    return subprocess.run([sys.executable, "-m", "reward_critic_experiments", *args], capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def agent_results(server, tmp_path_factory):
    out = tmp_path_factory.mktemp("agents") / "agents.jsonl"
    p = cli("run", "quick-agents", "--server", server.address, "--out", str(out), "--no-progress")
    assert p.returncode == 0, p.stderr
    return out


def test_clean_runs_learn_from_the_true_reward_through_the_same_hook(agent_results):
    records = results.load(agent_results)
    by_method = {m: [r for r in records if r["spec"]["method"] == m] for m in ("clean", "none")}
    assert [len(v) for v in by_method.values()] == [2, 2]
    for r in by_method["clean"]:
        # What the agent saw is what the env paid, in every round; it ran on a `none` session.
        assert r["windows"] and all(w["mae_observed"] == 0.0 for w in r["windows"])
        assert r["session_config"]["method"] == "none"
        assert r["spec"]["perturbation"] == Perturbation.clean().to_dict()
    for r in by_method["none"]:
        assert all(w["observed_true"] < 0.8 for w in r["windows"]), "GCM 0.5 moves about half the rewards"


def test_agents_report_pairs_clean_runs_with_the_setting(agent_results, tmp_path):
    p = cli("agents", str(agent_results), "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    md = (tmp_path / "agents.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| Pendulum-v1 SAC 0.6k, gcm n_r=17 C#0 ω=0.5 |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[1].endswith("(n=2)") and cells[2].endswith("(n=2)"), row  # clean and none, 2 runs each
    (png,) = (tmp_path / "plots").glob("agent_*.png")
    assert png.read_bytes()[:4] == b"\x89PNG" and f"plots/{png.name}" in md


def record(method, seed, value, perturbation=None, seconds=10.0):
    p = Perturbation.clean() if method == "clean" else (perturbation or Perturbation("gcm", omega=0.7, n_bins=17, matrix_seed=0))
    spec = RunSpec(env="Pendulum-v1", algo="sac", perturbation=p, method=method, seed=seed, steps=20_000)
    return {"key": f"{method}{seed}{p.label}", "spec": spec.to_dict(), "eval_mean": value, "train_seconds": seconds}


def test_iqm_interval_closure_and_improvement_match_their_definitions():
    rng = np.random.default_rng(3)
    clean, none, fixed = rng.normal(-150, 10, 12), rng.normal(-400, 80, 12), rng.normal(-200, 30, 12)
    records = [record("clean", i, v) for i, v in enumerate(clean)]
    records += [record("none", i, v) for i, v in enumerate(none)] + [record("gdrc", i, v) for i, v in enumerate(fixed)]
    (s,) = agents.settings(records)
    v = agents.verdict(s)
    for m, x in (("clean", clean), ("none", none), ("gdrc", fixed)):
        e = v.estimates[m]
        assert e.iqm == pytest.approx(stats.trim_mean(x, 0.25)) and e.n == 12  # 12 runs: the middle 6
        assert e.lo < e.iqm < e.hi
    assert v.cost == pytest.approx(stats.trim_mean(clean, 0.25) - stats.trim_mean(none, 0.25))
    assert v.cost_separated
    expect = (stats.trim_mean(fixed, 0.25) - stats.trim_mean(none, 0.25)) / v.cost
    assert v.closure["gdrc"] == pytest.approx(expect)
    wins = sum((a > b) + 0.5 * (a == b) for a, b in itertools.product(fixed, none)) / (12 * 12)
    assert v.improvement["gdrc"] == pytest.approx(wins)
    md = agents.markdown([v])
    assert "| cost (clean - none) | separated |" in md and "| yes |" in md


def test_one_clean_group_serves_every_setting_and_overlap_is_not_a_cost():
    records = [record("clean", i, -150.0 + i) for i in range(4)]
    for w in (0.5, 0.9):
        p = Perturbation("gcm", omega=w, n_bins=17, matrix_seed=0)
        records += [record("none", i, -151.0 + i, p) for i in range(4)]
    out = agents.settings(records)
    assert [s.perturbation for s in out] == ["gcm n_r=17 C#0 ω=0.5", "gcm n_r=17 C#0 ω=0.9"]
    assert all(len(s.returns["clean"]) == 4 for s in out)
    assert not agents.verdict(out[0]).cost_separated, "intervals that overlap are no cost"


def test_matrix_seed_fixes_the_matrix_across_seeds_and_keeps_old_keys():
    fixed = Perturbation("gcm", omega=0.7, n_bins=17, matrix_seed=0)
    a, b = (fixed.wrap(gym.make("Pendulum-v1"), seed) for seed in (1, 2))
    assert np.array_equal(a.matrix, b.matrix)
    spec = RunSpec(env="Pendulum-v1", algo="sac", perturbation=fixed, method="drc_w", seed=5, steps=10)
    assert np.array_equal(confusion_matrix(spec), a.matrix), "drc_w is told the matrix the env uses"
    free = Perturbation("gcm", omega=0.7, n_bins=17)
    c, d = (free.wrap(gym.make("Pendulum-v1"), seed) for seed in (1, 2))
    assert not np.array_equal(c.matrix, d.matrix)
    # Runs recorded before matrix_seed existed keep their keys: the field is left out when unset.
    assert "matrix_seed" not in RunSpec(env="Pendulum-v1", algo="sac", perturbation=free, method="none", seed=0, steps=10).to_dict()["perturbation"]
    assert RunSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec


def test_sink_matrix_keeps_the_mode_and_sends_the_best_rewards_down():
    m = perturb.sink_matrix(17, 0.5)
    assert np.allclose(m.sum(axis=1), 1.0) and (np.argmax(m, axis=1) == np.arange(17)).all()
    centres = np.arange(17) + 0.5
    expected = m @ centres
    assert expected[-1] < expected[10], "the top bin's expected label falls below a middle bin's"
    assert np.allclose(expected[: 17 - 5], centres[: 17 - 5]), "the other bins are left alone"
    env = Perturbation("sink", omega=0.5, n_bins=17).wrap(gym.make("Pendulum-v1"), 0)
    assert np.array_equal(env.matrix, m)
    assert "sink" in [p.kind for p in PRESETS["pendulum-sac-screen"].perturbations]

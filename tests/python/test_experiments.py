"""The experiments runner end to end: the quick preset through the real server, resumed,
reported; the synthetic benchmark; the results file's crash tolerance."""

import json
import subprocess
import sys

import pytest

from reward_critic_experiments import PRESETS, report, results
from reward_critic_experiments.methods import KNOWN_MATRIX, SERVER_METHOD
from reward_critic_experiments.presets import expand


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "reward_critic_experiments", *args], capture_output=True, text=True, timeout=900, **kw)


@pytest.fixture(scope="module")
def quick_results(server, tmp_path_factory):
    out = tmp_path_factory.mktemp("quick") / "quick.jsonl"
    p = cli("run", "quick", "--server", server.address, "--out", str(out), "--no-progress")
    assert p.returncode == 0, p.stderr
    return out


def test_quick_preset_records_every_run_with_its_curves(quick_results):
    records = results.load(quick_results)
    expected = [(name, m) for name in expand(["quick"]) for m in PRESETS[name].methods]
    assert sorted((r["spec"]["env"], r["spec"]["method"]) for r in records) == sorted(
        (PRESETS[name].envs[0], m) for name, m in expected
    )
    assert len({r["key"] for r in records}) == len(records)
    for r in records:
        spec = r["spec"]
        assert len(r["eval_returns"]) == spec["eval_episodes"]
        steps = [t for t, _ in r["episodes"]]
        assert steps and steps == sorted(steps) and steps[0] > 0
        # Off-policy collection runs in train_freq chunks, so it may pass the budget a little.
        assert r["windows"] and r["windows"][-1]["step"] >= spec["steps"], "a reconstruction record per round, to the end"
        assert r["session_config"]["method"] == SERVER_METHOD.get(spec["method"], spec["method"])
        if spec["method"] in KNOWN_MATRIX:  # the true matrix reached the server
            n = r["session_config"]["n_bins"]
            assert len(r["session_config"]["confusion_matrix"]) == n and all(len(row) == n for row in r["session_config"]["confusion_matrix"])
        if spec["method"] == "gdrc_relabel":  # ReplayRelabelCallback's own rounds: every 1000 steps on the latest 4000
            assert r["session_config"]["round_size"] is None
            # SB3 stores a step after the callbacks saw it: rounds at steps 1000, 2000, 3000 hold one fewer.
            assert [h["samples"] for h in r["history"]] == [999, 1999, 2999], "each round on the stored transitions, up to 4000"
        if spec["method"] == "none":  # pass-through: the corrected rewards are the observed ones
            assert all(w["mae_corrected"] == pytest.approx(w["mae_observed"]) for w in r["windows"])
        if spec["method"] in ("gdrc", "gdrc_relabel"):  # bins on the lattice: one critic once a lattice shows, none before
            assert r["session_config"]["bins"] == "lattice"
            assert all(w["chosen_bins"] is None or w["chosen_bins"] >= 2 for w in r["windows"])
    flips = [w["observed_true"] for r in records if r["spec"]["perturbation"]["kind"] == "flip" for w in r["windows"]]
    assert 0.6 < sum(flips) / len(flips) < 0.8, "flip 0.3 keeps ~70% of the observed rewards true"


def test_rerun_skips_finished_runs(server, quick_results):
    before = quick_results.read_text()
    p = cli("run", "quick", "--server", server.address, "--out", str(quick_results), "--no-progress")
    assert p.returncode == 0, p.stderr
    assert "0 to run" in p.stdout
    assert quick_results.read_text() == before


def test_report_writes_tables_csv_and_plots(quick_results, tmp_path):
    p = cli("report", str(quick_results), str(quick_results), "--out", str(tmp_path))  # a run counts once
    assert p.returncode == 0, p.stderr
    md = (tmp_path / "results.md").read_text()
    assert "## CartPole-v1 DQN flip" in md and "## Hopper-v5 PPO gcm n_r=10" in md
    assert "| ω | none | re | sr_w | sr | drc | drc_w | gdrc |" in md
    rows = (tmp_path / "summary.csv").read_text().splitlines()
    assert len(rows) == 1 + len(results.load(quick_results))
    pngs = sorted((tmp_path / "plots").glob("*.png"))
    # 4 kinds per group (2 groups), and the critic's panels where a DRC/GDRC run recorded its history.
    assert len(pngs) == 10, pngs
    assert sum(png.name.startswith("critic_") for png in pngs) == 2, pngs
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000, png
        assert f"plots/{png.name}" in md


def test_report_tables_keep_budgets_apart(quick_results):
    # The same setting at two budgets: two tables, each with its own runs' returns.
    (base,) = [r for r in results.load(quick_results) if r["spec"]["env"] == "CartPole-v1" and r["spec"]["method"] == "none"]
    longer = json.loads(json.dumps(base))
    longer["spec"]["steps"] *= 10
    longer["key"], longer["eval_mean"] = "longer", base["eval_mean"] + 123.0
    groups = report.group([base, longer])
    md = report.markdown(groups, report.summary_rows(groups))
    short_table, long_table = md.split("## CartPole-v1 DQN flip, ")[1:]
    assert short_table.startswith(str(base["spec"]["steps"])) and f"{base['eval_mean']:.1f} ± 0.0 (n=1)" in short_table
    assert long_table.startswith(str(longer["spec"]["steps"])) and f"{longer['eval_mean']:.1f} ± 0.0 (n=1)" in long_table


def test_synthetic_benchmark_through_the_server(server, tmp_path):
    p = cli("synthetic", "--server", server.address, "--out", str(tmp_path), "--n-r", "4", "--candidates", "2", "4", "6",
            "--rounds", "3", "--samples", "1500")
    assert p.returncode == 0, p.stderr
    res = json.loads((tmp_path / "synthetic.json").read_text())
    (sweep,) = res["sweeps"]
    assert set(sweep["drc"]) == {"2", "4", "6"} and set(sweep["cross_entropy"]) == {"2", "4", "6"}
    assert sweep["gdrc"]["chosen_bins"] in (2, 4, 6)
    # The critic with the true bins beats the observed rewards even after three short rounds.
    assert sweep["drc"]["4"]["mae"] < sweep["observed"]["mae"]
    for name in ("fig1_reconstruction_error.png", "fig2_cross_entropy.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"


def test_unknown_preset_or_method_is_a_clear_error(tmp_path):
    p = cli("run", "cartpole", "--out", str(tmp_path / "r.jsonl"))
    assert p.returncode == 2 and "unknown preset" in p.stderr and "cartpole-dqn-flip" in p.stderr
    p = cli("run", "quick", "--methods", "bogus", "--out", str(tmp_path / "r.jsonl"))
    assert p.returncode == 2 and "unknown method 'bogus'" in p.stderr
    p = cli("run", "quick-ppo", "--methods", "drc", "--out", str(tmp_path / "r.jsonl"), "--dry-run")
    assert p.returncode == 0 and "1 to run" in p.stdout
    p = cli("run", "pendulum-ddpg-gcm", "--omegas", "0.9", "--seeds", "1", "--out", str(tmp_path / "r.jsonl"), "--dry-run")
    todo = [json.loads(line) for line in p.stdout.splitlines()[1:]]
    assert p.returncode == 0 and len(todo) == len(PRESETS["pendulum-ddpg-gcm"].methods)
    assert {(r["perturbation"]["omega"], r["seed"]) for r in todo} == {(0.9, 1)}
    p = cli("run", "quick", "quick-dqn", "--seeds", "0", "0", "--out", str(tmp_path / "r.jsonl"), "--dry-run")
    quick_runs = sum(len(PRESETS[name].methods) for name in expand(["quick"]))
    assert p.returncode == 0 and f"{quick_runs} runs" in p.stdout, "a run named twice runs once"
    p = cli("run", "mujoco-ppo-continuous", "--methods", "drc", "gdrc", "--seeds", "0", "--out", str(tmp_path / "r.jsonl"), "--dry-run")
    assert p.returncode == 0 and "drc needs a known discretization" in p.stderr and "48 runs" in p.stdout
    p = cli("report", str(tmp_path / "missing.jsonl"), "--out", str(tmp_path))
    assert p.returncode == 2 and "no such results file" in p.stderr


def test_results_file_survives_a_torn_line(tmp_path):
    path = tmp_path / "r.jsonl"
    results.append(path, {"key": "a"})
    with path.open("a") as f:
        f.write('{"key": "torn')  # a crash mid-write
    assert results.done_keys(path) == {"a"}
    results.append(path, {"key": "b"})
    assert results.done_keys(path) == {"a", "b"}


def test_win_tie_is_within_five_percent_of_the_best_for_either_sign():
    assert report.win_ties({"a": 100.0, "b": 95.5, "c": 94.0}) == {"a", "b"}
    assert report.win_ties({"a": -320.0, "b": -335.0, "c": -340.0}) == {"a", "b"}


def test_report_tells_gdrc_runs_from_before_the_lattice_default_apart():
    old = {"spec": {"method": "gdrc"}, "session_config": {"method": "gdrc"}}
    new = {"spec": {"method": "gdrc"}, "session_config": {"method": "gdrc", "bins": "lattice"}}
    explicit = {"spec": {"method": "gdrc"}, "session_config": {"method": "gdrc", "bins": "candidates"}}
    assert [report.method_label(r) for r in (old, new, explicit)] == ["gdrc_candidates", "gdrc", "gdrc_candidates"]
    assert report.method_label({"spec": {"method": "drc"}, "session_config": {}}) == "drc"

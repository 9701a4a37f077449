"""The pre-registered agent benchmark: the registered grid is what its pre-registration
promises, and the analysis computes what it says on records of known outcome."""

import pathlib

import numpy as np
import pytest

from conftest import REPO
from reward_critic_experiments import benchmark, benchmark_report, runner

GRID = REPO / "benchmarks/agent-benchmark/grid.json"


@pytest.fixture(autouse=True)
def fewer_resamples(monkeypatch):
    monkeypatch.setattr(benchmark_report, "REPS", 300)  # the logic, not the precision


def test_the_registered_grid_has_the_promised_cells_draws_and_seeds():
    grid = benchmark.load(GRID)
    assert len(grid.tasks) >= 4 and sum(t.env.split("-")[0] in ("Reacher", "HalfCheetah", "Hopper", "Walker2d") for t in grid.tasks) >= 2
    assert len({t.algo for t in grid.tasks}) >= 2
    corruption = [(t.id, c) for t in grid.tasks for c in grid.cells(t) if not c.do_no_harm]
    assert len(corruption) >= 12 and len(grid.seeds) >= 10
    # Every GCM cell's seeds spread over at least 3 matrix draws, the same draw for every method.
    headline = benchmark.runs(grid, "headline")
    base = benchmark.runs(grid, "base")
    for task in grid.tasks:
        for cell in grid.cells(task):
            if cell.kind != "gcm":
                continue
            draws = {s.perturbation.matrix_seed for s in headline if s.env == task.env and s.algo == task.algo
                     and s.perturbation.kind == "gcm" and s.perturbation.omega == cell.omega}
            assert len(draws) >= 3
    pairs = {(s.env, s.algo, s.perturbation, s.seed) for s in base if s.method == "none"}
    assert all((s.env, s.algo, s.perturbation, s.seed) in pairs for s in headline if s.perturbation.kind != "gaussian" or s.perturbation.omega)
    # Every run has a key the results files can hold, and no run is listed twice.
    trusted = benchmark.runs(grid, "trusted")
    keys = [runner.run_key(s) for s in base + headline + trusted]
    assert len(keys) == len(set(keys))
    # The trusted arm: its cells once per registered share, each paired with a base run.
    shares = sorted({s.trusted_share for s in trusted})
    assert shares == [0.0025, 0.01, 0.04] and all(s.method == "gdrc_trusted" for s in trusted)
    assert len(trusted) == 2 * len(shares) * len(grid.seeds)
    assert all((s.env, s.algo, s.perturbation, s.seed) in pairs for s in trusted)
    # A run without trusted steps keeps the key it had before the field existed.
    assert "trusted_share" not in base[0].to_dict() and trusted[0].to_dict()["trusted_share"] > 0


def record(grid, task, cell, method, seed, value):
    spec = benchmark._spec(grid, task, cell, method, seed)
    return {"key": f"{task.id}/{cell.label}/{method}/{seed}", "spec": spec.to_dict(), "eval_mean": value}


def test_the_analysis_normalises_per_cell_and_finds_closure_and_harm():
    grid = benchmark.load(GRID)
    task = grid.tasks[0]
    gcm, sink = grid.cells(task)[0], grid.cells(task)[2]
    rng = np.random.default_rng(0)
    records = []
    for s in grid.seeds:
        records.append(record(grid, task, gcm, "clean", s, -100 + rng.normal()))
        for cell in (gcm, sink):
            records.append(record(grid, task, cell, "none", s, -500 + rng.normal()))
        records.append(record(grid, task, gcm, "gdrc", s, -300 + rng.normal()))   # closes half the cost
        records.append(record(grid, task, sink, "gdrc", s, -700 + rng.normal()))  # harms
    verdicts = {(v.runs.task.id, v.runs.cell): v for v in (benchmark_report.judge(grid, c) for c in benchmark_report.collect(grid, records))}
    half, harmed = verdicts[(task.id, gcm)], verdicts[(task.id, sink)]
    assert half.separated and harmed.separated
    closure, lo, hi = half.closure["gdrc"]
    assert abs(closure - 0.5) < 0.01 and lo < closure < hi
    assert harmed.harmed("gdrc") and not half.harmed("gdrc")
    assert harmed.wilcoxon_p["gdrc"] < 0.01
    # Per draw: the seeds of each of the three GCM draws, none of the sink's.
    assert sorted(half.per_draw) == [grid.matrix_seed(s) for s in range(3)] and not harmed.per_draw
    agg = benchmark_report.aggregate(list(verdicts.values()), "gdrc")
    assert agg is not None and agg.cells == 2 and agg.runs == 20
    # IQM over 0.5s and -0.5s (the harm's normalised score): the middle half straddles both.
    assert -0.5 <= agg.iqm[0] <= 0.5 and agg.iqm[1] <= agg.iqm[0] <= agg.iqm[2]
    assert abs(agg.improvement[0] - 0.5) < 0.01  # beats none in one cell, loses in the other
    # A cell whose cost does not separate stays out of the headline.
    records = [r for r in records if not (r["spec"]["method"] == "none" and r["spec"]["perturbation"]["kind"] == "sink")]
    records += [record(grid, task, sink, "none", s, -100 + rng.normal()) for s in grid.seeds]
    verdicts = [benchmark_report.judge(grid, c) for c in benchmark_report.collect(grid, records)]
    assert benchmark_report.aggregate(verdicts, "gdrc").cells == 1


def test_the_report_lists_every_arm_and_the_competence_table(tmp_path: pathlib.Path):
    grid = benchmark.load(GRID)
    task = grid.tasks[0]
    baselines = [benchmark.baseline(task, p, s, 2) for p in benchmark.BASELINE_POLICIES for s in (0, 1)]
    clean = [record(grid, task, grid.cells(task)[0], "clean", s, -150.0 - s) for s in range(5)]
    path = benchmark_report.write(grid, clean, baselines, tmp_path)
    text = path.read_text()
    for arm in ("base", "headline"):
        assert f"| {arm} | {len(benchmark.runs(grid, arm))} |" in text
    assert f"| {task.id} | -15" in text
    verdict = benchmark_report.competence(grid, task, clean, baselines)
    assert verdict.startswith("kept")
    # The screen is the registered seeds 0-4: a later clean seed never changes it, and
    # fewer than five give no verdict.
    later = record(grid, task, grid.cells(task)[0], "clean", 7, -5000.0)
    assert benchmark_report.competence(grid, task, [*clean, later], baselines) == verdict
    assert benchmark_report.competence(grid, task, clean[:4], baselines).startswith("not screened")


def _lane(args: tuple[str, str, int]) -> list[int]:
    """One lane: claims what it can of 40 runs and appends a large record for each."""
    from reward_critic_experiments import results

    path, claims, lane = args
    taken = []
    for i in range(40):
        if results.claim(claims, f"run-{i}"):
            results.append(path, {"key": f"run-{i}", "lane": lane, "episodes": list(range(20_000))})
            taken.append(i)
    return taken


def test_lanes_sharing_a_results_file_take_each_run_once_and_never_tear_a_line(tmp_path: pathlib.Path):
    import multiprocessing

    from reward_critic_experiments import results

    path, claims = tmp_path / "base-task.jsonl", tmp_path / "claims"
    claims.mkdir()
    with multiprocessing.get_context("spawn").Pool(3) as pool:
        taken = pool.map(_lane, [(str(path), str(claims), lane) for lane in range(3)])
    assert sorted(i for t in taken for i in t) == list(range(40)), "every run taken by exactly one lane"
    records = list(results.load(path))  # every line parses
    assert sorted(r["key"] for r in records) == sorted(f"run-{i}" for i in range(40))
    assert all(len(r["episodes"]) == 20_000 for r in records)
    # A failed run is given back, and the next lane to ask may take it.
    results.release(claims, "run-3")
    assert results.claim(claims, "run-3") and not results.claim(claims, "run-3")

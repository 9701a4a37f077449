"""The agent benchmark's analysis, as its pre-registration fixes it
(``benchmarks/agent-benchmark/PREREGISTRATION.md``): normalised scores per cell, the
headline aggregate over the cells whose cost separates, per-cell closures with bootstrap
intervals and paired tests, per-draw numbers, do-no-harm differences and the baselines.

The aggregate is rliable's: the interquartile mean over all runs of all cells, with a
stratified bootstrap (runs resampled within each cell). It is written out here because the
cells may hold different numbers of runs while the grid is incomplete, which rliable's
runs x tasks arrays cannot; on a rectangular matrix it is the same estimator.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy import stats as scipy_stats

from . import agents
from .benchmark import CLEAN_REWARD, Cell, Grid, Task, cell_of, runs, task_of

REPS = 2000
#: The corrections the report compares with ``none``, headline first.
FIXERS = ("gdrc", "drc", "drc_w")


def iqm(x: np.ndarray) -> float:
    return float(scipy_stats.trim_mean(x, 0.25))


@dataclasses.dataclass
class CellRuns:
    """A cell's evaluation returns by method and seed."""

    task: Task
    cell: Cell
    returns: dict[str, dict[int, float]] = dataclasses.field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.task.id} {self.cell.label}"

    def values(self, method: str) -> np.ndarray:
        return np.array([v for _, v in sorted(self.returns.get(method, {}).items())], dtype=np.float64)


def collect(grid: Grid, records: Iterable[dict[str, Any]]) -> list[CellRuns]:
    """The grid's cells with their runs; records of other grids are ignored. A ``clean`` run
    serves every cell of its task; in the clean-reward cell it is also ``none``."""
    cells = {(t.id, c): CellRuns(t, c) for t in grid.tasks for c in grid.cells(t)}
    for r in records:
        spec = r["spec"]
        task = task_of(grid, spec)
        if task is None or int(spec["seed"]) not in grid.seeds:
            continue
        seed, value = int(spec["seed"]), float(r["eval_mean"])
        if spec["method"] == "clean":
            for c in grid.cells(task):
                cells[(task.id, c)].returns.setdefault("clean", {})[seed] = value
                if c.kind == CLEAN_REWARD:
                    cells[(task.id, c)].returns.setdefault("none", {})[seed] = value
            continue
        cell = cell_of(grid, task, spec)
        if cell is not None and not spec.get("session_kwargs"):
            cells[(task.id, cell)].returns.setdefault(spec["method"], {})[seed] = value
    return list(cells.values())


def _interval(x: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    rng = np.random.default_rng(seed)
    boot = [iqm(rng.choice(x, len(x))) for _ in range(REPS)]
    return iqm(x), float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


@dataclasses.dataclass
class CellVerdict:
    runs: CellRuns
    estimates: dict[str, tuple[float, float, float]]  # method: (iqm, lo, hi)
    cost: float | None
    separated: bool
    closure: dict[str, tuple[float, float, float]]  # method: (closure, lo, hi)
    wilcoxon_p: dict[str, float]
    per_draw: dict[int, dict[str, float]]  # matrix seed: method: iqm

    def harmed(self, method: str) -> bool:
        m, n = self.estimates.get(method), self.estimates.get("none")
        return bool(m and n and m[2] < n[1])


def _closure_interval(g: np.ndarray, n: np.ndarray, c: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    rng = np.random.default_rng(seed)
    point = (iqm(g) - iqm(n)) / (iqm(c) - iqm(n))
    boot = []
    for _ in range(REPS):
        gb, nb, cb = (rng.choice(x, len(x)) for x in (g, n, c))
        cost = iqm(cb) - iqm(nb)
        if cost != 0:
            boot.append((iqm(gb) - iqm(nb)) / cost)
    return point, float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))


def judge(grid: Grid, cell: CellRuns) -> CellVerdict:
    est = {m: _interval(cell.values(m)) for m in cell.returns if len(cell.returns[m]) >= 2}
    clean, none = est.get("clean"), est.get("none")
    cost = clean[0] - none[0] if clean and none else None
    separated = bool(clean and none and clean[1] > none[2])
    closure, wilcoxon = {}, {}
    for m in FIXERS:
        if m not in est or not clean or not none or cost in (None, 0.0):
            continue
        closure[m] = _closure_interval(cell.values(m), cell.values("none"), cell.values("clean"))
        paired = sorted(set(cell.returns[m]) & set(cell.returns["none"]))
        diffs = [cell.returns[m][s] - cell.returns["none"][s] for s in paired]
        if len(paired) >= 2 and any(diffs):
            wilcoxon[m] = float(scipy_stats.wilcoxon(diffs).pvalue)
    per_draw: dict[int, dict[str, float]] = {}
    if cell.cell.kind == "gcm":
        for m, by_seed in cell.returns.items():
            if m == "clean":
                continue
            groups: dict[int, list[float]] = defaultdict(list)
            for s, v in by_seed.items():
                groups[grid.matrix_seed(s)].append(v)
            for draw, vs in groups.items():
                per_draw.setdefault(draw, {})[m] = iqm(np.array(vs))
    return CellVerdict(cell, est, cost, separated, closure, wilcoxon, per_draw)


@dataclasses.dataclass
class Aggregate:
    method: str
    cells: int
    runs: int
    iqm: tuple[float, float, float]
    improvement: tuple[float, float, float] | None  # P(method > none)


def normalised(v: CellVerdict, method: str) -> np.ndarray:
    assert v.cost, "only cells with a cost are normalised"
    out: np.ndarray = (v.runs.values(method) - v.estimates["none"][0]) / v.cost
    return out


def _poi(x: np.ndarray, y: np.ndarray) -> float:
    gt = (x[:, None] > y[None, :]).mean()
    eq = (x[:, None] == y[None, :]).mean()
    return float(gt + 0.5 * eq)


def aggregate(verdicts: Sequence[CellVerdict], method: str, seed: int = 0) -> Aggregate | None:
    """IQM of the normalised scores over the headline cells (cost separated, method run),
    stratified bootstrap; with the probability of improvement over none, averaged over cells."""
    cells = [v for v in verdicts if v.separated and method in v.runs.returns and len(v.runs.returns[method]) >= 2]
    if not cells:
        return None
    scores = [normalised(v, method) for v in cells]
    nones = [normalised(v, "none") for v in cells]
    rng = np.random.default_rng(seed)
    point = iqm(np.concatenate(scores))
    boot_iqm, boot_poi = [], []
    for _ in range(REPS):
        resampled = [rng.choice(s, len(s)) for s in scores]
        boot_iqm.append(iqm(np.concatenate(resampled)))
        if method != "none":
            boot_poi.append(np.mean([_poi(s, rng.choice(n, len(n))) for s, n in zip(resampled, nones)]))
    interval = (point, float(np.percentile(boot_iqm, 2.5)), float(np.percentile(boot_iqm, 97.5)))
    poi = None
    if method != "none":
        p = float(np.mean([_poi(s, n) for s, n in zip(scores, nones)]))
        poi = (p, float(np.percentile(boot_poi, 2.5)), float(np.percentile(boot_poi, 97.5)))
    return Aggregate(method, len(cells), sum(len(s) for s in scores), interval, poi)


def plot_profile(verdicts: Sequence[CellVerdict], methods: Sequence[str], path: pathlib.Path) -> None:
    """rliable's performance profile: per tau, the fraction of a method's runs whose normalised
    score exceeds tau, averaged over the headline cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    taus = np.linspace(-1.5, 2.0, 141)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for m in methods:
        cells = [v for v in verdicts if v.separated and m in v.runs.returns and len(v.runs.returns[m]) >= 2]
        if not cells:
            continue
        frac = np.mean([[np.mean(normalised(v, m) > t) for t in taus] for v in cells], axis=0)
        ax.plot(taus, frac, label=f"{m} ({len(cells)} cells)")
    ax.axvline(0, color="grey", lw=0.5)
    ax.axvline(1, color="grey", lw=0.5)
    ax.set_xlabel("normalised score τ (none 0, clean 1)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def competence(grid: Grid, task: Task, records: Sequence[dict[str, Any]], baselines: Sequence[dict[str, Any]]) -> str:
    """The screen's verdict on ``task``: ``kept`` when the clean IQM's 95% interval over the
    registered seeds 0-4 lies wholly above both baselines' intervals, else why not. Clean runs
    of later seeds never change it."""
    cell = [c for c in collect(grid, records) if c.task.id == task.id][0]
    by_seed = cell.returns.get("clean", {})
    clean = np.array([by_seed[s] for s in SCREEN_SEEDS if s in by_seed])
    if len(clean) < len(SCREEN_SEEDS):
        return f"not screened: {len(clean)} of its {len(SCREEN_SEEDS)} clean runs"
    c = _interval(clean)
    parts = [f"clean {_est(c, len(clean))}"]
    above = True
    for policy in BASELINE_ORDER:
        vals = np.array([b["eval_mean"] for b in baselines if b["task"] == task.id and b["policy"] == policy])
        if len(vals) < 2:
            return f"not screened: no {policy} baseline"
        b = _interval(vals)
        parts.append(f"{policy} {_est(b, len(vals))}")
        above = above and c[1] > b[2]
    return ("kept: " if above else "dropped (clean not above both baselines): ") + ", ".join(parts)


BASELINE_ORDER = ("zero", "random")
#: The screen's clean seeds, as registered (grid.json's ``screen`` rule).
SCREEN_SEEDS = (0, 1, 2, 3, 4)


def _est(e: tuple[float, float, float] | None, n: int, digits: int = 1) -> str:
    if e is None:
        return ""
    return f"{e[0]:.{digits}f} [{e[1]:.{digits}f}, {e[2]:.{digits}f}] ({n})"


def _progress(grid: Grid, records: Sequence[dict[str, Any]], baselines: Sequence[dict[str, Any]]) -> list[str]:
    """The runs table: per arm, the runs of the tasks the screen kept (or has not judged) and
    how many are done; then the tasks the screen dropped, with its verdict."""
    from . import runner

    verdicts = {t: competence(grid, grid.task(t), records, baselines) for t in grid.screen_tasks}
    dropped = [t for t, v in verdicts.items() if v.startswith("dropped")]
    kept = [t.id for t in grid.tasks if t.id not in dropped]
    done = {r["key"] for r in records}
    lines = ["| arm | listed | done |", "|---|---|---|"]
    for arm in grid.arms:
        keys = {runner.run_key(s) for s in runs(grid, arm, kept)}
        lines.append(f"| {arm} | {len(keys)} | {len(keys & done)} |")
    lines += ["", *(f"Screened out, as registered: {t}: {verdicts[t]}." for t in dropped)]
    return lines


def markdown(grid: Grid, records: Sequence[dict[str, Any]], baselines: Sequence[dict[str, Any]], profile: str | None) -> str:
    verdicts = [judge(grid, c) for c in collect(grid, records)]
    out = [f"# Agent benchmark `{grid.name}`", "",
           "Generated by `python -m reward_critic_experiments bench report` from the results files; the "
           "grid and its analysis are in [`PREREGISTRATION.md`](PREREGISTRATION.md) and [`grid.json`](grid.json).", "",
           "## Runs", "", *_progress(grid, records, baselines), ""]
    out += ["## Headline: normalised score over the cells whose cost separates", "",
            "IQM of the per-run normalised score (none 0, clean 1) with a 95% stratified-bootstrap interval, "
            "and the probability that a run beats a `none` run of its cell.", "",
            "| method | cells | runs | IQM [95%] | P(> none) [95%] |", "|---|---|---|---|---|"]
    for m in ("none", *FIXERS):
        a = aggregate(verdicts, m)
        if a is not None:
            poi = _est(a.improvement, a.runs, 2).rsplit(" (", 1)[0] if a.improvement else ""
            out.append(f"| {m} | {a.cells} | {a.runs} | {_est(a.iqm, a.runs, 2).rsplit(' (', 1)[0]} | {poi} |")
    harms = [v.runs.name for v in verdicts if v.harmed("gdrc")]
    out += ["", f"Cells where `gdrc`'s interval lies wholly below `none`'s: {', '.join(harms) if harms else 'none'}.", ""]
    if profile:
        out += [f"![performance profile]({profile})", ""]
    methods = agents._ordered(m for v in verdicts for m in v.estimates)
    out += ["## Per cell", "", "True evaluation return, IQM [95%] (runs); cost = clean - none; closure "
            "`(gdrc - none) / cost` [95% bootstrap]; p: Wilcoxon signed-rank, gdrc against none paired by seed.", "",
            "| cell | " + " | ".join(methods) + " | cost | separated | gdrc closure | p |",
            "|---|" + "---|" * len(methods) + "---|---|---|---|"]
    for v in verdicts:
        cells = [_est(v.estimates.get(m), len(v.runs.returns.get(m, {}))) for m in methods]
        cost = f"{v.cost:.1f}" if v.cost is not None else ""
        clo = v.closure.get("gdrc")
        closure = f"{clo[0]:+.2f} [{clo[1]:+.2f}, {clo[2]:+.2f}]" if clo else ""
        p = f"{v.wilcoxon_p['gdrc']:.3f}" if "gdrc" in v.wilcoxon_p else ""
        kind = " (do-no-harm)" if v.runs.cell.do_no_harm else ""
        out.append(f"| {v.runs.name}{kind} | " + " | ".join(cells) + f" | {cost} | {'yes' if v.separated else 'no'} | {closure} | {p} |")
    out += ["", "## Per matrix draw (GCM cells): IQM by draw", "", "| cell | draw | " + " | ".join(m for m in methods if m != "clean") + " |",
            "|---|---|" + "---|" * len([m for m in methods if m != "clean"])]
    for v in verdicts:
        for draw in sorted(v.per_draw):
            out.append(f"| {v.runs.name} | {draw} | " + " | ".join(f"{v.per_draw[draw][m]:.1f}" if m in v.per_draw[draw] else ""
                                                                  for m in methods if m != "clean") + " |")
    out += ["", "## Competence: clean agent against the baselines", "", "| task | clean | zero action | random |", "|---|---|---|---|"]
    for t in grid.tasks:
        clean = [c for c in collect(grid, records) if c.task.id == t.id][0].values("clean")
        row = [_est(_interval(clean), len(clean)) if len(clean) >= 2 else ""]
        for policy in ("zero", "random"):
            vals = np.array([b["eval_mean"] for b in baselines if b["task"] == t.id and b["policy"] == policy])
            row.append(_est(_interval(vals), len(vals)) if len(vals) >= 2 else "")
        out.append(f"| {t.id} | " + " | ".join(row) + " |")
    return "\n".join(out) + "\n"


def write(grid: Grid, records: Sequence[dict[str, Any]], baselines: Sequence[dict[str, Any]], out: pathlib.Path) -> pathlib.Path:
    out.mkdir(parents=True, exist_ok=True)
    verdicts = [judge(grid, c) for c in collect(grid, records)]
    profile = None
    if any(v.separated for v in verdicts):
        profile = "performance_profile.png"
        plot_profile(verdicts, ["none", *FIXERS], out / profile)
    path = out / "report.md"
    path.write_text(markdown(grid, records, baselines, profile))
    return path

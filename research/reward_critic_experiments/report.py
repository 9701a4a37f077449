"""Results records -> markdown tables in the paper's format, a CSV summary and PNG plots.

Tables: per env, algorithm and perturbation family, a row per ``omega`` and a column per
method, each cell the mean true return over seeds +/- its standard error. **Bold** marks a
win/tie: within 5% of the best mean (``v >= best - 0.05 * |best|``, which for negative
returns like Pendulum's means "at most 5% worse"), as the paper's "within 95% of the best".

Plots, per env, algorithm and perturbation family:
- ``return_vs_omega``: final true return against omega, a line per method;
- ``learning``: true return of training episodes against steps (a panel per omega);
- ``chosen_bins``: GDRC's voted ``n_o`` after each round, a line per seed;
- ``critic``: one run's critic round by round (GDRC, else DRC, at the highest omega):
  the panels of ``rc.plot.session``, from the history the runner records;
- ``reconstruction``: mean |corrected - true| reward per round, a line per method, with the
  observed rewards' error for reference.
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import hashlib
import json
import math
import os
import pathlib
import re
import warnings
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from reward_critic import plot as rc_plot
from reward_critic.client import History, RoundRecord

from .methods import METHODS

#: The 5% margin of the paper's "win/tie: within 95% of the best".
WIN_MARGIN = 0.05


def mean_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error (0 for a single value)."""
    v = np.asarray(values, dtype=float)
    se = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else 0.0
    return float(v.mean()), se


def win_ties(means: dict[str, float]) -> set[str]:
    """Methods whose mean is within the margin of the best."""
    best = max(means.values())
    return {m for m, v in means.items() if v >= best - WIN_MARGIN * abs(best)}


def _slug(*parts: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", "_".join(parts)).strip("_").lower()


def _method_order(methods: Iterable[str]) -> list[str]:
    ms = set(methods)
    return [m for m in METHODS if m in ms] + sorted(ms - set(METHODS))


class Group:
    """Every record of one env, algorithm, perturbation family, step budget and set of
    overrides, by omega and method: runs that differ in anything but omega, method and
    seed are never pooled."""

    def __init__(self, env: str, algo: str, family: str, steps: int, variant: str) -> None:
        self.env, self.algo, self.family, self.variant = env, algo, family, variant
        self.budget = steps
        self.cells: dict[float, dict[str, list[dict[str, Any]]]] = collections.defaultdict(lambda: collections.defaultdict(list))

    @property
    def title(self) -> str:
        extra = f" [{self.variant}]" if self.variant else ""
        return f"{self.env} {self.algo.upper()} {self.family}, {self.budget} steps{extra}"

    @property
    def omegas(self) -> list[float]:
        return sorted(self.cells)

    @property
    def methods(self) -> list[str]:
        return _method_order(m for cell in self.cells.values() for m in cell)

    @property
    def slug(self) -> str:
        """File-name part of the group's plots."""
        tag = hashlib.sha256(self.variant.encode()).hexdigest()[:6] if self.variant else ""
        return _slug(self.env, self.algo, self.family, str(self.budget), tag)


def _variant(spec: dict[str, Any]) -> str:
    """The spec's overrides of the preset's defaults, as short text ('' for none)."""
    parts = [f"{k}: {json.dumps(spec[k], sort_keys=True)}" for k in ("algo_kwargs", "session_kwargs") if spec.get(k)]
    if spec["perturbation"].get("reward_range") is not None:
        parts.append(f"range: {spec['perturbation']['reward_range']}")
    if spec["eval_episodes"] != 20:
        parts.append(f"eval episodes: {spec['eval_episodes']}")
    return "; ".join(parts)


def method_label(r: dict[str, Any]) -> str:
    """The run's method, with GDRC's bins told apart: runs recorded before the lattice
    default (their session has no ``bins``) were the paper's candidate ensemble."""
    method: str = r["spec"]["method"]
    if method == "gdrc" and r.get("session_config", {}).get("bins", "candidates") != "lattice":
        return "gdrc_candidates"
    return method


def group(records: Iterable[dict[str, Any]]) -> list[Group]:
    groups: dict[tuple[str, str, str, int, str], Group] = {}
    for r in records:
        spec, p = r["spec"], r["spec"]["perturbation"]
        family = p["kind"] + (f" n_r={p['n_bins']}" if p.get("n_bins") is not None else "")
        key = (spec["env"], spec["algo"], family, int(spec["steps"]), _variant(spec))
        g = groups.setdefault(key, Group(*key))
        g.cells[float(p["omega"])][method_label(r)].append(r)
    return [groups[k] for k in sorted(groups)]


def _final_window(r: dict[str, Any], field: str) -> float | None:
    """The mean of ``field`` over the last quarter of a run's rounds."""
    vals = [w[field] for w in r["windows"] if w.get(field) is not None]
    if not vals:
        return None
    return float(np.mean(vals[-max(1, len(vals) // 4) :]))


def summary_rows(groups: Sequence[Group]) -> list[dict[str, Any]]:
    rows = []
    for g in groups:
        for w in g.omegas:
            cell = g.cells[w]
            means = {m: mean_se([r["eval_mean"] for r in rs])[0] for m, rs in cell.items()}
            wins = win_ties(means)
            for m in _method_order(cell):
                rs = cell[m]
                mean, se = mean_se([r["eval_mean"] for r in rs])
                rec = [v for v in (_final_window(r, "recovered") for r in rs) if v is not None]
                mae = [v for v in (_final_window(r, "mae_corrected") for r in rs) if v is not None]
                rows.append(
                    {
                        "env": g.env,
                        "algo": g.algo,
                        "perturbation": g.family,
                        "omega": w,
                        "method": m,
                        "seeds": len(rs),
                        "steps": g.budget,
                        "variant": g.variant,
                        "true_return_mean": round(mean, 2),
                        "true_return_se": round(se, 2),
                        "win_tie": m in wins,
                        "recovered_final": round(float(np.mean(rec)), 4) if rec else None,
                        "mae_corrected_final": round(float(np.mean(mae)), 4) if mae else None,
                        "train_minutes_mean": round(float(np.mean([r["train_seconds"] for r in rs])) / 60, 2),
                    }
                )
    return rows


def markdown(groups: Sequence[Group], rows: Sequence[dict[str, Any]]) -> str:
    # A cell is (group, omega, method): runs of other budgets or overrides are other groups.
    by = {(r["env"], r["algo"], r["perturbation"], r["steps"], r["variant"], r["omega"], r["method"]): r for r in rows}
    out = [
        "# Experiment results",
        "",
        "True return after training (mean ± standard error over seeds; `n` seeds per cell). "
        "**Bold**: win/tie, within 5% of the best method of the row. "
        "Recovered: share of the last quarter of training's corrected rewards within 5% of a bin of the true reward.",
        "",
    ]
    for g in groups:
        ms = g.methods
        out += [f"## {g.title}", ""]
        out += ["| ω | " + " | ".join(ms) + " |", "|---" * (len(ms) + 1) + "|"]
        for w in g.omegas:
            cells = []
            for m in ms:
                r = by.get((g.env, g.algo, g.family, g.budget, g.variant, w, m))
                if r is None:
                    cells.append("–")
                    continue
                text = f"{r['true_return_mean']:.1f} ± {r['true_return_se']:.1f} (n={r['seeds']})"
                cells.append(f"**{text}**" if r["win_tie"] else text)
            out.append(f"| {w:g} | " + " | ".join(cells) + " |")
        out += ["", "Recovered rewards (last quarter of training), by method:", ""]
        out += ["| ω | " + " | ".join(ms) + " |", "|---" * (len(ms) + 1) + "|"]
        for w in g.omegas:
            cells = []
            for m in ms:
                r = by.get((g.env, g.algo, g.family, g.budget, g.variant, w, m))
                v = None if r is None else r["recovered_final"]
                cells.append("–" if v is None else f"{100 * v:.1f}%")
            out.append(f"| {w:g} | " + " | ".join(cells) + " |")
        kinds = ["return_vs_omega", "learning", "chosen_bins", "reconstruction"] + (["critic"] if _critic_run(g) else [])
        out += ["", *(f"![{kind}](plots/{kind}_{g.slug}.png)" for kind in kinds), ""]
    return "\n".join(out)


def _curve(points: Sequence[Sequence[float]], edges: np.ndarray) -> np.ndarray:
    """Mean of ``(step, value)`` points within each bin of ``edges`` (NaN where empty)."""
    if not points:
        return np.full(len(edges) - 1, np.nan)
    p = np.asarray(points, dtype=float)
    idx = np.clip(np.searchsorted(edges, p[:, 0], side="right") - 1, 0, len(edges) - 2)
    sums = np.bincount(idx, weights=p[:, 1], minlength=len(edges) - 1)
    counts = np.bincount(idx, minlength=len(edges) - 1)
    with np.errstate(invalid="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def _nanmean(curves: Sequence[np.ndarray]) -> npt.NDArray[np.float64]:
    """Mean over runs, bin by bin, of the runs with data in that bin."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # bins no run reached stay NaN
        mean: npt.NDArray[np.float64] = np.nanmean(curves, axis=0)
        return mean


def _line(ax: Any, x: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    """A line through the bins that have data (empty bins are skipped, not gaps)."""
    ok = np.isfinite(y)
    ax.plot(x[ok], y[ok], marker="." if ok.sum() < 12 else None, **kw)


def _panels(plt: Any, n: int, title: str) -> tuple[Any, list[Any]]:
    fig, axes = plt.subplots(1, n, figsize=(max(6.0, 4.2 * n), 3.4), squeeze=False)
    fig.suptitle(title, fontsize=10)
    return fig, list(axes[0])


def _critic_run(g: Group) -> dict[str, Any] | None:
    """The run whose critic the report draws: GDRC (else DRC) at the highest omega, with a history."""
    for w in reversed(g.omegas):
        for m in ("gdrc", "drc"):
            for r in g.cells[w].get(m, []):
                if r.get("history"):
                    return r
    return None


def _history(r: dict[str, Any]) -> History:
    fields = {f.name for f in dataclasses.fields(RoundRecord)}

    def record(rec: dict[str, Any]) -> RoundRecord:
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in rec.items() if k in fields}
        return RoundRecord(**kw)

    return History(record(rec) for rec in r["history"])


def plot(g: Group, plots: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    slug, written = g.slug, []

    def save(fig: Any, kind: str) -> None:
        path = plots / f"{kind}_{slug}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)

    # Final true return against omega.
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for m in g.methods:
        ws = [w for w in g.omegas if m in g.cells[w]]
        stats = [mean_se([r["eval_mean"] for r in g.cells[w][m]]) for w in ws]
        ax.errorbar(ws, [s[0] for s in stats], yerr=[s[1] for s in stats], marker="o", capsize=3, label=m)
    ax.set(xlabel="ω", ylabel="true return (eval)", title=g.title)
    ax.legend(fontsize=8)
    save(fig, "return_vs_omega")

    edges = np.linspace(0, g.budget, 31)
    mids = (edges[1:] + edges[:-1]) / 2

    # Learning curves: training episodes' true returns, binned, averaged over seeds.
    fig, axes = _panels(plt, len(g.omegas), f"{g.title}: true return of training episodes")
    for ax, w in zip(axes, g.omegas):
        for m in g.methods:
            runs = g.cells[w].get(m, [])
            if runs:
                _line(ax, mids, _nanmean([_curve(r["episodes"], edges) for r in runs]), label=m)
        ax.set(title=f"ω={w:g}", xlabel="steps", ylabel="true return")
    axes[0].legend(fontsize=8)
    save(fig, "learning")

    # GDRC's voted n_o over training.
    fig, axes = _panels(plt, len(g.omegas), f"{g.title}: GDRC's chosen n_o")
    true_bins = _true_bins(g)
    for ax, w in zip(axes, g.omegas):
        for r in g.cells[w].get("gdrc", []):
            pts = [(x["step"], x["chosen_bins"]) for x in r["windows"] if x.get("chosen_bins") is not None]
            if pts:
                ax.step(*zip(*pts), where="post", label=f"seed {r['spec']['seed']}")
        if true_bins is not None:
            ax.axhline(true_bins, color="grey", ls="--", lw=1, label=f"n_r={true_bins}")
        ax.set(title=f"ω={w:g}", xlabel="steps", ylabel="chosen n_o")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    save(fig, "chosen_bins")

    # One run's critic, round by round: the panels of rc.plot.session (and of the live page).
    run = _critic_run(g)
    if run is not None:
        fig = rc_plot.session(_history(run))
        fig.suptitle(f"{g.title}: {run['spec']['method']} critic at ω={run['spec']['perturbation']['omega']:g}, seed {run['spec']['seed']}")
        save(fig, "critic")

    # Reconstruction error of the corrected rewards.
    fig, axes = _panels(plt, len(g.omegas), f"{g.title}: mean |corrected − true| reward per round")
    for ax, w in zip(axes, g.omegas):
        observed = []
        for m in g.methods:
            runs = g.cells[w].get(m, [])
            run_pts = [[[x["step"], x["mae_corrected"]] for x in r["windows"]] for r in runs]
            observed += [[x["step"], x["mae_observed"]] for r in runs for x in r["windows"]]
            if any(run_pts):
                _line(ax, mids, _nanmean([_curve(p, edges) for p in run_pts]), label=m)
        if observed:
            _line(ax, mids, _curve(observed, edges), color="grey", ls=":", label="observed")
        # Log scale: SR_W's inverted matrix can err by 100x the others at high omega.
        ax.set_yscale("symlog", linthresh=0.01)
        ax.set(title=f"ω={w:g}", xlabel="steps", ylabel="reconstruction error (symlog)")
    axes[0].legend(fontsize=8)
    save(fig, "reconstruction")
    return written


def _true_bins(g: Group) -> int | None:
    for cell in g.cells.values():
        for rs in cell.values():
            p = rs[0]["spec"]["perturbation"]
            return p.get("n_bins") or (2 if p["kind"] == "flip" else None)
    return None


def write(records: Sequence[dict[str, Any]], out: str | os.PathLike[str]) -> list[pathlib.Path]:
    """Writes ``results.md``, ``summary.csv`` and ``plots/*.png`` under ``out``; returns the paths."""
    out = pathlib.Path(out)
    plots = out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    groups = group(records)
    rows = summary_rows(groups)
    md = out / "results.md"
    md.write_text(markdown(groups, rows) + "\n")
    csv_path = out / "summary.csv"
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    written = [md, csv_path]
    for g in groups:
        written += plot(g, plots)
    return written

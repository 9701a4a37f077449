"""Does a correction make the agent better? Per setting: the corruption's cost to the agent
(``clean`` against ``none``) and how much of it each method gives back.

Statistics (Agarwal et al. 2021, through the ``rliable`` package): the interquartile mean
(IQM) of the runs' evaluation returns with a 95% stratified-bootstrap interval, the
probability that a method's run beats a ``none`` run (Mann-Whitney U over the pairs), and the
gap closure ``(IQM_method - IQM_none) / (IQM_clean - IQM_none)``.

A ``clean`` run learns from the true reward whatever the perturbation (it is recorded under
:meth:`Perturbation.clean`), so the clean runs of an env, algorithm, budget and agent settings
serve every perturbation setting of them.
"""

from __future__ import annotations

import dataclasses
import json
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

#: Methods in the order the table shows them.
ORDER = ("clean", "none", "gdrc", "drc", "drc_w", "re", "sr", "sr_w")
#: Bootstrap resamples of each interval.
REPS = 2000


@dataclasses.dataclass(frozen=True)
class Estimate:
    """The IQM of ``n`` runs and its 95% interval."""

    iqm: float
    lo: float
    hi: float
    n: int

    def text(self) -> str:
        return f"{self.iqm:.1f} [{self.lo:.1f}, {self.hi:.1f}] (n={self.n})"


@dataclasses.dataclass
class Setting:
    """The runs of one setting, by method: evaluation returns and wall seconds per run."""

    env: str
    algo: str
    steps: int
    perturbation: str
    returns: dict[str, list[float]] = dataclasses.field(default_factory=dict)
    seconds: dict[str, list[float]] = dataclasses.field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.env} {self.algo.upper()} {self.steps / 1000:g}k, {self.perturbation}"


def _agent_key(spec: dict[str, Any]) -> tuple[str, str, int, str]:
    """What clean runs share with the settings they serve: env, algorithm, budget, agent settings."""
    return spec["env"], spec["algo"], int(spec["steps"]), json.dumps(spec.get("algo_kwargs", {}), sort_keys=True)


def method_label(spec: dict[str, Any]) -> str:
    """The method's column: its name, with the session settings a preset overrode
    (``gdrc decoder=posterior``), so variants of one method stay apart."""
    extra = spec.get("session_kwargs") or {}
    if spec["method"] in ("clean", "none") or not extra:
        return str(spec["method"])
    return " ".join([spec["method"], *(f"{k}={v}" for k, v in sorted(extra.items()))])


def _ordered(labels: Iterable[str]) -> list[str]:
    """``labels`` in ORDER of their method, variants after their plain method."""
    rank = {m: i for i, m in enumerate(ORDER)}
    return sorted(set(labels), key=lambda m: (rank.get(m.split(" ")[0], len(ORDER)), m))


def settings(records: Iterable[dict[str, Any]]) -> list[Setting]:
    """The records grouped into settings; each setting gets the clean runs of its agent."""
    from .spec import RunSpec

    clean: dict[tuple[str, str, int, str], list[dict[str, Any]]] = defaultdict(list)
    out: dict[tuple[Any, ...], Setting] = {}
    for r in records:
        spec = r["spec"]
        if spec["method"] == "clean":
            clean[_agent_key(spec)].append(r)
            continue
        label = RunSpec.from_dict(spec).perturbation.label
        key = (*_agent_key(spec), label)
        s = out.setdefault(key, Setting(spec["env"], spec["algo"], int(spec["steps"]), label))
        method = method_label(spec)
        s.returns.setdefault(method, []).append(float(r["eval_mean"]))
        s.seconds.setdefault(method, []).append(float(r["train_seconds"]))
    for key, s in out.items():
        for r in clean.get(key[:4], []):
            s.returns.setdefault("clean", []).append(float(r["eval_mean"]))
            s.seconds.setdefault("clean", []).append(float(r["train_seconds"]))
    return sorted(out.values(), key=lambda s: (s.env, s.algo, s.steps, s.perturbation))


def iqm(scores: Sequence[float], seed: int = 0) -> Estimate:
    """The IQM of ``scores`` (one per run) with rliable's 95% stratified-bootstrap interval."""
    from rliable import library as rly
    from rliable import metrics

    x = np.asarray(scores, dtype=np.float64).reshape(-1, 1)  # runs x tasks (one task)
    np.random.seed(seed)  # rliable's bootstrap draws from numpy's global generator
    point, interval = rly.get_interval_estimates({"m": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=REPS)
    return Estimate(float(point["m"][0]), float(interval["m"][0, 0]), float(interval["m"][1, 0]), len(scores))


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(a run of ``x`` beats a run of ``y``), ties counting half (rliable's definition)."""
    from rliable import metrics

    return float(metrics.probability_of_improvement(np.asarray(x, dtype=np.float64).reshape(-1, 1), np.asarray(y, dtype=np.float64).reshape(-1, 1)))


@dataclasses.dataclass
class Verdict:
    """One setting's answer: estimates by method, the cost, closures and PoI against none."""

    setting: Setting
    estimates: dict[str, Estimate]
    cost: float | None
    cost_separated: bool
    closure: dict[str, float]
    improvement: dict[str, float]


def verdict(s: Setting, seed: int = 0) -> Verdict:
    est = {m: iqm(v, seed) for m, v in s.returns.items() if len(v) >= 2}
    clean, none = est.get("clean"), est.get("none")
    cost = clean.iqm - none.iqm if clean and none else None
    # The cost counts when the two 95% intervals do not overlap.
    separated = bool(clean and none and clean.lo > none.hi)
    closure = {m: (e.iqm - none.iqm) / cost for m, e in est.items() if none and cost and m not in ("clean", "none")}
    poi = {m: probability_of_improvement(v, s.returns["none"]) for m, v in s.returns.items() if m != "none" and "none" in s.returns}
    return Verdict(s, est, cost, separated, closure, poi)


def markdown(verdicts: Sequence[Verdict]) -> str:
    """The tables: IQM [95% CI] by method, the cost and its separation, closures, PoI, wall time."""
    methods = _ordered(m for v in verdicts for m in v.estimates)
    lines = [
        "| setting | " + " | ".join(methods) + " | cost (clean - none) | separated |",
        "|---|" + "---|" * len(methods) + "---|---|",
    ]
    for v in verdicts:
        cells = [v.estimates[m].text() if m in v.estimates else "" for m in methods]
        cost = f"{v.cost:.1f}" if v.cost is not None else ""
        lines.append(f"| {v.setting.name} | " + " | ".join(cells) + f" | {cost} | {'yes' if v.cost_separated else 'no'} |")
    fixers = [m for m in methods if m not in ("clean", "none")]
    lines += ["", "Gap closure `(method - none) / (clean - none)` and probability of improvement over none:", ""]
    lines.append("| setting | " + " | ".join(f"{m} closure | {m} P(> none)" for m in fixers) + " |")
    lines.append("|---|" + "---|---|" * len(fixers))
    for v in verdicts:
        cells = []
        for m in fixers:
            cells.append(f"{v.closure[m]:+.2f}" if m in v.closure else "")
            cells.append(f"{v.improvement[m]:.2f}" if m in v.improvement else "")
        lines.append(f"| {v.setting.name} | " + " | ".join(cells) + " |")
    lines += ["", "Wall time per run, median seconds (runs):", ""]
    lines.append("| setting | " + " | ".join(methods) + " |")
    lines.append("|---|" + "---|" * len(methods))
    for v in verdicts:
        cells = [f"{np.median(v.setting.seconds[m]):.0f} ({len(v.setting.seconds[m])})" if m in v.setting.seconds else "" for m in methods]
        lines.append(f"| {v.setting.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def report(records: Iterable[dict[str, Any]]) -> str:
    return markdown([verdict(s) for s in settings(records)])


def plot_learning(s: Setting, records: Iterable[dict[str, Any]], path: str, bins: int = 20) -> None:
    """Learning curves of one setting: per method, the median over runs of the true training
    return in ``bins`` windows of steps, with the band between the runs' quartiles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edges = np.linspace(0, s.steps, bins + 1)
    by_method: dict[str, list[np.ndarray]] = defaultdict(list)
    for r in records:
        spec = r["spec"]
        if _agent_key(spec)[:3] != (s.env, s.algo, s.steps):
            continue
        from .spec import RunSpec

        if spec["method"] != "clean" and RunSpec.from_dict(spec).perturbation.label != s.perturbation:
            continue
        ep = np.asarray(r["episodes"], dtype=np.float64).reshape(-1, 2)
        curve = np.full(bins, np.nan)
        for i in range(bins):
            inside = (ep[:, 0] > edges[i]) & (ep[:, 0] <= edges[i + 1])
            if inside.any():
                curve[i] = ep[inside, 1].mean()
        by_method[method_label(spec)].append(curve)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    mid = (edges[:-1] + edges[1:]) / 2
    for m in _ordered(by_method):
        runs = np.vstack(by_method[m])
        med = np.nanmedian(runs, axis=0)
        q1, q3 = np.nanpercentile(runs, 25, axis=0), np.nanpercentile(runs, 75, axis=0)
        ax.plot(mid, med, label=f"{m} (n={len(runs)})")
        ax.fill_between(mid, q1, q3, alpha=0.2)
    ax.set_xlabel("training step")
    ax.set_ylabel("true episode return")
    ax.set_title(s.name, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

"""The simulator-free benchmark (paper Fig. 1 and 2), through the server.

A reward that is a fixed function of the features, spread evenly over ``[lo, hi)``,
perturbed by GCM noise on ``n_r`` bins. For each ``n_o`` of the sweep a DRC session (known
range, ``n_o`` bins) trains ``rounds`` rounds; its reconstruction error is measured on a
fresh held-out batch (inference only), so it is the critic's error, not the training
samples'. A GDRC session with the same candidates trains on the same rounds; its
cross-entropy per candidate after the last round is Fig. 2, and its voted ``n_o`` and error
are reported next to the sweep.

By the paper's Theorem 1 the error is ~0 when ``n_o`` is ``n_r`` or a multiple of it, and
not otherwise; by Theorem 2 cross-entropy rises with ``n_o`` up to ``n_r``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from reward_critic.client import Client
from reward_critic.perturb import gcm_matrix

LO, HI = -1.0, 1.0


class Task:
    """Features ``x ~ U(-1, 1)^dim``; true reward the rank of a random tanh network's output
    (so rewards fill ``[LO, HI)`` evenly); GCM noise on ``n_r`` bins."""

    def __init__(self, n_r: int, omega: float, dim: int, seed: int) -> None:
        self.n_r, self.dim = n_r, dim
        rng = np.random.default_rng(seed)
        self.w: npt.NDArray[np.float64] = rng.normal(size=(dim, 16)) * 2.0 / np.sqrt(dim)
        self.v: npt.NDArray[np.float64] = rng.normal(size=16)
        self.reference = np.sort(self._z(rng.uniform(-1, 1, size=(100_000, dim))))
        self.matrix = gcm_matrix(n_r, omega, rng)
        self.width = (HI - LO) / n_r
        self.rng = np.random.default_rng(seed + 1)

    def _z(self, x: npt.NDArray[np.floating]) -> npt.NDArray[np.float64]:
        z: npt.NDArray[np.float64] = np.tanh(x @ self.w) @ self.v
        return z

    def draw(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, true reward, observed reward)`` of ``n`` fresh samples."""
        x = self.rng.uniform(-1, 1, size=(n, self.dim)).astype(np.float32)
        rank = np.searchsorted(self.reference, self._z(x)) / len(self.reference)
        r = LO + (HI - LO) * np.clip(rank, 0.0, 1.0 - 1e-6)
        y = np.minimum(((r - LO) / self.width).astype(int), self.n_r - 1)
        cum = np.cumsum(self.matrix[y], axis=1)
        y_obs = np.minimum((self.rng.random((n, 1)) > cum).sum(axis=1), self.n_r - 1)
        return x, r.astype(np.float32), (r + self.width * (y_obs - y)).astype(np.float32)


def _errors(task: Task, r_hat: np.ndarray, r: np.ndarray) -> dict[str, float]:
    err = np.abs(r_hat - r)
    return {"mae": float(err.mean()), "recovered": float(np.mean(err <= 0.05 * task.width))}


def sweep(client: Client, n_r: int, omega: float, candidates: Sequence[int], rounds: int, samples: int, dim: int, seed: int) -> dict[str, Any]:
    """Trains the DRC sweep and a GDRC session on the same rounds; returns their errors and GDRC's curve."""
    task = Task(n_r, omega, dim, seed)
    no_actions = np.zeros((samples, 0), dtype=np.float32)
    drc = {n: client.create_session(obs_dim=dim, act_dim=0, method="drc", n_bins=n, reward_range=(LO, HI), seed=seed) for n in candidates}
    gdrc = client.create_session(obs_dim=dim, act_dim=0, method="gdrc", bins="candidates", candidates=list(candidates), seed=seed)
    sessions = [*drc.values(), gdrc]
    try:
        for _ in range(rounds):
            x, _, r_obs = task.draw(samples)
            for s in sessions:
                s.correct(x, no_actions, r_obs, train=True)
        x, r, r_obs = task.draw(samples)  # held out: inference only
        stats = gdrc.stats()
        return {
            "n_r": n_r,
            "omega": omega,
            "observed": _errors(task, r_obs, r),
            "drc": {str(n): _errors(task, s.correct(x, no_actions, r_obs, train=False), r) for n, s in drc.items()},
            "gdrc": {
                **_errors(task, gdrc.correct(x, no_actions, r_obs, train=False), r),
                "chosen_bins": stats.chosen_bins,
                "votes": list(stats.votes),
                "reward_range": stats.reward_range,
            },
            "cross_entropy": dict(zip((str(n) for n in stats.candidates), stats.cross_entropy)),
        }
    finally:
        for s in sessions:
            s.delete()


def markdown(result: dict[str, Any]) -> str:
    s = result["settings"]
    out = [
        "# Synthetic benchmark (paper Fig. 1 and 2)",
        "",
        f"Settings: ω={s['omega']}, {s['rounds']} rounds of {s['samples']} samples, {s['dim']} features, seed {s['seed']}, "
        f"range [{LO}, {HI}), default critics (256x256, 40 Adam steps a round). Errors on a held-out batch.",
        "",
        "| n_r | observed MAE | DRC n_o=n_r MAE (recovered) | best DRC n_o | GDRC chosen n_o | GDRC MAE (recovered) |",
        "|---|---|---|---|---|---|",
    ]
    for r in result["sweeps"]:
        exact = r["drc"].get(str(r["n_r"]))
        best = min(r["drc"], key=lambda n: r["drc"][n]["mae"])
        exact_text = f"{exact['mae']:.4f} ({100 * exact['recovered']:.1f}%)" if exact else "–"
        out.append(
            f"| {r['n_r']} | {r['observed']['mae']:.4f} | {exact_text} | {best} | {r['gdrc']['chosen_bins']} | "
            f"{r['gdrc']['mae']:.4f} ({100 * r['gdrc']['recovered']:.1f}%) |"
        )
    out += ["", "![Fig. 1](fig1_reconstruction_error.png)", "![Fig. 2](fig2_cross_entropy.png)", ""]
    return "\n".join(out)


def plot(result: dict[str, Any], out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig1, ax1 = plt.subplots(figsize=(5.5, 3.8))
    fig2, ax2 = plt.subplots(figsize=(5.5, 3.8))
    for r in result["sweeps"]:
        ns = sorted(int(n) for n in r["drc"])
        line = ax1.plot(ns, [r["drc"][str(n)]["mae"] for n in ns], marker="o", label=f"DRC, n_r={r['n_r']}")[0]
        ax1.axhline(r["observed"]["mae"], color=line.get_color(), ls=":", lw=1)
        ax1.axvline(r["n_r"], color=line.get_color(), ls="--", lw=0.8)
        ce = sorted((int(n), v) for n, v in r["cross_entropy"].items())
        if ce:
            ax2.plot(*zip(*ce), marker="o", label=f"n_r={r['n_r']} (GDRC voted {r['gdrc']['chosen_bins']})")
            ax2.axvline(r["n_r"], color=ax2.lines[-1].get_color(), ls="--", lw=0.8)
    ax1.set(xlabel="n_o", ylabel="mean |r̂ − r| (held out)", title="Reconstruction error vs n_o (dotted: observed)")
    ax2.set(xlabel="n_o", ylabel="cross-entropy", title="GDRC cross-entropy vs n_o, last round")
    paths = []
    for fig, ax, name in ((fig1, ax1, "fig1_reconstruction_error.png"), (fig2, ax2, "fig2_cross_entropy.png")):
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        paths.append(out / name)
    return paths


def main(client: Client, args: argparse.Namespace) -> list[pathlib.Path]:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {k: getattr(args, k) for k in ("omega", "candidates", "rounds", "samples", "dim", "seed")}
    result = {
        "settings": settings,
        "sweeps": [sweep(client, n_r, args.omega, args.candidates, args.rounds, args.samples, args.dim, args.seed) for n_r in args.n_r],
    }
    (out / "synthetic.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "synthetic.md").write_text(markdown(result) + "\n")
    return [out / "synthetic.json", out / "synthetic.md", *plot(result, out)]

"""The MuJoCo replay suite: recorded rollouts, perturbed offline, streamed through the
server in rounds as the PPO callback streams them, with no RL in the loop.

It decides GDRC's defaults beside the synthetic selector suite. Per setting (env, rollout
seed, perturbation) and method it records the share of corrected rewards within 5% of a
bin of the true reward (GCM: the perturbation's bin; otherwise a tenth of the paper's
range) and the mean absolute error, per round and over the last third of the rounds.

Methods: ``none`` (the observed rewards), ``drc`` (told ``n_r`` and the range; GCM only),
``gdrc`` (the server's default, ``bins="lattice"``), ``gdrc_next`` (the same with
``next_obs`` among the critic's features, which the SB3 hooks send when a session asks for
them) and ``gdrc_candidates`` (the paper's ensemble, ``bins="candidates"``).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import pathlib
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import numpy as np
from reward_critic import perturb
from reward_critic.client import Client, Method, Session

from . import rollouts
from .methods import HOLD_ROUNDS
from .spec import Perturbation

#: A method is ``drc`` or ``gdrc`` with options: ``_next`` (features obs + action +
#: next_obs), ``_candidates`` (gdrc: the paper's ensemble), ``_post`` (the posterior
#: decoder, which weighs the observed reward), ``_hold`` (gdrc: a lattice found holds through
#: up to ``methods.HOLD_ROUNDS`` rounds that find none). For a round's cost: ``_hN`` (hidden
#: NxN), ``_sN`` (train_steps N), ``_lr2`` (lr 2e-3). Each sets only what it names; the rest
#: take the server's defaults, which for gdrc on the lattice are 128x128 at 2e-3 since
#: 2026-12-25 (``gdrc_h128_lr2`` is the default there; on an older server it was not).
METHODS = (
    "none", "drc", "gdrc", "gdrc_next", "gdrc_candidates", "drc_post", "gdrc_post", "drc_next", "drc_next_post", "gdrc_next_post",
    "gdrc_hold", "gdrc_h128", "gdrc_h64", "gdrc_s20", "gdrc_h128_lr2", "gdrc_s20_lr2", "gdrc_s10_lr2", "drc_h128",
    "gdrc_s80", "gdrc_s120", "gdrc_s200",
)
#: Envs outside the paper's four: high-dimensional observations (Ant 105 dims, most of them
#: contact forces; Humanoid 348) and rewards that depend on the next state (forward
#: velocity). Their GCM range is the rollout's own 1st-99th percentiles.
HIGH_DIM = ("Ant-v5", "Humanoid-v5")
WITH_NEXT_OBS = ("obs", "action", "next_obs")
GCM_GRID = tuple(Perturbation("gcm", omega=w, n_bins=n) for n in (6, 10, 16) for w in (0.1, 0.3, 0.5, 0.7))
CONTINUOUS = (
    Perturbation("gaussian", omega=0.4),
    Perturbation("uniform", omega=0.3),
    Perturbation("range_uniform", omega=0.3),
)


@dataclass(frozen=True)
class Setting:
    env_id: str
    seed: int
    steps: int
    perturbation: Perturbation
    round_size: int = 4000

    def key(self, method: str) -> str:
        p = self.perturbation
        return f"{self.env_id}|{self.seed}|{self.steps}|{self.round_size}|{p.kind}|{p.n_bins}|{p.omega}|{method}"


def perturbed(setting: Setting, rewards: np.ndarray) -> np.ndarray:
    """The rollout's clean rewards through the perturbation's own wrapper (seeded by the
    rollout seed), so the suite perturbs exactly as training does."""
    env = setting.perturbation.wrap(gym.make(setting.env_id), seed=setting.seed)
    try:
        return np.array([env.perturb(float(r)) for r in rewards], np.float32)
    finally:
        env.close()  # type: ignore[no-untyped-call, unused-ignore]  # untyped in gymnasium 1.2


def tolerance(setting: Setting) -> float:
    p = setting.perturbation
    lo, hi = p.range_for(setting.env_id)
    bins = p.n_bins if p.kind == "gcm" else 10
    assert bins is not None, "Perturbation requires n_bins for gcm"
    return 0.05 * (hi - lo) / bins


def _options(method: str) -> tuple[str, set[str]]:
    base, *options = method.split("_")
    return base, set(options)


def _session(client: Client, method: str, setting: Setting, obs_dim: int, act_dim: int) -> Session:
    p = setting.perturbation
    base, options = _options(method)
    kwargs: dict[str, Any] = dict(seed=setting.seed)
    if "next" in options:
        kwargs["features"] = WITH_NEXT_OBS
    if "post" in options:
        kwargs["decoder"] = "posterior"
    if "candidates" in options:
        kwargs["bins"] = "candidates"
    if "hold" in options:
        kwargs["lattice_hold"] = HOLD_ROUNDS
    for option in options:
        if re.fullmatch(r"h\d+", option):
            kwargs["hidden"] = (int(option[1:]),) * 2
        elif re.fullmatch(r"s\d+", option):
            kwargs["train_steps"] = int(option[1:])
    if "lr2" in options:
        kwargs["lr"] = 2e-3
    if base == "drc":
        kwargs.update(n_bins=p.n_bins, reward_range=p.range_for(setting.env_id))
    return client.create_session(obs_dim, act_dim, method=cast(Method, base), **kwargs)


def with_own_range(setting: Setting, rewards: np.ndarray) -> Setting:
    """An env without the paper's range gets the rollout's 1st-99th percentiles."""
    p = setting.perturbation
    if p.reward_range is not None or p.kind not in ("gcm", "range_uniform"):
        return setting
    try:
        perturb.preset_range_for(setting.env_id)
        return setting
    except ValueError:
        lo, hi = np.percentile(rewards, [1, 99])
        return dataclasses.replace(setting, perturbation=dataclasses.replace(p, reward_range=(float(lo), float(hi))))


def run_one(client: Client, setting: Setting, method: str, ro: rollouts.Rollout, observed: np.ndarray) -> dict[str, Any]:
    tol = tolerance(setting)
    n = setting.round_size
    rounds = len(observed) // n
    corrected = []
    per_round = []
    stats: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    session = None if method == "none" else _session(client, method, setting, ro.obs.shape[1], ro.actions.shape[1])
    try:
        for k in range(rounds):
            sl = slice(k * n, (k + 1) * n)
            # A pipelined hook corrects a round with the critic committed before it (stale by
            # one round) while the round trains: recorded beside the fresh correction.
            stale = observed[sl]
            if session is None:
                out = observed[sl]
            else:
                nxt = ro.next_obs[sl] if "next" in _options(method)[1] else None
                stale = session.correct(ro.obs[sl], ro.actions[sl], observed[sl], next_obs=nxt, train=False)
                answer = session.correction(ro.obs[sl], ro.actions[sl], observed[sl], next_obs=nxt, train=True)
                out, out_held = answer.rewards, answer.held
                st = session.stats()
                check = st.self_check
                stats.append(dict(chosen_bins=st.chosen_bins, regime=st.regime, lattice_spacing=st.lattice_spacing, lattice_confidence=st.lattice_confidence,
                                  agreement=check.agreement if check else None, base_rate=check.base_rate if check else None,
                                  noise=check.noise if check else None, held=out_held))
            corrected.append(out)
            err = np.abs(out - ro.rewards[sl])
            per_round.append(dict(recovered=float((err < tol).mean()), mae=float(err.mean()),
                                  stale_recovered=float((np.abs(stale - ro.rewards[sl]) < tol).mean())))
    finally:
        if session is not None:
            session.delete()
    last = per_round[-max(1, rounds // 3):]
    p = setting.perturbation
    return dict(
        key=setting.key(method),
        env_id=setting.env_id,
        seed=setting.seed,
        steps=setting.steps,
        round_size=n,
        perturbation=dict(kind=p.kind, omega=p.omega, n_bins=p.n_bins),
        method=method,
        recovered=float(np.mean([r["recovered"] for r in last])),
        recovered_stale=float(np.mean([r["stale_recovered"] for r in last])),
        mae=float(np.mean([r["mae"] for r in last])),
        per_round=per_round,
        stats=stats,
        seconds=time.perf_counter() - t0,
    )


def done_keys(path: pathlib.Path) -> set[str]:
    if not path.exists():
        return set()
    keys = set()
    for line in path.read_text().splitlines():
        try:
            keys.add(json.loads(line)["key"])
        except (json.JSONDecodeError, KeyError):
            continue  # a torn last line
    return keys


def load(path: pathlib.Path) -> list[dict[str, Any]]:
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def _append(path: pathlib.Path, record: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def settings(envs: Sequence[str], seeds: Sequence[int], steps: int, perturbations: Iterable[Perturbation]) -> list[Setting]:
    return [Setting(e, s, steps, p) for e, s, p in itertools.product(envs, seeds, perturbations)]


def run(client: Client, todo: Sequence[Setting], methods: Sequence[str], out: pathlib.Path, log: Callable[[str], object] = print) -> int:
    """Runs every (setting, method) not yet in ``out``; returns how many ran."""
    done = done_keys(out)
    ran = 0
    for setting in todo:
        wanted = [m for m in methods if setting.key(m) not in done and not (m.startswith("drc") and setting.perturbation.kind != "gcm")]
        if not wanted:
            continue
        ro = rollouts.load_or_record(setting.env_id, setting.seed, setting.steps)
        setting = with_own_range(setting, ro.rewards)
        observed = perturbed(setting, ro.rewards)
        for m in wanted:
            rec = run_one(client, setting, m, ro, observed)
            _append(out, rec)
            ran += 1
            log(f"{setting.env_id} seed {setting.seed} {setting.perturbation.label} {m}: recovered {rec['recovered']:.3f} mae {rec['mae']:.4f} ({rec['seconds']:.0f} s)")
    return ran


#: A setting in :func:`table`: ``(env, seed, kind, n_bins, omega)``.
_Key = tuple[str, int, str, int | None, float]


def table(records: Sequence[dict[str, Any]]) -> dict[_Key, dict[str, dict[str, float]]]:
    """``{(env, seed, kind, n_bins, omega): {method: {recovered, mae}}}``."""
    out: dict[_Key, dict[str, dict[str, float]]] = {}
    for r in records:
        p = r["perturbation"]
        out.setdefault((r["env_id"], r["seed"], p["kind"], p["n_bins"], p["omega"]), {})[r["method"]] = dict(recovered=r["recovered"], mae=r["mae"])
    return out


def markdown(records: Sequence[dict[str, Any]]) -> str:
    """The GCM table (recovered share), the continuous table (MAE), and the tallies the
    defaults are judged by."""
    t = table(records)
    methods = [m for m in METHODS if any(m in v for v in t.values())]
    lines = ["| env | seed | perturbation | " + " | ".join(methods) + " |", "|" + " --- |" * (3 + len(methods))]
    gcm = sorted(k for k in t if k[2] == "gcm")
    within = {m: 0 for m in methods}
    for k in gcm:
        row = t[k]
        lines.append(f"| {k[0]} | {k[1]} | gcm n_r={k[3]} ω={k[4]} | " + " | ".join(f"{row[m]['recovered']:.3f}" if m in row else "" for m in methods) + " |")
        if "drc" in row:
            for m in methods:
                if m in row and row[m]["recovered"] >= row["drc"]["recovered"] - 0.05:
                    within[m] += 1
    lines += ["", f"GCM settings where a method is within 5 points of drc (of {sum(1 for k in gcm if 'drc' in t[k])}): "
              + ", ".join(f"{m} {within[m]}" for m in methods), ""]
    cont = sorted(k for k in t if k[2] != "gcm")
    if cont:
        lines += ["| env | seed | perturbation | " + " | ".join(f"{m} MAE" for m in methods) + " | gdrc vs none |", "|" + " --- |" * (4 + len(methods))]
        for k in cont:
            row = t[k]
            ratio = row["gdrc"]["mae"] / row["none"]["mae"] - 1 if "gdrc" in row and "none" in row else float("nan")
            lines.append(f"| {k[0]} | {k[1]} | {k[2]} ω={k[4]} | " + " | ".join(f"{row[m]['mae']:.4f}" if m in row else "" for m in methods) + f" | {ratio:+.1%} |")
    return "\n".join(lines) + "\n"


def plot(records: Sequence[dict[str, Any]], out: pathlib.Path) -> list[pathlib.Path]:
    """One figure per env: recovered share per GCM setting, by method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = table(records)
    paths = []
    for env in sorted({k[0] for k in t}):
        keys = sorted(k for k in t if k[0] == env and k[2] == "gcm")
        if not keys:
            continue
        fig, ax = plt.subplots(figsize=(max(6, 0.5 * len(keys)), 3.5))
        x = np.arange(len(keys))
        methods = [m for m in METHODS if any(m in t[k] for k in keys)]
        for i, m in enumerate(methods):
            ax.bar(x + (i - len(methods) / 2 + 0.5) * 0.2, [t[k].get(m, {}).get("recovered", np.nan) for k in keys], 0.2, label=m)
        ax.set_xticks(x, [f"s{k[1]} n{k[3]} ω{k[4]}" for k in keys], rotation=70, fontsize=7)
        ax.set_ylabel("recovered (last third)")
        ax.set_ylim(0, 1)
        ax.set_title(f"{env}: GCM replay suite")
        ax.legend(fontsize=7, ncol=len(methods))
        fig.tight_layout()
        out.mkdir(parents=True, exist_ok=True)
        p = out / f"replay-{env}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths

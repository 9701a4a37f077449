"""The replay suite's three bars for the default correction, on one machine's rollouts.

    python benchmarks/replay_bars.py benchmarks/results/replay_rerecorded.jsonl \
        benchmarks/results/replay_current.jsonl benchmarks/results/replay_highdim.jsonl

Every file is a replay results file (JSON lines; one record per setting and method). The
settings are matched by key, so files from other machines' rollouts must not be mixed in
(the rollouts differ between machines). ``--old FILE`` names the records of the default as
it was before (method ``gdrc`` there); the current default is method ``gdrc`` in the other
files. Printed:

1. every setting: the default's recovered share against the observed one (``none``),
   and the settings where it is more than 1 point below;
2. the GCM settings: the default against the old default (at most 1 point below);
3. the GCM settings of the four suite envs: the default within 5 points of DRC;
4. every round, the first included (bars 1-3 score the last third of the rounds): per
   setting, the default's share in each round against the observed share of that round;
   the settings with a round more than 1 point below, and which round is worst.
"""

from __future__ import annotations

import argparse
import collections
import pathlib
import statistics

from reward_critic_experiments import replay

SUITE_ENVS = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Reacher-v5")


def records(paths: list[str]) -> dict[tuple[str, str], dict]:
    """``(setting, method) -> record``; a later file's record of a pair wins."""
    out = {}
    for path in paths:
        for r in replay.load(pathlib.Path(path)):
            out[(r["key"].rsplit("|", 1)[0], r["method"])] = r
    return out


def label(r: dict) -> str:
    p = r["perturbation"]
    n = f" n_r {p['n_bins']}" if p.get("n_bins") else ""
    return f"{r['env_id']} {p['kind']}{n} w {p['omega']}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", help="results files with none, gdrc (the current default) and drc")
    ap.add_argument("--old", help="results file whose gdrc records are the old default")
    args = ap.parse_args()
    current = records(args.results)
    earlier = records([args.old]) if args.old else {}
    # `none` does not change with the server, so the old default's file may hold it too.
    observed = {s: r for (s, m), r in {**earlier, **current}.items() if m == "none"}
    old = {s: r for (s, m), r in earlier.items() if m == "gdrc"}
    settings = sorted({s for s, _ in current})

    below, gaps, by_env = [], [], collections.Counter()
    for s in settings:
        d, n = current.get((s, "gdrc")), observed.get(s)
        if d is None or n is None:
            continue
        gap = d["recovered"] - n["recovered"]
        gaps.append(gap)
        by_env[d["env_id"]] += 1
        if gap < -0.01:
            below.append(f"{label(d)}: {d['recovered']:.3f} against {n['recovered']:.3f} observed")
    print(f"1. default against the observed share: {len(gaps)} settings {dict(by_env)}")
    if gaps:
        print(f"   default minus observed: median {statistics.median(gaps):+.4f}, min {min(gaps):+.4f}")
    print(f"   more than 1 point below: {len(below)}", *below, sep="\n     ")

    diffs, worse = [], []
    for s, o in old.items():
        d = current.get((s, "gdrc"))
        if d is None or o["perturbation"]["kind"] != "gcm":
            continue
        diffs.append(d["recovered"] - o["recovered"])
        if diffs[-1] < -0.01:
            worse.append(f"{label(d)}: {d['recovered']:.3f} against {o['recovered']:.3f}")
    if diffs:
        print(f"2. default against the old default, GCM: {len(diffs)} settings, median {statistics.median(diffs):+.4f}, "
              f"min {min(diffs):+.4f}, max {max(diffs):+.4f}; more than 1 point below: {len(worse)}", *worse, sep="\n     ")

    within, above, total, misses, per_env = 0, 0, 0, [], collections.Counter()
    for s in settings:
        d, c = current.get((s, "gdrc")), current.get((s, "drc"))
        if d is None or c is None or d["env_id"] not in SUITE_ENVS or d["perturbation"]["kind"] != "gcm":
            continue
        total += 1
        ok = d["recovered"] >= c["recovered"] - 0.05
        within += ok
        above += d["recovered"] > c["recovered"]
        per_env[d["env_id"]] += ok
        if not ok:
            misses.append(f"{label(d)}: {d['recovered']:.3f} against DRC {c['recovered']:.3f}")
    print(f"3. default within 5 points of DRC: {within} of {total}, above DRC in {above}; per env {dict(per_env)}",
          *misses, sep="\n     ")

    every_round(settings, current, observed)


def every_round(settings: list[str], current: dict[tuple[str, str], dict], observed: dict[str, dict]) -> None:
    """Bar 4: the default's share in every round, against the observed share of that round."""
    scored, low, first_low, worst_first = 0, [], 0, []
    for s in settings:
        d, n = current.get((s, "gdrc")), observed.get(s)
        if d is None or n is None or not d.get("per_round") or d["per_round"][0].get("recovered") is None:
            continue
        gaps = [r["recovered"] - o["recovered"] for r, o in zip(d["per_round"], n["per_round"])]
        scored += 1
        first_low += gaps[0] < -0.01
        worst = min(range(len(gaps)), key=lambda i: gaps[i])
        if gaps[worst] < -0.01:
            low.append(f"{label(d)}: round {worst + 1} {gaps[worst]:+.3f} (round 1 {gaps[0]:+.3f})")
        worst_first.append(gaps[0])
    print(f"4. every round: {scored} settings scored; a round more than 1 point below the observed share in {len(low)}, "
          f"round 1 among them in {first_low}")
    if worst_first:
        print(f"   round 1, default minus observed: median {statistics.median(worst_first):+.4f}, min {min(worst_first):+.4f}")
    print(*low, sep="\n     ")


if __name__ == "__main__":
    main()

"""The break-even gate's replay A/B: every round of every setting, before and with the gate.

    python benchmarks/gate_ab.py BEFORE.jsonl WITH.jsonl

Both files are replay results files (``python -m reward_critic_experiments replay``) on the
same rollouts, each holding ``none`` and the methods compared. Printed per method and arm:
rounds more than 1 point below the observed share of that round (of all rounds), the worst
such round, the mean over all rounds of the share minus the observed share (``recovered``:
the round corrected by the critic that trained on it, as the PPO callback gets it), and the
same for ``stale_recovered`` (corrected by the critic committed before the round, as the
off-policy hook gets it). Then the settings where the two arms differ most.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics

from reward_critic_experiments import replay


def by_setting(path: str) -> dict[tuple[str, str], dict]:
    return {(r["key"].rsplit("|", 1)[0], r["method"]): r for r in replay.load(pathlib.Path(path))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before")
    ap.add_argument("after")
    args = ap.parse_args()
    arms = {"before": by_setting(args.before), "gate": by_setting(args.after)}
    # Only the settings both files hold (a partial run compares on what it has).
    done = {s for (s, m) in arms["gate"] if m != "none"}
    observed = {s: r for (s, m), r in arms["before"].items() if m == "none" and s in done}
    methods = sorted({m for (_, m) in arms["before"]} - {"none"})
    for field in ("recovered", "stale_recovered"):
        print(f"\n{field}:")
        for method in methods:
            for arm, records in arms.items():
                gaps, last = [], []
                for s, obs in observed.items():
                    r = records.get((s, method))
                    if r is None:
                        continue
                    rounds = [(p[field], o["recovered"]) for p, o in zip(r["per_round"], obs["per_round"])]
                    gaps.extend((s, k + 1, c - o) for k, (c, o) in enumerate(rounds))
                    last.append(r["recovered"] - obs["recovered"])
                if not gaps:
                    continue
                below = [g for g in gaps if g[2] < -0.01]
                worst = min(gaps, key=lambda g: g[2])
                print(
                    f"  {method:5} {arm:6} settings {len(last):3}  rounds below -1 pt {len(below):3}/{len(gaps)}"
                    f"  worst {100 * worst[2]:+6.1f} ({worst[0]} round {worst[1]})"
                    f"  mean over rounds {100 * statistics.fmean(g[2] for g in gaps):+5.1f}"
                    f"  last third {100 * statistics.fmean(last):+5.1f}"
                )
    print("\nlargest differences, gate minus before (recovered, per round):")
    diffs = []
    for s in observed:
        for method in methods:
            b, a = arms["before"].get((s, method)), arms["gate"].get((s, method))
            if a and b:
                for k, (pb, pa) in enumerate(zip(b["per_round"], a["per_round"])):
                    diffs.append((pa["recovered"] - pb["recovered"], s, method, k + 1))
    diffs.sort()
    for d, s, method, k in diffs[:8] + diffs[-8:]:
        print(f"  {100 * d:+6.1f}  {method:5} {s} round {k}")


if __name__ == "__main__":
    main()

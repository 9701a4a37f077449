"""The replay suite's bars for cheaper lattice critics, against the default before them.

    python benchmarks/round_compute_bars.py benchmarks/results/round_compute/replay_before.jsonl \
        benchmarks/results/round_compute/replay_h128_lr2.jsonl benchmarks/results/round_compute/replay_h128.jsonl

The first file holds ``none``, ``gdrc`` (the default before) and ``drc`` (told the
discretization, the paper's 256x256 at 1e-3) on the 48 GCM settings; each further file one
variant of ``gdrc`` (any method name starting ``gdrc``) on the same rollouts. Per file, over
the GCM settings: the mean recovered share; how many are within 5 points of DRC and above
it; the settings more than 1 point below the observed share (``none``); and the settings
with a round more than 1 point below that round's observed share (every round scored, the
first included), with the worst of them.
"""

from __future__ import annotations

import argparse
import json
import statistics


def load(path: str) -> dict[tuple[str, str], dict]:
    out = {}
    with open(path) as f:
        for line in f:
            r = json.loads(line)
            method = "gdrc" if r["method"].startswith("gdrc") else r["method"]
            out[(r["key"].rsplit("|", 1)[0], method)] = r
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("before", help="none, gdrc and drc records")
    ap.add_argument("variants", nargs="*", help="one gdrc variant a file")
    args = ap.parse_args()
    before = load(args.before)
    for path in [args.before, *args.variants]:
        current = load(path)
        settings = sorted(s for (s, m) in current if m == "gdrc" and "|gcm|" in s)
        share = {s: current[(s, "gdrc")]["recovered"] for s in settings}
        within = sum(share[s] >= before[(s, "drc")]["recovered"] - 0.05 for s in settings)
        above = sum(share[s] > before[(s, "drc")]["recovered"] for s in settings)
        below = [s for s in settings if share[s] < before[(s, "none")]["recovered"] - 0.01]
        against_before = [share[s] - before[(s, "gdrc")]["recovered"] for s in settings]
        worst = []
        for s in settings:
            rounds = [a["recovered"] - b["recovered"] for a, b in zip(current[(s, "gdrc")]["per_round"], before[(s, "none")]["per_round"])]
            i = min(range(len(rounds)), key=rounds.__getitem__)
            if rounds[i] < -0.01:
                worst.append((rounds[i], i + 1, s.replace("|0|56000|4000|gcm", "")))
        print(
            f"{path}: {len(settings)} GCM settings, mean recovered {statistics.mean(share.values()):.4f}; "
            f"against the default before: median {100 * statistics.median(against_before):+.1f}, "
            f"least {100 * min(against_before):+.1f} points; within 5 points of DRC {within}, above DRC {above}; "
            f"more than 1 point below the observed share: {len(below)} {below}; "
            f"a round more than 1 point below its observed share: {len(worst)} settings "
            f"(round 1 the worst in {sum(w[1] == 1 for w in worst)})"
        )
        for d, r, s in sorted(worst)[:5]:
            print(f"    {s}: round {r}, {100 * d:+.1f} points")


if __name__ == "__main__":
    main()

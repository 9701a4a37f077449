"""Medians per server and variant of a ``ppo_overhead_ab.sh`` output, as a markdown table.

    python benchmarks/ppo_overhead_summary.py OUT old,new

The ratio column divides by the median of every plain-PPO run, both servers' together.
"""

from __future__ import annotations

import re
import statistics
import sys

TURN = re.compile(r"=== rep \d+ server (\w+)")
RUN = re.compile(
    r"repeat 0 (.+?): ([\d.]+) s \(cpu: PPO ([\d.]+) s, server ([\d.]+) s; in hook ([\d.]+) s, flush ([\d.]+) s\)"
)
VARIANTS = ("plain PPO", "PPO + GDRC (lattice)", "PPO + GDRC pipelined")


def main() -> None:
    path, sides = sys.argv[1], sys.argv[2].split(",")
    runs: dict[tuple[str, str], list[tuple[float, ...]]] = {}
    side = ""
    for line in open(path):
        if m := TURN.match(line):
            side = m.group(1)
        elif m := RUN.match(line):
            runs.setdefault((side, m.group(1)), []).append(tuple(float(m.group(i)) for i in range(2, 7)))
    plain = [r[0] for (_, v), rs in runs.items() if v == "plain PPO" for r in rs]
    base = statistics.median(plain)
    print(f"plain PPO, both servers' runs: median {base:.1f} s ({', '.join(f'{x:.1f}' for x in plain)})\n")
    print("| server | variant | median s (runs) | x plain (median of every plain run) "
          "| in the callback s | flush s | PPO cpu s | server cpu s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for v in VARIANTS:
        for s in sides:
            rs = runs.get((s, v), [])
            if not rs:
                continue
            wall, own, server, hook, flush = (statistics.median(r[i] for r in rs) for i in range(5))
            walls = ", ".join(f"{r[0]:.1f}" for r in rs)
            print(f"| {s} | {v} | {wall:.1f} ({walls}) | {wall / base:.2f} | {hook:.2f} | {flush:.2f} | {own:.1f} | {server:.1f} |")


if __name__ == "__main__":
    main()

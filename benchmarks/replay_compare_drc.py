"""Compares a DRC re-run of the MuJoCo replay suite (argv[1]) with the DRC recorded in
benchmarks/results/replay.jsonl, setting by setting. Run from the repository root:

    python benchmarks/replay_compare_drc.py benchmarks/results/replay_drc_clipped.jsonl
"""

import json
import pathlib
import statistics
import sys


def load(path: str) -> dict[str, dict]:
    return {r["key"]: r for r in map(json.loads, pathlib.Path(path).read_text().splitlines())}


def main() -> None:
    old, new = load("benchmarks/results/replay.jsonl"), load(sys.argv[1])
    changes = []
    for key, r in new.items():
        if key in old and r["perturbation"]["kind"] == "gcm":
            p = r["perturbation"]
            changes.append((r["recovered"] - old[key]["recovered"], r["env_id"], p["n_bins"], p["omega"], old[key]["recovered"], r["recovered"]))
    moved = [c for c in changes if abs(c[0]) > 0.001]
    print(f"{len(changes)} GCM settings; DRC's recovered share moved by more than 0.1 point in {len(moved)}")
    for d, env, n_r, omega, before, after in sorted(moved, key=lambda c: -abs(c[0]))[:20]:
        print(f"  {env} n_r={n_r} w={omega}: {before:.3f} -> {after:.3f} ({d:+.3f})")
    ds = [c[0] for c in changes]
    print(f"median change {statistics.median(ds):+.4f}, min {min(ds):+.4f}, max {max(ds):+.4f}")


if __name__ == "__main__":
    main()

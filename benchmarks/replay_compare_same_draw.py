"""GDRC against DRC on the same noise draw of the MuJoCo replay suite (the one after issue
15's defect 2), and GDRC against its own figures on the old draw. Run from the repository root:

    python benchmarks/replay_compare_same_draw.py
"""

import collections
import json
import pathlib
import statistics


def load(path: str) -> dict[str, dict]:
    return {r["key"]: r for r in map(json.loads, pathlib.Path(path).read_text().splitlines())}


def main() -> None:
    old = load("benchmarks/results/replay.jsonl")
    drc = load("benchmarks/results/replay_drc_clipped.jsonl")
    gdrc = load("benchmarks/results/replay_gdrc_new_noise.jsonl")
    within, above, per_env, misses, moved = 0, 0, collections.Counter(), [], []
    pairs = [(g, drc[key.removesuffix("gdrc") + "drc"]) for key, g in gdrc.items() if key.removesuffix("gdrc") + "drc" in drc]
    for g, d in pairs:
        ok = g["recovered"] >= d["recovered"] - 0.05
        within, above = within + ok, above + (g["recovered"] > d["recovered"])
        per_env[g["env_id"]] += ok
        p = g["perturbation"]
        if not ok:
            misses.append(f"{g['env_id']} n_r={p['n_bins']} w={p['omega']}: {g['recovered']:.3f} vs {d['recovered']:.3f}")
        if g["key"] in old:
            moved.append(g["recovered"] - old[g["key"]]["recovered"])
    print(f"GDRC within 5 points of DRC (same draw): {within}/{len(pairs)}, above DRC in {above}; per env {dict(per_env)}")
    print("misses:", *misses, sep="\n  ")
    print(f"GDRC against the old draw: median {statistics.median(moved):+.4f}, min {min(moved):+.4f}, max {max(moved):+.4f}")


if __name__ == "__main__":
    main()

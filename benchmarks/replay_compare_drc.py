"""Compares a DRC re-run of the MuJoCo replay suite (argv[1]) with the DRC and GDRC
recorded in benchmarks/results/replay.jsonl; run from the repository root:
    python benchmarks/replay_compare_drc.py benchmarks/results/replay_drc_clipped.jsonl
"""
import json, sys, collections
old = {}
for line in open("benchmarks/results/replay.jsonl"):
    r = json.loads(line); old[r["key"]] = r
new = [json.loads(l) for l in open(sys.argv[1])]
rows = []
within_old = within_new = n = 0
for r in new:
    o = old.get(r["key"])
    if o is None: continue
    g = old.get(r["key"].rsplit("|", 1)[0] + "|gdrc")
    d = r["recovered"] - o["recovered"]
    rows.append((r["env_id"], r["perturbation"].get("n_bins"), r["perturbation"]["omega"], r["perturbation"]["kind"], o["recovered"], r["recovered"], d, o["mae"], r["mae"]))
    if r["perturbation"]["kind"] == "gcm" and g is not None:
        n += 1
        within_old += g["recovered"] >= o["recovered"] - 0.05
        within_new += g["recovered"] >= r["recovered"] - 0.05
changed = [x for x in rows if abs(x[6]) > 0.001]
print(f"settings {len(rows)}, DRC recovered changed by >0.001 in {len(changed)}")
for x in sorted(changed, key=lambda x: -abs(x[6]))[:20]:
    print("  %s n_r=%s w=%s %s: %.3f -> %.3f (%+.3f), mae %.4f -> %.4f" % x)
print(f"GDRC within 5 points of DRC: {within_old}/{n} with the old DRC, {within_new}/{n} with the clipped one")
ups = [x[6] for x in rows if x[3]=="gcm"]
import statistics
print("median change (gcm):", statistics.median(ups) if ups else None, "max", max(ups) if ups else None, "min", min(ups) if ups else None)

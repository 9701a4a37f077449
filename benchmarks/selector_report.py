"""Summarises benchmarks/results/selector_suite.csv (from examples/selector_suite.rs) as
markdown: per selector and range estimate, how often GDRC's final vote was n_r, a
multiple of it, or wrong, and how much of the DRC ceiling it recovered.

    python3 benchmarks/selector_report.py benchmarks/results/selector_suite.csv
"""

import collections
import csv
import statistics
import sys


def main(path):
    rows = list(csv.DictReader(open(path)))
    gcm = [r for r in rows if r["noise"] == "gcm"]
    cand = lambda r: int(r["n_r"]) in range(2, 19, 2)  # noqa: E731  n_r is a default candidate
    groups = collections.defaultdict(list)
    for r in gcm:
        groups[(r["selector"], r["range_estimate"])].append(r)
    print("| selector | range | settings | n_r | multiple | wrong | recovered (mean) | ceiling (mean) | observed (mean) | recovered where n_r is a candidate | its ceiling | rounds to settle (median, n_r candidate and found) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for (sel, est), rs in sorted(groups.items()):
        k = collections.Counter(r["kind"] for r in rs)
        mean = lambda key, rr=rs: statistics.mean(float(r[key]) for r in rr)  # noqa: E731
        inset = [r for r in rs if cand(r)]
        found = [int(r["settled_round"]) for r in inset if r["kind"] == "right"]
        print(f"| {sel} | {est} | {len(rs)} | {k['right']} | {k['multiple']} | {k['wrong']} | {mean('share'):.3f} | {mean('ceiling_share'):.3f} | {mean('observed_share'):.3f} "
              f"| {mean('share', inset):.3f} | {mean('ceiling_share', inset):.3f} | {statistics.median(found) if found else '-'} |")
    print()
    print("By n_r (recovered share; `*` marks n_r or a multiple chosen), knee vs paper, each range estimate:")
    print()
    ests = sorted({r["range_estimate"] for r in gcm})
    print("| n_r | " + " | ".join(f"paper {e} | knee {e}" for e in ests) + " | ceiling |")
    print("| --- |" + " --- |" * (2 * len(ests) + 1))
    by_nr = collections.defaultdict(list)
    for r in gcm:
        by_nr[int(r["n_r"])].append(r)
    for n_r in sorted(by_nr):
        cells = []
        for e in ests:
            for sel in ("Paper", "Knee"):
                rs = [r for r in by_nr[n_r] if r["selector"] == sel and r["range_estimate"] == e]
                hits = sum(r["kind"] != "wrong" for r in rs)
                cells.append(f"{statistics.mean(float(r['share']) for r in rs):.2f} ({hits}/{len(rs)}*)")
        ceil = statistics.mean(float(r["ceiling_share"]) for r in by_nr[n_r])
        print(f"| {n_r} | " + " | ".join(cells) + f" | {ceil:.2f} |")
    other = [r for r in rows if r["noise"] != "gcm"]
    if other:
        print()
        print("Continuous perturbations (only the error matters): mean absolute error of the corrected reward.")
        print()
        print("| noise | parameter | selector | range | MAE | observed MAE |")
        print("| --- | --- | --- | --- | --- | --- |")
        for r in other:
            print(f"| {r['noise']} | {r['omega']} | {r['selector']} | {r['range_estimate']} | {float(r['mae']):.4f} | {float(r['observed_mae']):.4f} |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/selector_suite.csv")

"""Inference latency while rounds train: small ``train=False`` calls to one session while
four other sessions train rounds back to back, on each given server binary, in
alternating blocks (so the binaries see the same machine state).

    .venv/bin/python benchmarks/inference_while_training.py OLD_BINARY NEW_BINARY \
        [--blocks 4] [--seconds 20] [--out benchmarks/results/inference_while_training.json]

Prints p50/p99 of the inference calls per binary (medians over blocks) and the rounds the
trainers finished meanwhile.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import tempfile
import threading
import time

import numpy as np
import reward_critic as rc

OBS, ACT, ROUND = 11, 3, 4000
INFER_ROWS = 64


def start(binary: str, data: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([binary, "--listen", "127.0.0.1:0", "--data-dir", data, "--max-concurrent-rounds", "2"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    addr = line.split()[-1]
    while subprocess.run([binary, "--health-check", "--listen", addr], capture_output=True).returncode != 0:
        time.sleep(0.05)
    return proc, addr


def block(binary: str, seconds: float, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as data:
        proc, addr = start(binary, data)
        try:
            with rc.Client(addr) as client:
                def batch(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
                    obs, act = rng.normal(size=(n, OBS)), rng.normal(size=(n, ACT))
                    return obs, act, np.floor(obs[:, 0] * 2) + (rng.random(n) < 0.3)

                infer = client.create_session(obs_dim=OBS, act_dim=ACT, method="drc", n_bins=10, reward_range=(-5, 5))
                infer.correct(*batch(ROUND))  # one round: a trained critic answers
                trainers = [client.create_session(obs_dim=OBS, act_dim=ACT, method="gdrc", seed=i) for i in range(4)]
                stop = threading.Event()
                rounds = [0] * len(trainers)

                def train(i: int) -> None:
                    data = batch(ROUND)
                    while not stop.is_set():
                        trainers[i].correct(*data)
                        rounds[i] += 1

                threads = [threading.Thread(target=train, args=(i,)) for i in range(len(trainers))]
                for t in threads:
                    t.start()
                time.sleep(2.0)  # every trainer inside a round
                lat = []
                small = batch(INFER_ROWS)
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    t0 = time.perf_counter()
                    infer.correct(*small, train=False)
                    lat.append(time.perf_counter() - t0)
                stop.set()
                for t in threads:
                    t.join()
        finally:
            proc.terminate()
            proc.wait(timeout=60)
    ms = np.array(lat) * 1e3
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)), "calls": len(ms), "rounds": sum(rounds)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("binaries", nargs="+")
    ap.add_argument("--blocks", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--out")
    args = ap.parse_args()
    runs: dict[str, list[dict[str, float]]] = {b: [] for b in args.binaries}
    for k in range(args.blocks):
        for b in args.binaries:
            r = block(b, args.seconds, k)
            runs[b].append(r)
            print(f"block {k} {b}: p50 {r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms, {r['calls']} calls, {r['rounds']} rounds", flush=True)
    summary = {b: {key: float(np.median([r[key] for r in rs])) for key in ("p50_ms", "p99_ms", "calls", "rounds")} for b, rs in runs.items()}
    for b, s in summary.items():
        print(f"median {b}: p50 {s['p50_ms']:.2f} ms, p99 {s['p99_ms']:.2f} ms, {s['calls']:.0f} calls, {s['rounds']:.0f} rounds")
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps({"blocks": runs, "median": summary}, indent=1))


if __name__ == "__main__":
    main()

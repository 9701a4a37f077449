"""Inference latency while rounds train: ``train=False`` calls of each ``--rows`` size to one
session, alone and while four other sessions train rounds back to back, on each given server
binary, in alternating blocks (so the binaries see the same machine state).

    .venv/bin/python benchmarks/inference_while_training.py OLD_BINARY NEW_BINARY \
        [--blocks 4] [--seconds 20] [--rows 1 4000] [--server-arg=--max-concurrent-rounds=2] \
        [--out benchmarks/results/inference_while_training.json]

Prints p50/p99 of the inference calls per binary, size and load (medians over blocks) and
the rounds the trainers finished meanwhile.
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


def start(binary: str, data: str, server_args: list[str]) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([binary, "--listen", "127.0.0.1:0", "--data-dir", data, *server_args],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    addr = line.split()[-1]
    while subprocess.run([binary, "--health-check", "--listen", addr], capture_output=True).returncode != 0:
        time.sleep(0.05)
    return proc, addr


def latencies(session: rc.Session, data: tuple[np.ndarray, np.ndarray, np.ndarray], seconds: float) -> dict[str, float]:
    lat = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.perf_counter()
        session.correct(*data, train=False)
        lat.append(time.perf_counter() - t0)
    ms = np.array(lat) * 1e3
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)), "calls": len(ms)}


def block(binary: str, seconds: float, seed: int, sizes: list[int], server_args: list[str]) -> dict[str, dict[str, float]]:
    """Per ``alone/ROWS`` and ``training/ROWS``: the latencies of that call size."""
    rng = np.random.default_rng(seed)
    out: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as data:
        proc, addr = start(binary, data, server_args)
        try:
            with rc.Client(addr) as client:
                def batch(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
                    obs, act = rng.normal(size=(n, OBS)), rng.normal(size=(n, ACT))
                    return obs, act, np.floor(obs[:, 0] * 2) + (rng.random(n) < 0.3)

                infer = client.create_session(obs_dim=OBS, act_dim=ACT, method="drc", n_bins=10, reward_range=(-5, 5))
                infer.correct(*batch(ROUND))  # one round: a trained critic answers
                calls = {n: batch(n) for n in sizes}
                for n in sizes:
                    out[f"alone/{n}"] = latencies(infer, calls[n], seconds)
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
                for n in sizes:
                    out[f"training/{n}"] = latencies(infer, calls[n], seconds)
                stop.set()
                for t in threads:
                    t.join()
        finally:
            proc.terminate()
            proc.wait(timeout=60)
    for n in sizes:
        out[f"training/{n}"]["rounds"] = sum(rounds)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("binaries", nargs="+")
    ap.add_argument("--blocks", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=20.0, help="per call size and load")
    ap.add_argument("--rows", type=int, nargs="+", default=[INFER_ROWS], help="call sizes")
    ap.add_argument("--server-arg", action="append", default=[], help="a flag for every server (repeat)")
    ap.add_argument("--out")
    args = ap.parse_args()
    runs: dict[str, list[dict[str, dict[str, float]]]] = {b: [] for b in args.binaries}
    for k in range(args.blocks):
        for b in args.binaries:
            r = block(b, args.seconds, k, args.rows, args.server_arg)
            runs[b].append(r)
            for case, v in r.items():
                print(f"block {k} {b} {case}: p50 {v['p50_ms']:.2f} ms, p99 {v['p99_ms']:.2f} ms, {v['calls']} calls", flush=True)
    summary = {b: {case: {key: float(np.median([r[case][key] for r in rs])) for key in rs[0][case]} for case in rs[0]}
               for b, rs in runs.items()}
    for b, cases in summary.items():
        for case, v in cases.items():
            print(f"median {b} {case}: p50 {v['p50_ms']:.2f} ms, p99 {v['p99_ms']:.2f} ms, {v['calls']:.0f} calls")
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps({"blocks": runs, "median": summary}, indent=1))


if __name__ == "__main__":
    main()

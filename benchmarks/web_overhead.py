"""Does the live page cost a training round anything? Times GDRC rounds (the default
config, 2000 samples each) on one server, alternating blocks without and with a poller that
asks for what the page asks (the session list and the session's detail from round 0, i.e.
the whole history every time, where the page asks only for new rounds), by default 20
times a second, 20x the page's own rate (`--interval 1` is the page's).

    python benchmarks/web_overhead.py --rounds 40 --out benchmarks/results/web_overhead.json

Prints and writes the median round time of each condition and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

import numpy as np
import reward_critic as rc

REPO = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=40, help="rounds per condition")
    ap.add_argument("--block", type=int, default=5, help="rounds per alternating block")
    ap.add_argument("--interval", type=float, default=0.05, help="seconds between polls (the page: 1.0)")
    ap.add_argument("--out", type=pathlib.Path)
    args = ap.parse_args()
    binary = str(REPO / "target" / "release" / "reward-critic-server")
    with tempfile.TemporaryDirectory() as data:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            http_port = s.getsockname()[1]
        proc = subprocess.Popen(
            [binary, "--listen", "127.0.0.1:0", "--data-dir", data, "--metrics-listen", f"127.0.0.1:{http_port}"],
            stdout=subprocess.PIPE,
            env={**os.environ, "RUST_LOG": "warn"},
            text=True,
        )
        address = proc.stdout.readline().split()[-1]
        time.sleep(0.5)
        try:
            with rc.Client(address) as client:
                session = client.create_session(11, 3, method="gdrc", seed=0)
                rng = np.random.default_rng(0)
                stop = threading.Event()
                polls = [0]

                def poll() -> None:
                    base = f"http://127.0.0.1:{http_port}"
                    while not stop.is_set():
                        for path in ("/api/sessions", f"/api/sessions/{session.id}?after_round=0"):
                            urllib.request.urlopen(base + path, timeout=10).read()
                        polls[0] += 1
                        time.sleep(args.interval)

                times: dict[str, list[float]] = {"without": [], "with": []}
                poller: threading.Thread | None = None
                for block in range(2 * args.rounds // args.block):
                    cond = "with" if block % 2 else "without"
                    if cond == "with":
                        stop.clear()
                        poller = threading.Thread(target=poll, daemon=True)
                        poller.start()
                    for _ in range(args.block):
                        obs, act = rng.normal(size=(2000, 11)), rng.normal(size=(2000, 3))
                        rewards = np.round(rng.normal(size=2000) * 2) / 2
                        t = time.perf_counter()
                        session.correct(obs, act, rewards)
                        times[cond].append(time.perf_counter() - t)
                    if poller is not None:
                        stop.set()
                        poller.join()
                        poller = None
        finally:
            proc.terminate()
            proc.wait()
    med = {k: statistics.median(v) for k, v in times.items()}
    result = {
        "machine": "2-core AMD EPYC VM" if "AMD EPYC" in pathlib.Path("/proc/cpuinfo").read_text() else "unknown",
        "rounds_per_condition": args.rounds,
        "poll_interval_seconds": args.interval,
        "spread_without": [min(times["without"]), max(times["without"])],
        "median_round_seconds": med,
        "ratio_with_over_without": med["with"] / med["without"],
        "page_polls": polls[0],
        "command": " ".join(sys.argv),
    }
    print(json.dumps(result, indent=2))
    if args.out:
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()

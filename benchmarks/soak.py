"""A bounded soak: create / train / stream / infer / delete cycles from several clients
against a fresh server on loopback, with the server's RSS and open file descriptors
sampled as it goes. It stops by itself after --seconds.

    python benchmarks/soak.py --seconds 120 --clients 4

Prints one line per sample and a summary (cycles, errors, RSS and FDs at start, peak, end
and after the load). A benchmark, not a test: nothing here passes or fails.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import tempfile
import threading
import time

import numpy as np
import reward_critic as rc

REPO = pathlib.Path(__file__).resolve().parents[1]


def rss_mib(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
    return float("nan")


def fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def worker(address: str, deadline: float, seed: int, counts: dict[str, int], lock: threading.Lock) -> None:
    rng = np.random.default_rng(seed)
    with rc.Client(address) as client:
        while time.monotonic() < deadline:
            try:
                s = client.create_session(11, 3, method="drc", n_bins=10, reward_range=(0.5, 6.5), hidden=(64, 64), round_size=200)
                for _ in range(30):  # streamed steps: a round every 200 samples
                    s.correct(rng.normal(size=(10, 11)), rng.normal(size=(10, 3)), rng.uniform(0.5, 6.5, 10))
                s.correct(rng.normal(size=(100, 11)), rng.normal(size=(100, 3)), rng.uniform(0.5, 6.5, 100), train=False)
                s.delete()
                with lock:
                    counts["cycles"] += 1
            except rc.RewardCriticError:
                with lock:
                    counts["errors"] += 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server-bin", default=str(REPO / "target/release/reward-critic-server"))
    ap.add_argument("--seconds", type=float, default=120)
    ap.add_argument("--clients", type=int, default=4)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        p = subprocess.Popen([args.server_bin, "--listen", "127.0.0.1:0", "--data-dir", d], stdout=subprocess.PIPE, text=True)
        address = p.stdout.readline().split()[-1]
        while subprocess.run([args.server_bin, "--health-check", "--listen", address], capture_output=True).returncode != 0:
            time.sleep(0.05)
        start = (rss_mib(p.pid), fds(p.pid))
        counts, lock = {"cycles": 0, "errors": 0}, threading.Lock()
        deadline = time.monotonic() + args.seconds
        threads = [threading.Thread(target=worker, args=(address, deadline, i, counts, lock)) for i in range(args.clients)]
        for t in threads:
            t.start()
        peak = start[0]
        while any(t.is_alive() for t in threads):
            time.sleep(5)
            r, f = rss_mib(p.pid), fds(p.pid)
            peak = max(peak, r)
            print(f"t={args.seconds - (deadline - time.monotonic()):.0f}s cycles={counts['cycles']} errors={counts['errors']} rss={r:.0f} MiB fds={f}", flush=True)
        end = (rss_mib(p.pid), fds(p.pid))
        time.sleep(5)
        idle = (rss_mib(p.pid), fds(p.pid))
        p.terminate()
        p.wait()
    print(f"\n{args.clients} clients x {args.seconds:.0f} s: {counts['cycles']} cycles, {counts['errors']} errors")
    print(f"RSS MiB start {start[0]:.0f}, peak {peak:.0f}, end {end[0]:.0f}, idle 5 s later {idle[0]:.0f}; FDs start {start[1]}, end {end[1]}, idle {idle[1]}")


if __name__ == "__main__":
    main()

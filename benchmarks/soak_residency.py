"""A soak of a long-running server's session lifecycle: sessions created, trained, left
idle (unloaded), read back, expired and deleted in a loop, with the server's RSS sampled.

Each cycle creates two sessions with a ttl (never called again: they must expire) and two
without (kept): each is trained once, the kept ones also get samples short of a round,
and their answers to a fixed probe are recorded. Every cycle also calls a few kept
sessions that have idled out and checks their answers are the recorded ones, bit for bit.
The kept pool is bounded (--pool): beyond it the oldest is checked once more and deleted.
At the end the server restarts on the same data dir and every kept session is read back
and checked.

    python benchmarks/soak_residency.py --seconds 1800 --out benchmarks/results/soak_residency.json

A benchmark, not a test: it prints what it measured, and writes it as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import random
import re
import socket
import subprocess
import tempfile
import time
import urllib.request

import numpy as np
import reward_critic as rc
from soak import rss_mib  # benchmarks/soak.py: the server's RSS from /proc

REPO = pathlib.Path(__file__).resolve().parents[1]
CONFIG = dict(method="drc", n_bins=10, reward_range=(0.0, 10.0), hidden=(64, 64), round_size=200, replay=200)
IDLE, TTL = 2, 6



def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, server_bin: str, data: str) -> None:
        self.bin, self.data, self.metrics = server_bin, data, free_port()
        self.start()

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [self.bin, "--listen", "127.0.0.1:0", "--data-dir", self.data, "--session-idle-unload", str(IDLE),
             "--metrics-listen", f"127.0.0.1:{self.metrics}", "--max-sessions", "100000"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )
        self.address = self.proc.stdout.readline().split()[-1]
        while subprocess.run([self.bin, "--health-check", "--listen", self.address], capture_output=True).returncode != 0:
            time.sleep(0.05)

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=60)

    def counters(self) -> dict[str, float]:
        text = urllib.request.urlopen(f"http://127.0.0.1:{self.metrics}/metrics", timeout=5).read().decode()
        names = ["sessions", "sessions_loaded", "session_unloads_total", "session_reloads_total", "session_expiries_total"]
        out = {}
        for n in names:
            m = re.search(rf"^reward_critic_{n} (\S+)$", text, re.M)
            out[n] = float(m.group(1)) if m else float("nan")
        return out


def data(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (rng.normal(size=(n, 11)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32),
            rng.integers(0, 10, n).astype(np.float32) + 0.5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server-bin", default=str(REPO / "target/release/reward-critic-server"))
    ap.add_argument("--seconds", type=float, default=1800)
    ap.add_argument("--pool", type=int, default=300)
    ap.add_argument("--pause", type=float, default=1.0, help="seconds between cycles")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rng, pick = np.random.default_rng(0), random.Random(0)
    probe = data(np.random.default_rng(99), 20)
    kept: dict[str, dict] = {}  # id -> recorded answer, pending samples, last call
    doomed: dict[str, float] = {}  # ttl sessions -> creation time
    n = {"cycles": 0, "created": 0, "expired_checked": 0, "reloads_checked": 0, "deleted": 0, "mismatches": 0, "lost": 0, "not_expired": 0, "errors": 0}
    rss: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory() as d:
        server = Server(args.server_bin, d)
        started = time.monotonic()
        rss.append((0.0, rss_mib(server.proc.pid)))
        with rc.Client(server.address) as client:
            while time.monotonic() - started < args.seconds:
                now = time.monotonic()
                try:
                    for ttl in (TTL, TTL, None, None):
                        s = client.create_session(11, 3, **CONFIG, seed=n["created"], ttl=ttl)
                        s.correct(*data(rng, 200), train=True)
                        n["created"] += 1
                        if ttl is None:
                            s.correct(*data(rng, 50), train=True)  # short of a round: pending
                            kept[s.id] = {"answer": s.correct(*probe, train=False), "pending": 50, "called": time.monotonic()}
                        else:
                            doomed[s.id] = time.monotonic()
                    # Kept sessions that idled out: read back, same answers.
                    idle = [i for i, k in kept.items() if now - k["called"] > IDLE + 2]
                    for sid in pick.sample(idle, min(3, len(idle))):
                        s = client.get_session(sid)
                        n["mismatches"] += s.last_stats.pending_samples != kept[sid]["pending"]
                        n["mismatches"] += not np.array_equal(s.correct(*probe, train=False), kept[sid]["answer"])
                        kept[sid]["called"] = time.monotonic()
                        n["reloads_checked"] += 1
                    # ttl sessions well past their ttl: gone.
                    for sid in [i for i, t in doomed.items() if now - t > TTL + 4]:
                        try:
                            client.get_session(sid)
                            n["not_expired"] += 1
                        except rc.NotFound:
                            n["expired_checked"] += 1
                        del doomed[sid]
                    while len(kept) > args.pool:
                        sid = next(iter(kept))
                        n["mismatches"] += not np.array_equal(client.get_session(sid).correct(*probe, train=False), kept[sid]["answer"])
                        client.delete_session(sid)
                        del kept[sid]
                        n["deleted"] += 1
                except rc.RewardCriticError as e:
                    n["errors"] += 1
                    print(f"error: {e!r}", flush=True)
                n["cycles"] += 1
                t = time.monotonic() - started
                if t - rss[-1][0] >= 30:
                    rss.append((round(t), round(rss_mib(server.proc.pid), 1)))
                    print(f"t={t:.0f}s {n} rss={rss[-1][1]} MiB {server.counters()}", flush=True)
                time.sleep(args.pause)
        end_counters = server.counters()
        # Every kept session read back after a restart, checked.
        server.stop()
        server.start()
        with rc.Client(server.address) as client:
            stored = {s.id for s in client.list_sessions()}
            for sid, k in kept.items():
                if sid not in stored:
                    n["lost"] += 1
                    continue
                n["mismatches"] += not np.array_equal(client.get_session(sid).correct(*probe, train=False), k["answer"])
        server.stop()
    result = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores", "seconds": args.seconds, "pool": args.pool,
        "idle_unload_seconds": IDLE, "ttl_seconds": TTL, "counts": n, "kept_at_end": len(kept),
        "counters_at_end": end_counters, "rss_mib": rss,
    }
    print(json.dumps(result), flush=True)
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()

"""What the sample log costs a per-step caller: streamed train=true calls (as
VecRewardCorrection makes them) against a server with the log (default) and one with
--no-sample-log, side by side, interleaved in blocks.

    python benchmarks/sample_log_cost.py [--server-bin target/release/reward-critic-server] [--calls 2000]

Each call carries `--rows` samples (one env step of `--rows` envs); the session streams
rounds of 1000 (so a round runs every 1000 / rows calls; the median is a call without one).
Prints medians and p99 in microseconds. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import subprocess
import tempfile
import time

import numpy as np
import reward_critic as rc

REPO = pathlib.Path(__file__).resolve().parents[1]


def start(binary: str, data: str, *flags: str) -> tuple[subprocess.Popen, str]:
    p = subprocess.Popen([binary, "--listen", "127.0.0.1:0", "--data-dir", data, *flags], stdout=subprocess.PIPE, text=True)
    address = p.stdout.readline().split()[-1]
    while subprocess.run([binary, "--health-check", "--listen", address], capture_output=True).returncode != 0:
        time.sleep(0.05)
    return p, address


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server-bin", default=str(REPO / "target/release/reward-critic-server"))
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--rows", type=int, default=1)
    ap.add_argument("--block", type=int, default=100, help="calls per block; blocks alternate between the servers")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as d:
        servers = {"sample log (default)": start(args.server_bin, f"{d}/log"), "--no-sample-log": start(args.server_bin, f"{d}/nolog", "--no-sample-log")}
        clients = {k: rc.Client(addr) for k, (_, addr) in servers.items()}
        sessions = {
            k: c.create_session(11, 3, method="drc", n_bins=10, reward_range=(0.5, 6.5), hidden=(64, 64), round_size=1000, replay=4000)
            for k, c in clients.items()
        }
        times: dict[str, list[float]] = {k: [] for k in sessions}
        obs, act, rew = rng.normal(size=(args.rows, 11)), rng.normal(size=(args.rows, 3)), rng.uniform(0.5, 6.5, args.rows)
        for _block in range(args.calls // args.block):
            for k, s in sessions.items():
                for _ in range(args.block):
                    t0 = time.perf_counter()
                    s.correct(obs, act, rew)
                    times[k].append(time.perf_counter() - t0)
        for c in clients.values():
            c.close()
        for p, _ in servers.values():
            p.terminate()
            p.wait()
    print(f"{args.calls} streamed train=true calls of {args.rows} sample(s) per server\n")
    print("| server | median us | p99 us |\n| --- | --- | --- |")
    for k, ts in times.items():
        us = sorted(t * 1e6 for t in ts)
        print(f"| {k} | {statistics.median(us):.0f} | {us[int(0.99 * len(us)) - 1]:.0f} |")


if __name__ == "__main__":
    main()

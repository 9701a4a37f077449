"""How many sessions one server holds, with idle unload on and off, side by side.

For each mode a fresh server (own data dir) gets sessions one after another: each is
created (DRC, 11-dim observations, 3-dim actions, 10 bins, the default 256x256 critic,
rounds of 200), trained once, and then left idle. The server's RSS is sampled every
--every sessions; a mode stops at --sessions or once RSS passes --rss-limit-mib. Then the
first call after the wait (an unloaded session is read back from its file) and a second
call are timed on --probes sessions.

    python benchmarks/scale.py --sessions 10000 --rss-limit-mib 2048 --out benchmarks/results/scale.json

A benchmark, not a test: it prints what it measured and writes it as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import random
import subprocess
import tempfile
import time

import numpy as np
import reward_critic as rc
from soak import rss_mib  # benchmarks/soak.py: the server's RSS from /proc

REPO = pathlib.Path(__file__).resolve().parents[1]
CONFIG = dict(method="drc", n_bins=10, reward_range=(0.0, 10.0), round_size=200, replay=200)



def start(server_bin: str, data: str, idle_unload: int) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [server_bin, "--listen", "127.0.0.1:0", "--data-dir", data, "--session-idle-unload", str(idle_unload),
         "--max-sessions", "1000000", "--max-total-params", "100000000000", "--no-sample-log"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    address = proc.stdout.readline().split()[-1]
    while subprocess.run([server_bin, "--health-check", "--listen", address], capture_output=True).returncode != 0:
        time.sleep(0.05)
    return proc, address


def run_mode(server_bin: str, idle_unload: int, args: argparse.Namespace) -> dict:
    rng = np.random.default_rng(0)
    obs, actions = rng.normal(size=(200, 11)).astype(np.float32), rng.normal(size=(200, 3)).astype(np.float32)
    rewards = rng.uniform(0, 10, 200).astype(np.float32)
    with tempfile.TemporaryDirectory(dir=args.data_root) as data:
        proc, address = start(server_bin, data, idle_unload)
        samples, ids, started = [], [], time.monotonic()
        try:
            with rc.Client(address, timeout=120) as client:
                base = rss_mib(proc.pid)
                while len(ids) < args.sessions:
                    s = client.create_session(11, 3, **CONFIG, seed=len(ids))
                    s.correct(obs, actions, rewards, train=True)
                    ids.append(s.id)
                    if len(ids) % args.every == 0:
                        rss = rss_mib(proc.pid)
                        samples.append({"sessions": len(ids), "rss_mib": round(rss, 1), "seconds": round(time.monotonic() - started, 1)})
                        print(f"unload={idle_unload} sessions={len(ids)} rss={rss:.0f} MiB t={samples[-1]['seconds']} s", flush=True)
                        if rss > args.rss_limit_mib:
                            break
                time.sleep(max(3, idle_unload + 3))  # every session idle: unloaded where unload is on
                settled = rss_mib(proc.pid)
                probes = random.Random(1).sample(ids, min(args.probes, len(ids)))
                first, second, loaded = [], [], 0
                for sid in probes:
                    session = client.get_session(sid)
                    loaded += session.loaded
                    for times in (first, second):
                        t = time.perf_counter()
                        session.correct(obs[:10], actions[:10], rewards[:10], train=False)
                        times.append((time.perf_counter() - t) * 1e3)
                disk = sum(f.stat().st_size for f in pathlib.Path(data, "sessions").iterdir())
        finally:
            proc.terminate()
            proc.wait(timeout=60)
    return {
        "idle_unload_seconds": idle_unload,
        "sessions": len(ids),
        "rss_mib_empty": round(base, 1),
        "rss_mib_settled": round(settled, 1),
        "kib_per_session": round((settled - base) * 1024 / len(ids), 1),
        "probes_loaded_before_first_call": f"{loaded}/{len(probes)}",
        "first_call_ms_median": round(float(np.median(first)), 2),
        "first_call_ms_p90": round(float(np.percentile(first, 90)), 2),
        "second_call_ms_median": round(float(np.median(second)), 2),
        "disk_mib": round(disk / 2**20, 1),
        "samples": samples,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server-bin", default=str(REPO / "target/release/reward-critic-server"))
    ap.add_argument("--sessions", type=int, default=10000)
    ap.add_argument("--rss-limit-mib", type=float, default=2048)
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--probes", type=int, default=200)
    ap.add_argument("--data-root", default=None, help="where the throwaway data dirs go (default: the temp dir)")
    ap.add_argument("--modes", type=int, nargs="+", default=[1, 0], help="--session-idle-unload values (0: off)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    results = {"machine": f"{platform.machine()} {os.cpu_count()} cores", "config": CONFIG, "modes": []}
    for idle_unload in args.modes:
        results["modes"].append(run_mode(args.server_bin, idle_unload, args))
        print(json.dumps({k: v for k, v in results["modes"][-1].items() if k != "samples"}), flush=True)
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()

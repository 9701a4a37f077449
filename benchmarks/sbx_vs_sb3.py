"""SBX against SB3: the same TD3 (RL Zoo's Pendulum-v1 settings, 20k steps) on the clean
reward, wall time and true evaluation return, seed by seed.

    .venv/bin/python benchmarks/sbx_vs_sb3.py --seeds 0 1 2 3 4 --out benchmarks/results/sbx_vs_sb3.jsonl

Each seed runs both libraries at once, one pinned to each core (which core alternates with
the seed), so they see the same machine. Torch runs one thread; JAX one intra-op thread.
Evaluation is the experiments' (20 episodes from fixed starts, deterministic policy).
Appends one JSON line per run; prints the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

ENV, STEPS = "Pendulum-v1", 20_000


def train(library: str, seed: int, steps: int) -> dict[str, object]:
    """One run in this process (the child side)."""
    import numpy as np

    from reward_critic_experiments import algos, runner

    kw = algos.defaults("td3", ENV)
    sigma = kw.pop("action_noise_sigma")
    if library == "sb3":
        import torch
        from stable_baselines3 import TD3
        from stable_baselines3.common.noise import NormalActionNoise

        torch.set_num_threads(1)
    else:
        from sbx import TD3  # type: ignore[no-redef]
        from stable_baselines3.common.noise import NormalActionNoise
    model = TD3("MlpPolicy", ENV, seed=seed, verbose=0, action_noise=NormalActionNoise(np.zeros(1), sigma * np.ones(1)), **kw)
    started = time.monotonic()
    model.learn(total_timesteps=steps)
    seconds = time.monotonic() - started
    returns = runner.evaluate(model, ENV, 20, seed)
    return {"library": library, "seed": seed, "steps": steps, "train_seconds": round(seconds, 1), "eval_mean": float(np.mean(returns)), "eval_returns": returns}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", required=True)
    ap.add_argument("--steps", type=int, default=STEPS, help="training steps (20k: the zoo's budget)")
    ap.add_argument("--child", nargs=2, metavar=("LIBRARY", "SEED"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(train(args.child[0], int(args.child[1]), args.steps)))
        return
    out = pathlib.Path(args.out)
    done = {(r["library"], r["seed"]) for r in map(json.loads, out.read_text().splitlines())} if out.exists() else set()
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1", "OMP_NUM_THREADS": "1"}
    for seed in args.seeds:
        procs = []
        for i, library in enumerate(("sb3", "sbx")):
            if (library, seed) in done:
                continue
            core = (i + seed) % 2
            procs.append(subprocess.Popen(["taskset", "-c", str(core), sys.executable, __file__, "--out", args.out, "--steps", str(args.steps), "--child", library, str(seed)],
                                          stdout=subprocess.PIPE, text=True, env=env))
        for p in procs:
            stdout, _ = p.communicate()
            if p.returncode != 0:
                raise SystemExit(f"a run failed (exit {p.returncode})")
            record = json.loads(stdout.strip().splitlines()[-1])
            with out.open("a") as f:
                f.write(json.dumps(record) + "\n")
            print(f"{record['library']} seed {record['seed']}: {record['eval_mean']:.1f} in {record['train_seconds']:.0f} s", flush=True)
    records = [json.loads(line) for line in out.read_text().splitlines()]
    for library in ("sb3", "sbx"):
        mine = [r for r in records if r["library"] == library]
        if mine:
            print(f"{library}: {len(mine)} seeds, median {statistics.median(r['train_seconds'] for r in mine):.0f} s, "
                  f"median return {statistics.median(r['eval_mean'] for r in mine):.1f}")


if __name__ == "__main__":
    main()

"""Is it the reward's scale? CartPole DQN (the experiments' RL Zoo settings, 50k steps) on the
clean reward multiplied by a constant, no server, no noise (issue 17).

A flip with probability omega leaves CartPole's reward constant in expectation,
``1 - 2 omega`` a step, and DRC's correction brings it back to 1. If DQN with these settings
learns better from a smaller constant reward, correcting the flip can cost return although
nearly every corrected reward is right.

    python benchmarks/cartpole_reward_scale.py --scales 1.0 0.4 --seeds 0 1 2 3 4 \\
        --out benchmarks/results/cartpole_reward_scale.jsonl

One JSON line per (scale, seed): the mean true return of 20 evaluation episodes on the clean
env (the runner's `evaluate`, same episode seeds) and the wall time. Resumable: finished
(scale, seed) pairs are skipped.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import gymnasium as gym
import numpy as np
import torch
from reward_critic_experiments.algos import make_model
from reward_critic_experiments.runner import evaluate
from stable_baselines3.common.vec_env import DummyVecEnv

ENV, STEPS, EPISODES = "CartPole-v1", 50_000, 20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.4])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", type=pathlib.Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    done = set()
    if args.out.exists():
        done = {(r["scale"], r["seed"]) for r in map(json.loads, args.out.read_text().splitlines())}
    for seed in args.seeds:
        for scale in args.scales:
            if (scale, seed) in done:
                continue
            t0 = time.perf_counter()
            venv = DummyVecEnv([lambda scale=scale: gym.wrappers.TransformReward(gym.make(ENV), lambda r: scale * r)])
            model = make_model("dqn", ENV, venv, seed, {})
            model.learn(STEPS)
            returns = evaluate(model, ENV, EPISODES, seed)
            rec = dict(env=ENV, steps=STEPS, scale=scale, seed=seed, eval_mean=float(np.mean(returns)), eval_returns=returns, seconds=round(time.perf_counter() - t0, 1))
            with open(args.out, "a") as f:
                f.write(json.dumps(rec) + "\n")
            print(json.dumps({k: rec[k] for k in ("scale", "seed", "eval_mean", "seconds")}), flush=True)


if __name__ == "__main__":
    main()

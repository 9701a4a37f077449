"""Wall time of PPO on Hopper-v5 with and without reward correction, side by side.

    python benchmarks/ppo_overhead.py --server 127.0.0.1:50051 --steps 20000 --repeats 3
    python benchmarks/ppo_overhead.py --server ADDR --n-envs 8 --variants "plain PPO" "PPO + GDRC (lattice)" "PPO + GDRC pipelined"

Variants: plain PPO (no callback), PPO + DRC (n_r 10 on the paper's range), PPO + GDRC
(default: bins on the lattice), the same with the round trained in the background while
the next rollout is collected (``pipelined=True``), the same never waiting for a round
(``merge_rounds=True``: a rollout that ends while a round trains goes with the next), and PPO + GDRC with the paper's
candidate ensemble. ``--n-envs`` steps several envs per rollout step (the rollout keeps
the paper's 4000 steps in all: ``n_steps = 4000 // n_envs``). Every
variant trains on the same GCM-perturbed env (n_r 10, omega 0.3) with the paper's PPO
settings (4000-step epochs, so one round per epoch). Variants run interleaved, repeat by
repeat, so machine noise hits them alike; medians and ratios to plain PPO are printed as
one markdown table. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import reward_critic as rc
import torch
from reward_critic import perturb
from reward_critic.sb3 import RewardCorrectionCallback, action_dim
from reward_critic_experiments.algos import make_model
from stable_baselines3.common.vec_env import DummyVecEnv

VARIANTS = {
    "plain PPO": None,
    "PPO + DRC": dict(method="drc", n_bins=10, reward_range=(0.5, 6.5)),
    "PPO + GDRC (lattice)": dict(method="gdrc"),
    "PPO + GDRC pipelined": dict(method="gdrc", pipelined=True),
    "PPO + GDRC pipelined, merged": dict(method="gdrc", pipelined=True, merge_rounds=True),
    "PPO + GDRC (candidates)": dict(method="gdrc", bins="candidates"),
}


def one(client: rc.Client, kw: dict | None, steps: int, seed: int, n_envs: int = 1) -> float:
    env = DummyVecEnv([lambda i=i: perturb.GCMPerturbation(gym.make("Hopper-v5"), n_bins=10, omega=0.3, seed=seed * 100 + i, matrix_seed=seed) for i in range(n_envs)])
    model = make_model("ppo", "Hopper-v5", env, seed, {"n_steps": 4000 // n_envs} if n_envs > 1 else {})
    session = None
    callback = None
    if kw is not None:
        kw = dict(kw)
        pipelined = kw.pop("pipelined", False)
        merge_rounds = kw.pop("merge_rounds", False)
        session = client.create_session(obs_dim=11, act_dim=action_dim(env.action_space), seed=seed, **kw)
        callback = RewardCorrectionCallback(session, pipelined=pipelined, merge_rounds=merge_rounds)
    t0 = time.perf_counter()
    model.learn(steps, callback=callback)
    took = time.perf_counter() - t0
    if session is not None:
        print(f"  rounds {session.stats().rounds}", flush=True)
        session.delete()
    env.close()
    return took


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--n-envs", type=int, default=1, help="envs stepped per rollout step")
    args = ap.parse_args()
    torch.set_num_threads(1)  # leave the other core to the server
    times: dict[str, list[float]] = {v: [] for v in args.variants}
    with rc.Client(args.server) as client:
        for r in range(args.repeats):
            for v in args.variants:
                times[v].append(one(client, VARIANTS[v], args.steps, seed=r, n_envs=args.n_envs))
                print(f"repeat {r} {v}: {times[v][-1]:.1f} s", flush=True)
    base = statistics.median(times["plain PPO"]) if "plain PPO" in times else None
    print(f"\n{args.steps} steps, {args.n_envs} envs, {args.repeats} repeats, medians\n")
    print("| variant | median s | runs | x plain PPO |\n| --- | --- | --- | --- |")
    for v, ts in times.items():
        m = statistics.median(ts)
        ratio = f"{m / base:.2f}" if base else ""
        print(f"| {v} | {m:.1f} | {', '.join(f'{t:.1f}' for t in ts)} | {ratio} |")


if __name__ == "__main__":
    main()

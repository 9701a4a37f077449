"""Off-policy hooks compared: insert-time correction (VecRewardCorrection) against replay
relabelling (ReplayRelabelCallback), on SB3 DDPG + Pendulum-v1 under GCM noise
(n_r = 17, omega 0.9), DRC with the known discretization, through a real server.

Resumable: each finished run is appended to --out (JSONL) and skipped when run again.

    .venv/bin/python benchmarks/offpolicy_hooks.py --address 127.0.0.1:50051 --steps 30000 --seeds 0
"""

import argparse
import json
import pathlib
import time

import gymnasium as gym
import numpy as np
import reward_critic as rc
import torch
from reward_critic import perturb
from reward_critic.sb3 import ReplayRelabelCallback, VecRewardCorrection
from stable_baselines3 import DDPG
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise


def evaluate(model, episodes=10, seed=1000):
    env = gym.make("Pendulum-v1")
    returns = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done, total = False, 0.0
        while not done:
            obs, r, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
            total += r
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def run(method, seed, steps, omega, client):
    venv = make_vec_env("Pendulum-v1", n_envs=1, seed=seed, wrapper_class=lambda e: perturb.GCMPerturbation(e, n_bins=17, omega=omega, seed=seed))
    callback = None
    if method == "insert":
        s = client.create_session(obs_dim=3, act_dim=1, method="drc", n_bins=17, reward_range=(-17, 0), round_size=1000, replay=4000, seed=seed)
        venv = VecRewardCorrection(venv, s)
    elif method == "relabel":
        s = client.create_session(obs_dim=3, act_dim=1, method="drc", n_bins=17, reward_range=(-17, 0), seed=seed)
        callback = ReplayRelabelCallback(s, every=1000, window=20_000)
    model = DDPG("MlpPolicy", venv, learning_rate=1e-3, batch_size=200, policy_kwargs=dict(net_arch=[256, 256]),
                 action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)), seed=seed, verbose=0)
    t = time.time()
    model.learn(total_timesteps=steps, callback=callback)
    return {"method": method, "seed": seed, "steps": steps, "omega": omega, "true_return": evaluate(model), "seconds": round(time.time() - t, 1)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--address", default="127.0.0.1:50051")
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--omega", type=float, default=0.9)
    ap.add_argument("--methods", nargs="+", default=["none", "insert", "relabel"])
    ap.add_argument("--out", default="benchmarks/results/offpolicy_hooks.jsonl")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = pathlib.Path(args.out)
    done = {(r["method"], r["seed"], r["steps"], r["omega"]) for r in map(json.loads, out.read_text().splitlines())} if out.exists() else set()
    with rc.Client(args.address) as client:
        for seed in args.seeds:
            for method in args.methods:
                if (method, seed, args.steps, args.omega) in done:
                    continue
                result = run(method, seed, args.steps, args.omega, client)
                print(json.dumps(result), flush=True)
                with out.open("a") as f:
                    f.write(json.dumps(result) + "\n")


if __name__ == "__main__":
    main()

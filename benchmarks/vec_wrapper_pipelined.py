"""What the off-policy hook costs a training loop: SB3 TD3 on Pendulum-v1 (GCM omega 0.7,
17 bins) plain, through ``VecRewardCorrection`` (a default GDRC session, rounds of 1000 on
the latest 4000: each step a training call, the round's last step waiting for it), and
through ``VecRewardCorrection(pipelined=True)`` (each step an inference call, rounds in the
background). Variants interleaved in blocks, wall time of ``learn`` only; medians and each
block's ratio to plain.

    python benchmarks/vec_wrapper_pipelined.py --server ADDR [--steps 4000] [--blocks 2]
"""

from __future__ import annotations

import argparse
import statistics
import time

import reward_critic as rc
import torch
from reward_critic import perturb
from reward_critic.sb3 import VecRewardCorrection
from stable_baselines3 import TD3
from stable_baselines3.common.env_util import make_vec_env


def run(variant: str, client: rc.Client, steps: int, seed: int) -> float:
    venv = make_vec_env("Pendulum-v1", n_envs=1, seed=seed, wrapper_class=perturb.GCMPerturbation,
                        wrapper_kwargs={"n_bins": 17, "omega": 0.7, "reward_range": (-17.0, 0.0), "seed": seed})
    session = None
    if variant != "plain":
        session = client.create_session(obs_dim=3, act_dim=1, method="gdrc", round_size=1000, replay=4000, seed=seed)
        venv = VecRewardCorrection(venv, session, pipelined=variant == "pipelined")
    model = TD3("MlpPolicy", venv, learning_starts=1000, seed=seed, verbose=0)
    started = time.perf_counter()
    model.learn(steps)
    if isinstance(venv, VecRewardCorrection):
        venv.flush()
    seconds = time.perf_counter() - started
    venv.close()
    if session is not None:
        session.delete()
    return seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", required=True)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--blocks", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    times: dict[str, list[float]] = {"plain": [], "synchronous": [], "pipelined": []}
    with rc.Client(args.server) as client:
        for block in range(args.blocks):
            for variant in times:
                times[variant].append(run(variant, client, args.steps, seed=block))
                print(f"block {block} {variant}: {times[variant][-1]:.1f} s", flush=True)
    for variant, ts in times.items():
        ratios = [t / p for t, p in zip(ts, times["plain"])]
        print(f"{variant}: median {statistics.median(ts):.1f} s, per-block ratio to plain {', '.join(f'{r:.2f}' for r in ratios)}")


if __name__ == "__main__":
    main()

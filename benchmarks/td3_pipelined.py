"""What the pipelined off-policy hook costs a competent agent's loop: RL Zoo's Pendulum-v1
TD3 (the agent benchmark's settings: 400x300, 10k random steps first, one training phase
per episode), 20k steps, on a GCM omega 0.7 reward (17 bins on (-17, 0)), plain against
``VecRewardCorrection(pipelined=True)`` with a default GDRC session (rounds of 1000 on the
latest 4000). Seeds interleaved, the variants' order alternating by seed; wall time of
``learn`` (the pipelined one until its last round is on the server); each seed's ratio to
plain and the median. Torch on one thread, as the agent benchmark runs it.

    python benchmarks/td3_pipelined.py --server ADDR [--seeds 0 1 2] [--steps 20000] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import reward_critic as rc
import torch
from reward_critic import perturb
from reward_critic.sb3 import ReplayRelabelCallback, VecRewardCorrection
from reward_critic_experiments import algos, methods
from stable_baselines3.common.env_util import make_vec_env


def run(variant: str, client: rc.Client, steps: int, seed: int) -> dict[str, object]:
    venv = make_vec_env("Pendulum-v1", n_envs=1, seed=seed, wrapper_class=perturb.GCMPerturbation,
                        wrapper_kwargs={"n_bins": 17, "omega": 0.7, "reward_range": (-17.0, 0.0), "seed": seed})
    session = None
    callback = None
    if variant == "pipelined":
        session = client.create_session(obs_dim=3, act_dim=1, method="gdrc", seed=seed, **methods.OFF_POLICY_STREAM)
        venv = VecRewardCorrection(venv, session, pipelined=True)
    elif variant == "relabel":  # the replay relabeller pipelined: no call per step
        session = client.create_session(obs_dim=3, act_dim=1, method="gdrc", seed=seed)
        callback = ReplayRelabelCallback(session, every=methods.RELABEL_ROUNDS["every"], window=methods.RELABEL_ROUNDS["window"], pipelined=True)
    model = algos.make_model("td3", "Pendulum-v1", venv, seed, {})
    started = time.perf_counter()
    model.learn(steps, callback=callback)
    if isinstance(venv, VecRewardCorrection):
        venv.flush()
    seconds = time.perf_counter() - started
    rounds = session.stats().rounds if session is not None else 0
    venv.close()
    if session is not None:
        session.delete()
    return {"variant": variant, "seed": seed, "steps": steps, "seconds": round(seconds, 2), "rounds": rounds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--out", help="append one JSON line per run")
    ap.add_argument("--variants", nargs="+", default=["plain", "pipelined"], choices=["plain", "pipelined", "relabel"],
                    help="plain first; the order rotates by seed (default: plain pipelined, as registered)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    seconds: dict[int, dict[str, float]] = {}
    with rc.Client(args.server) as client:
        for i, seed in enumerate(args.seeds):
            order = args.variants[i % len(args.variants):] + args.variants[: i % len(args.variants)]
            for variant in order:
                record = run(variant, client, args.steps, seed)
                print(json.dumps(record), flush=True)
                if args.out:
                    with open(args.out, "a") as f:
                        f.write(json.dumps(record) + "\n")
                seconds.setdefault(seed, {})[variant] = float(record["seconds"])  # type: ignore[arg-type]
    for variant in args.variants[1:]:
        ratios = [s[variant] / s["plain"] for s in seconds.values()]
        print(f"{variant} / plain per seed: {', '.join(f'{r:.3f}' for r in ratios)}; median {statistics.median(ratios):.3f}")


if __name__ == "__main__":
    main()

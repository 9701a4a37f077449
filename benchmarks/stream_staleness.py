"""What pipelining costs a per-step loop: the recorded replay-suite rollouts, perturbed, fed
8 rows a step (an 8-env vector loop) to a GDRC session with streaming rounds of 4000, once
with every step a training call (synchronous) and once pipelined (each step corrected by
inference, the steps trained from a background thread in rounds of 4000). Recovered share
of the corrected rewards over the last third of the steps, and wall time, side by side.

    .venv/bin/python benchmarks/stream_staleness.py --server 127.0.0.1:50051 \
        [--envs Hopper-v5 Walker2d-v5] [--omegas 0.3 0.7] [--n-r 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import reward_critic as rc
from reward_critic.pipeline import BackgroundRounds
from reward_critic_experiments import replay, rollouts
from reward_critic_experiments.spec import Perturbation

ROWS_PER_STEP, ROUND = 8, 4000


def stream(client: rc.Client, ro: rollouts.Rollout, observed: np.ndarray, pipelined: bool, seed: int) -> tuple[np.ndarray, float]:
    session = client.create_session(obs_dim=ro.obs.shape[1], act_dim=ro.actions.shape[1], method="gdrc", round_size=ROUND, seed=seed)
    rounds = BackgroundRounds(session, ROUND) if pipelined else None
    out = np.empty_like(observed)
    t0 = time.perf_counter()
    try:
        for at in range(0, len(observed), ROWS_PER_STEP):
            sl = slice(at, at + ROWS_PER_STEP)
            out[sl] = session.correction(ro.obs[sl], ro.actions[sl], observed[sl], train=not pipelined).rewards
            if rounds is not None:
                rounds.submit(obs=ro.obs[sl], actions=ro.actions[sl], rewards=observed[sl])
        if rounds is not None:
            rounds.close()
        return out, time.perf_counter() - t0
    finally:
        session.delete()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--envs", nargs="+", default=["Hopper-v5", "Walker2d-v5"])
    ap.add_argument("--omegas", type=float, nargs="+", default=[0.3, 0.7])
    ap.add_argument("--n-r", type=int, default=10)
    args = ap.parse_args()
    print("| env | ω | recovered, synchronous | recovered, pipelined | difference (points) | s sync | s pipelined |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    with rc.Client(args.server) as client:
        for env in args.envs:
            ro = rollouts.load_or_record(env, 0, 56_000)
            for w in args.omegas:
                setting = replay.Setting(env, 0, 56_000, Perturbation("gcm", omega=w, n_bins=args.n_r))
                observed = replay.perturbed(setting, ro.rewards)
                tol = replay.tolerance(setting)
                last = slice(2 * len(observed) // 3, None)
                share = {}
                for pipelined in (False, True):
                    out, took = stream(client, ro, observed, pipelined, seed=0)
                    share[pipelined] = (float(np.mean(np.abs(out[last] - ro.rewards[last]) < tol)), took)
                (s, ts), (p, tp) = share[False], share[True]
                print(f"| {env} | {w:g} | {s:.3f} | {p:.3f} | {100 * (s - p):+.2f} | {ts:.0f} | {tp:.0f} |", flush=True)


if __name__ == "__main__":
    main()

"""A lead for a self-check that needs no truth: do two GDRC critics, each trained on one
half of every round, disagree where the full critic errs?

Replays the recorded Reacher-v5 rollout of ``correction_bias.py`` under GCM (n_r 10, matrix
``C#0``) in rounds of 4000: one session trains on each whole round, two more on its even
and odd samples. On the last third, the full critic's corrections are compared with the
truth and the two half critics' with each other.

    python benchmarks/half_critics.py --server ADDR --omegas 0.5 0.7

A benchmark, not a test. Needs the research package (``pip install ./research``).
"""

from __future__ import annotations

import argparse

import numpy as np
from reward_critic.client import Client
from reward_critic_experiments import replay, rollouts
from reward_critic_experiments.spec import Perturbation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--omegas", type=float, nargs="+", default=[0.5, 0.7])
    ap.add_argument("--round-size", type=int, default=4000)
    args = ap.parse_args()
    ro = rollouts.load_or_record("Reacher-v5", 0, 56_000)
    client = Client(args.server)
    size, n = args.round_size, len(ro.rewards) - len(ro.rewards) % args.round_size
    tail = slice(n - n // 3, n)
    print("| ω | full critic: wrong share | full: error std | half critics: disagree share | half: disagreement std / √2 | one half: wrong share |")
    print("| --- | --- | --- | --- | --- | --- |")
    for omega in args.omegas:
        p = Perturbation("gcm", omega=omega, n_bins=10, matrix_seed=0)
        setting = replay.Setting("Reacher-v5", 0, len(ro.rewards), p)
        tol = replay.tolerance(setting)
        observed = replay.perturbed(setting, ro.rewards)
        full, *halves = (client.create_session(ro.obs.shape[1], ro.actions.shape[1], method="gdrc", seed=s) for s in (0, 1, 2))
        try:
            for k in range(0, n, size):
                rows = np.arange(k, k + size)
                full.correct(ro.obs[rows], ro.actions[rows], observed[rows], train=True)
                for h, session in enumerate(halves):
                    part = rows[h::2]
                    session.correct(ro.obs[part], ro.actions[part], observed[part], train=True)
            out = [
                np.concatenate([s.correct(ro.obs[k : k + size], ro.actions[k : k + size], observed[k : k + size], train=False)
                                for k in range(tail.start, n, size)])
                for s in (full, *halves)
            ]
        finally:
            for s in (full, *halves):
                s.delete()
        true = ro.rewards[tail]
        err, gap = out[0] - true, out[1] - out[2]
        print(f"| {omega:g} | {np.mean(np.abs(err) >= tol):.3f} | {err.std():.2f} | {np.mean(np.abs(gap) >= tol):.3f} "
              f"| {gap.std() / 2**0.5:.2f} | {np.mean(np.abs(out[1] - true) >= tol):.3f} |", flush=True)


if __name__ == "__main__":
    main()

"""How much of a correction's error is a function of the state and action (a bias the
agent follows) and how much changes from one visit to the next (noise it averages out).

A policy-gradient agent follows ``E[reward | s, a]``: noise whose mean is the same in every
state leaves its optimum where it was, a reward error that differs from state to state
moves it. This replays a recorded Reacher-v5 rollout (a PPO agent that keeps learning, the
replay suite's) through the server in rounds of 4000, as the PPO hook does, under GCM
(n_r 10 on the paper's range, the agents' matrix ``C#0``). Then the session's final critic
corrects the last third of the rollout again under ``--draws`` fresh draws of the noise
(inference only). Per sample, the mean error over the draws estimates ``E[error | s, a]``;
over the samples:

- ``state-dependent error``: the standard deviation of ``E[error | s, a]`` across samples,
  with the draws' own sampling noise taken out (``var(mean) - mean(var) / draws``);
- ``noise``: the root mean of the per-sample variance over the draws;
- ``mean error``: the offset every state shares (harmless to the agent's choices);
- ``recovered``: the share within 5% of a bin of the truth, as streamed in training.

    python benchmarks/correction_bias.py --server ADDR --omegas 0.5 0.7 --out benchmarks/results/correction_bias.json

A benchmark, not a test. Needs the research package (``pip install ./research``).
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Any

import numpy as np
from reward_critic.client import Client
from reward_critic_experiments import replay, rollouts
from reward_critic_experiments.spec import Perturbation

#: Decoders compared: None is the observed reward (no session).
DECODERS: dict[str, dict[str, Any] | None] = {
    "none (observed)": None,
    "gdrc mode (default)": {},
    "gdrc posterior": {"decoder": "posterior"},
    "gdrc margin ln 2": {"margin": 0.693},
}


def draws_of(p: Perturbation, rewards: np.ndarray, seeds: range) -> list[np.ndarray]:
    """The rewards perturbed under each seed's draw of the noise (as the replay suite does)."""
    return [replay.perturbed(replay.Setting("Reacher-v5", seed, len(rewards), p), rewards) for seed in seeds]


def used_rewards(
    client: Client, ro: rollouts.Rollout, draws: list[np.ndarray], kwargs: dict[str, Any] | None, round_size: int
) -> tuple[np.ndarray, np.ndarray]:
    """The rewards corrected as streamed in training rounds (on the first draw), and the
    last third corrected by the final critic under every draw (``[draws, samples]``)."""
    n = len(draws[0]) - len(draws[0]) % round_size
    tail = slice(n - n // 3, n)
    if kwargs is None:
        return draws[0][:n], np.stack([d[tail] for d in draws])
    session = client.create_session(ro.obs.shape[1], ro.actions.shape[1], method="gdrc", seed=ro.seed, **kwargs)

    def rounds(rewards: np.ndarray, start: int, train: bool) -> np.ndarray:
        return np.concatenate([
            session.correct(ro.obs[k : k + round_size], ro.actions[k : k + round_size], rewards[k : k + round_size], train=train)
            for k in range(start, n, round_size)
        ])

    try:
        streamed = rounds(draws[0], 0, True)
        final = np.stack([rounds(d, tail.start, False) for d in draws])
    finally:
        session.delete()
    return streamed, final


def split_error(true: np.ndarray, final: np.ndarray) -> dict[str, float]:
    """The state-dependent part of the error, the noise, and the shared offset."""
    err = final - true[None, :]
    k = err.shape[0]
    per_sample = err.mean(axis=0)
    within = err.var(axis=0, ddof=1)
    state = max(float(per_sample.var() - within.mean() / k), 0.0)
    return {
        "state_dependent_error_std": state**0.5,
        "noise_std": float(within.mean()) ** 0.5,
        "mean_error": float(err.mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--omegas", type=float, nargs="+", default=[0.5, 0.7])
    ap.add_argument("--seed", type=int, default=0, help="rollout seed (recorded first if missing)")
    ap.add_argument("--steps", type=int, default=56_000)
    ap.add_argument("--round-size", type=int, default=4000)
    ap.add_argument("--draws", type=int, default=8, help="draws of the noise the final critic corrects")
    ap.add_argument("--decoders", nargs="+", choices=list(DECODERS), default=list(DECODERS))
    ap.add_argument("--out", help="JSON file for the results")
    args = ap.parse_args()
    ro = rollouts.load_or_record("Reacher-v5", args.seed, args.steps)
    client = Client(args.server)
    results = []
    print("| ω | decoder | recovered | state-dependent error (std) | noise (std) | mean error |")
    print("| --- | --- | --- | --- | --- | --- |")
    for omega in args.omegas:
        p = Perturbation("gcm", omega=omega, n_bins=10, matrix_seed=0)
        draws = draws_of(p, ro.rewards, range(args.seed, args.seed + 1000 * args.draws, 1000))
        tol = replay.tolerance(replay.Setting("Reacher-v5", args.seed, args.steps, p))
        for name in args.decoders:
            kwargs = DECODERS[name]
            streamed, final = used_rewards(client, ro, draws, kwargs, args.round_size)
            n = len(streamed)
            recovered = float((np.abs(streamed[n - n // 3 :] - ro.rewards[n - n // 3 : n]) < tol).mean())
            parts = split_error(ro.rewards[n - n // 3 : n], final)
            results.append({"omega": omega, "decoder": name, "rollout_seed": args.seed, "steps": args.steps, "draws": args.draws,
                            "recovered": recovered, **parts})
            print(f"| {omega:g} | {name} | {recovered:.3f} | {parts['state_dependent_error_std']:.2f} | {parts['noise_std']:.2f} "
                  f"| {parts['mean_error']:+.2f} |", flush=True)
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()

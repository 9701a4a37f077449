"""GDRC on exploration data: Pendulum under a random policy (what TD3 and SAC collect in
their first 10k steps), corrupted as the agent benchmark's Pendulum cells are, streamed to
a default GDRC session as the off-policy hook streams it (rounds of 1000 on the latest
4000). Per round: what the session concluded (regime, spacing) and the share of the round's
rewards within 5% of a bin of the truth, as the agent got them (corrected by the critic
committed before the round, as VecRewardCorrection does for all but a round's last step)
and as observed.

    python benchmarks/lattice_exploration.py --server ADDR [--seeds 0 1] [--steps 20000] [--trusted 0.01]

Prints one line per round and a summary per setting; ``--out FILE`` writes JSON lines.
"""

from __future__ import annotations

import argparse
import json
import statistics

import gymnasium as gym
import numpy as np
import reward_critic as rc
from reward_critic import perturb

RANGE, N_BINS, ROUND, REPLAY = (-17.0, 0.0), 17, 1000, 4000
SETTINGS = [("gcm", 0.7), ("gcm", 0.8), ("gcm", 0.9), ("sink", 0.5)]
SETTINGS = [s for s in SETTINGS if s[0] in __import__("os").environ.get("KINDS", "gcm sink").split() and str(s[1]) in __import__("os").environ.get("OMEGAS", "0.5 0.7 0.8 0.9").split()]


def rollout(kind: str, omega: float, seed: int, steps: int) -> dict[str, np.ndarray]:
    """``steps`` random-policy transitions of Pendulum-v1 with true and observed rewards."""
    env = gym.make("Pendulum-v1")
    matrix = perturb.sink_matrix(N_BINS, omega) if kind == "sink" else None
    env = perturb.GCMPerturbation(env, N_BINS, omega, RANGE, seed=seed, matrix_seed=100 + seed % 3, matrix=matrix)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out: dict[str, list] = {"obs": [], "actions": [], "true": [], "observed": []}
    for _ in range(steps):
        a = env.action_space.sample()
        nxt, r, term, trunc, info = env.step(a)
        out["obs"].append(obs)
        out["actions"].append(a)
        out["true"].append(info["true_reward"])
        out["observed"].append(r)
        obs = env.reset()[0] if term or trunc else nxt
    return {k: np.asarray(v, dtype=np.float32).reshape(steps, -1) if k in ("obs", "actions") else np.asarray(v, dtype=np.float32) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--out")
    ap.add_argument("--session", default="{}", help="extra create_session keywords, as JSON")
    ap.add_argument("--trusted", type=float, default=0.0, help="share of steps sent as trusted (their true reward); scored on the others")
    args = ap.parse_args()
    tol = 0.05 * (RANGE[1] - RANGE[0]) / N_BINS
    extra = json.loads(args.session)
    lines = []
    with rc.Client(args.server) as client:
        for kind, omega in SETTINGS:
            for seed in args.seeds:
                d = rollout(kind, omega, seed, args.steps)
                s = client.create_session(obs_dim=3, act_dim=1, round_size=ROUND, replay=REPLAY, seed=seed, **extra)
                got, seen, found = [], [], 0
                checked = np.random.default_rng(10_000 + seed).random(args.steps) < args.trusted
                sent = np.where(checked, d["true"], d["observed"])
                for r0 in range(0, args.steps, ROUND):
                    sl = slice(r0, r0 + ROUND)
                    mask = checked[sl] if args.trusted else None
                    given = s.correct(d["obs"][sl], d["actions"][sl], sent[sl], train=False, trusted=mask)
                    s.correct(d["obs"][sl], d["actions"][sl], sent[sl], train=True, trusted=mask)
                    st = s.stats()
                    scored = ~checked[sl]  # the trusted rows are right by construction
                    right = float(np.mean(np.abs(given - d["true"][sl])[scored] < tol))
                    observed = float(np.mean(np.abs(d["observed"][sl] - d["true"][sl])[scored] < tol))
                    found += st.regime in ("lattice", "held")
                    got.append(right)
                    seen.append(observed)
                    rec = {"kind": kind, "omega": omega, "seed": seed, "round": r0 // ROUND + 1, "regime": st.regime,
                           "spacing": st.lattice_spacing, "confidence": st.lattice_confidence, "right": right, "observed": observed,
                           "bins": st.chosen_bins, "noise": st.self_check.noise if st.self_check else None,
                           "agreement": st.self_check.agreement if st.self_check else None}
                    lines.append(rec)
                    print(json.dumps(rec), flush=True)
                s.delete()
                print(f"== {kind} {omega} seed {seed}: lattice in {found}/{len(got)} rounds; right {statistics.mean(got):.3f} "
                      f"(observed {statistics.mean(seen):.3f}); rounds below observed-1pt: {sum(g < o - 0.01 for g, o in zip(got, seen))}", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in lines)


if __name__ == "__main__":
    main()

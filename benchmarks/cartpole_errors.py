"""Where DRC's residual errors fall on CartPole flip, and what a margin does to them
(issue 17). No RL in the loop: a DQN (RL Zoo settings) learning on the clean reward for 50k
steps is recorded once (its states), the +1 is flipped with probability omega, and chunks of
1000 steps go through the server as ``VecRewardCorrection`` sends them: each chunk is
corrected by the critic of the rounds before it (``train=False``), then trained on
(``train=True``; round_size 1000, replay 4000).

    python benchmarks/cartpole_errors.py --server ADDR --omegas 0.3 0.4 --margins 0 0.2 0.405 0.619 \\
        --out benchmarks/results/cartpole_errors.jsonl

Per (omega, margin), over steps 1000-50000: the share of rewards left wrong, split into
``made_bad`` (a true +1 turned into -1: state-dependent, the critic's own error) and
``left`` (a flip left in), early (steps 1k-25k) against late (25k-50k), near against far
(pole angle in its top decile), ``held`` (corrections the margin kept back) and ``unsure`` (rewards moved although the
critic found the new bin less than twice as likely as the observed one).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import gymnasium as gym
import numpy as np
import reward_critic as rc
from reward_critic_experiments.algos import make_model
from reward_critic_experiments.rollouts import _Recorder, cache_dir

STEPS = 50_000


def states() -> tuple[np.ndarray, np.ndarray]:
    """The recorded DQN's observations and one-hot actions (cached beside the rollouts)."""
    path = cache_dir() / f"CartPole-v1-dqn-seed0-{STEPS}.npz"
    if not path.exists():
        from stable_baselines3.common.vec_env import DummyVecEnv

        recorder = _Recorder(gym.make("CartPole-v1"))
        model = make_model("dqn", "CartPole-v1", DummyVecEnv([lambda: recorder]), 0, {})
        model.learn(STEPS)
        rows = recorder.rows[:STEPS]
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, obs=np.stack([r[0] for r in rows]), act=np.array([r[1][0] for r in rows], np.int64))
    d = np.load(path)
    return d["obs"], np.eye(2, dtype=np.float32)[d["act"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--server", required=True)
    ap.add_argument("--omegas", type=float, nargs="+", default=[0.3, 0.4])
    ap.add_argument("--margins", type=float, nargs="+", default=[0.0, 0.2, 0.405, 0.619])
    ap.add_argument("--out", type=pathlib.Path, required=True)
    args = ap.parse_args()
    obs, onehot = states()
    n = len(obs)
    far = np.abs(obs[:, 2]) > np.quantile(np.abs(obs[:, 2]), 0.9)
    after_first, early, late = slice(1000, n), slice(1000, n // 2), slice(n // 2, n)
    with rc.Client(args.server) as client, open(args.out, "a") as out:
        for omega in args.omegas:
            flipped = np.random.default_rng(1).random(n) < omega
            observed = np.where(flipped, -1.0, 1.0).astype(np.float32)
            for margin in args.margins:
                s = client.create_session(4, 2, method="drc", n_bins=2, reward_range=(-2, 2), round_size=1000, replay=4000, margin=margin)
                corrected = np.empty(n, np.float32)
                held = unsure = 0
                for k in range(0, n, 1000):
                    sl = slice(k, k + 1000)
                    corrected[sl] = s.correct(obs[sl], onehot[sl], observed[sl], train=False)
                    held += s.last.held
                    unsure += s.last.unsure
                    s.correct(obs[sl], onehot[sl], observed[sl], train=True)
                s.delete()
                wrong = corrected != 1.0
                share = lambda m, sl=after_first: float(m[sl].mean())  # noqa: E731
                rec = dict(
                    omega=omega, margin=margin, steps=n, wrong=share(wrong), made_bad=share(wrong & ~flipped), left=share(wrong & flipped),
                    wrong_early=share(wrong, early), wrong_late=share(wrong, late),
                    wrong_far_angle=float(wrong[after_first][far[after_first]].mean()), wrong_near=float(wrong[after_first][~far[after_first]].mean()),
                    held=held / (n - 1000),
                    unsure=unsure / (n - 1000),
                )
                out.write(json.dumps(rec) + "\n")
                out.flush()
                print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main()

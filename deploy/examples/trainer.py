"""Example remote trainer: a cross-entropy-method (CEM) agent, a linear policy, on
CartPole-v1 whose +1 rewards are flipped to -1 with probability 0.3. The agent ranks its
candidate policies by the *corrected* return: every episode's rewards go to a reward-critic
server (DRC, two bins, a round every 1000 samples) and come back corrected. No torch: the
client, gymnasium and numpy are all it needs.

Environment: REWARD_CRITIC_ADDRESS (host:port), REWARD_CRITIC_TOKEN_FILE (optional: the
first token in the file is used), ITERATIONS (CEM iterations, 8 candidates each).

Prints one line per iteration and, last, a `trainer done` line with the session's id, its
rounds, the share of rewards right as observed and as corrected, and the mean true return
of the final policy.
"""

from __future__ import annotations

import os
import time

import gymnasium as gym
import numpy as np

import reward_critic as rc
from reward_critic import perturb

CANDIDATES, ELITE = 8, 3


def token() -> str | None:
    path = os.environ.get("REWARD_CRITIC_TOKEN_FILE")
    if not path:
        return None
    with open(path) as f:
        return next((line.strip() for line in f if line.strip() and not line.startswith("#")), None)


def wait_for_server(client: rc.Client, timeout: float = 120.0) -> None:
    """A remote job may start before the server is SERVING (compose without health conditions)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            client.list_sessions()
            return
        except rc.Unavailable:
            if time.monotonic() > deadline:
                raise
            time.sleep(1.0)


def episode(env: gym.Env, weights: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One episode of the linear policy: observations, one-hot actions, observed and true rewards."""
    obs, _ = env.reset(seed=seed)
    rows, acts, observed, true = [], [], [], []
    done = False
    while not done:
        action = int(obs @ weights > 0)
        rows.append(obs)
        acts.append(np.eye(2, dtype=np.float32)[action])
        obs, reward, terminated, truncated, info = env.step(action)
        observed.append(reward)
        true.append(info["true_reward"])
        done = terminated or truncated
    return np.array(rows, np.float32), np.array(acts), np.array(observed, np.float32), np.array(true, np.float32)


def main() -> None:
    address = os.environ.get("REWARD_CRITIC_ADDRESS", "127.0.0.1:50051")
    iterations = int(os.environ.get("ITERATIONS", "12"))
    env = perturb.FlipPerturbation(gym.make("CartPole-v1"), omega=0.3, seed=0)
    rng = np.random.default_rng(0)
    mean, std = np.zeros(4), np.ones(4)
    right_observed = right_corrected = seen = 0
    with rc.Client(address, token=token()) as client:
        wait_for_server(client)
        session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2), round_size=1000)
        print(f"session {session.id} on {address}", flush=True)
        with session.stream() as stream:
            for it in range(iterations):
                candidates = mean + std * rng.normal(size=(CANDIDATES, 4))
                scores, true_returns = [], []
                for k, weights in enumerate(candidates):
                    obs, acts, observed, true = episode(env, weights, seed=it * CANDIDATES + k)
                    corrected = stream.correct(obs, acts, observed)
                    scores.append(float(corrected.sum()))
                    true_returns.append(float(true.sum()))
                    right_observed += int(np.sum(observed == true))
                    right_corrected += int(np.sum(corrected == true))
                    seen += len(true)
                elite = candidates[np.argsort(scores)[-ELITE:]]
                mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.05
                print(f"iteration {it}: true return {np.mean(true_returns):.0f}, corrected {np.mean(scores):.0f}", flush=True)
        final = np.mean([episode(env, mean, seed=10_000 + k)[3].sum() for k in range(5)])
        st = session.stats()
        print(
            f"trainer done: session {session.id} rounds {st.rounds} samples {st.samples_seen} "
            f"right observed {right_observed / seen:.3f} corrected {right_corrected / seen:.3f} final true return {final:.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()

"""Example remote trainer: PPO on CartPole-v1 whose +1 rewards are flipped to -1 with
probability 0.3, corrected by a reward-critic server (DRC, one round per rollout).

Environment: REWARD_CRITIC_ADDRESS (host:port), REWARD_CRITIC_TOKEN_FILE (optional: the
first token in the file is used), TIMESTEPS.
"""

import os

from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import reward_critic as rc
from reward_critic import perturb
from reward_critic.sb3 import RewardCorrectionCallback


def token() -> str | None:
    path = os.environ.get("REWARD_CRITIC_TOKEN_FILE")
    if not path:
        return None
    with open(path) as f:
        return next((line.strip() for line in f if line.strip() and not line.startswith("#")), None)


def main() -> None:
    address = os.environ.get("REWARD_CRITIC_ADDRESS", "127.0.0.1:50051")
    steps = int(os.environ.get("TIMESTEPS", "50000"))
    env = make_vec_env("CartPole-v1", n_envs=4, seed=0, wrapper_class=lambda e: perturb.FlipPerturbation(e, omega=0.3))
    with rc.Client(address, token=token()) as client:
        session = client.create_session(obs_dim=4, act_dim=2, method="drc", n_bins=2, reward_range=(-2, 2))
        print(f"session {session.id} on {address}", flush=True)
        PPO("MlpPolicy", env, verbose=1).learn(steps, callback=RewardCorrectionCallback(session))
        print("stats:", session.stats(), flush=True)


if __name__ == "__main__":
    main()

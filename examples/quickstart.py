"""Quickstart: GDRC corrects rewards of which 30% were pushed up one unit.

    python examples/quickstart.py              # starts the server bundled in the wheel (rc.serve)
    python examples/quickstart.py HOST:PORT    # or uses a running server
"""
import sys

import numpy as np
import reward_critic as rc

rng = np.random.default_rng(0)
obs, actions = rng.normal(size=(4000, 3)), rng.normal(size=(4000, 1))
true = np.where(obs[:, 0] > 0, 2.5, 0.5)                      # the reward the job should see
noisy = true + (rng.random(4000) < 0.3)                        # 30% of rewards pushed up one unit

server = rc.Client(sys.argv[1]) if len(sys.argv) > 1 else rc.serve()   # rc.serve(): the bundled server, on a free port
with server as client:
    s = client.create_session(obs_dim=3, act_dim=1, method="gdrc")   # GDRC: nothing known of the noise
    fixed = s.correct(obs, actions, noisy)                      # one training round, then the mode
    print(f"rewards right: {np.mean(noisy == true):.0%} observed, {np.mean(fixed == true):.0%} corrected")

"""The paper's experiments, run through a reward-critic server.

- :mod:`.spec`: what a run is (:class:`RunSpec`, :class:`Perturbation`);
- :mod:`.presets`: the paper's grids and a ``quick`` smoke run;
- :mod:`.methods`: each correction method's session settings;
- :mod:`.algos`: the SB3 agents with the paper's hyperparameters;
- :mod:`.runner`: train, record, evaluate one run;
- :mod:`.results`: the resumable JSON-lines results file;
- :mod:`.report`: markdown tables and plots;
- :mod:`.synthetic`: the simulator-free benchmark (paper Fig. 1 and 2).

Command line: ``python -m reward_critic_experiments --help``. Install with ``pip install
./research`` after the client (it brings SB3, MuJoCo, matplotlib and rliable).
"""

from .presets import GROUPS, PRESETS, Preset, runs_of
from .spec import Perturbation, RunSpec

__all__ = ["GROUPS", "PRESETS", "Perturbation", "Preset", "RunSpec", "runs_of"]

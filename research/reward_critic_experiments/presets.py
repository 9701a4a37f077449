"""The paper's experiment grids (docs/algorithms.md, "The paper's experiment settings"), and a quick one.

Step counts are the paper's unless the preset says otherwise; ``--steps`` and ``--seeds``
override them. Sizing on a 2-core machine (measured, benchmarks/README.md): DQN CartPole
50k steps ~2 min a run, DDPG Pendulum 30k ~4 min, PPO Hopper 200k ~5-8 min.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from collections.abc import Sequence
from typing import Any

from .spec import Perturbation, RunSpec

MUJOCO = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Reacher-v5")


@dataclasses.dataclass(frozen=True)
class Preset:
    name: str
    description: str
    envs: tuple[str, ...]
    algo: str
    perturbations: tuple[Perturbation, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    steps: int
    eval_episodes: int = 20
    algo_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    session_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)

    def runs(
        self,
        seeds: Sequence[int] | None = None,
        steps: int | None = None,
        methods: Sequence[str] | None = None,
        eval_episodes: int | None = None,
        omegas: Sequence[float] | None = None,
        kinds: Sequence[str] | None = None,
    ) -> list[RunSpec]:
        """Every run of the grid, seed-major: all settings of seed 0 come first, so a grid
        stopped part-way still covers every setting with the seeds it reached. ``omegas``
        and ``kinds`` keep only the perturbations of those strengths and kinds."""
        perturbations = [
            p for p in self.perturbations if (omegas is None or p.omega in omegas) and (kinds is None or p.kind in kinds)
        ]
        runs = [
            RunSpec(
                env=env,
                algo=self.algo,
                # clean learns from the true reward: one run per family serves every omega.
                perturbation=Perturbation.clean() if m == "clean" else p,
                method=m,
                seed=s,
                steps=self.steps if steps is None else steps,
                eval_episodes=self.eval_episodes if eval_episodes is None else eval_episodes,
                algo_kwargs=dict(self.algo_kwargs),
                session_kwargs=dict(self.session_kwargs),
            )
            for s, env, p, m in itertools.product(seeds or self.seeds, self.envs, perturbations, methods or self.methods)
        ]
        # One clean run per seed serves every perturbation: the others are the same run.
        unique: dict[str, RunSpec] = {}
        for r in runs:
            unique.setdefault(json.dumps(r.to_dict(), sort_keys=True), r)
        return list(unique.values())


def _gcm(n_bins: Sequence[int], omegas: Sequence[float]) -> tuple[Perturbation, ...]:
    return tuple(Perturbation("gcm", omega=w, n_bins=n) for n in n_bins for w in omegas)


def _continuous() -> tuple[Perturbation, ...]:
    return (
        *(Perturbation("gaussian", omega=s) for s in (0.1, 0.2, 0.3, 0.4)),
        *(Perturbation("uniform", omega=w) for w in (0.1, 0.3, 0.5, 0.7)),
        *(Perturbation("range_uniform", omega=w) for w in (0.1, 0.3, 0.5, 0.7)),
    )


#: The settings screened for a cost of corruption to a reliable agent (Pendulum-v1, RL Zoo's
#: SAC at its 20k steps): GCM with one matrix for every seed, at strengths where its rows'
#: expectations are shuffled (0.5-0.9); the mode-preserving matrix that sends the best
#: rewards down; and zero-mean noise, for do-no-harm. Omega 0.8 sits between 0.7, where the
#: corruption's cost did not separate at 10 seeds, and 0.9, where 9 of the matrix's 17 rows
#: peak off the diagonal (no mode-taking method can recover those); at 0.8 every row still
#: peaks on it (margin 0.079).
AGENT_SCREEN = (
    *(Perturbation("gcm", omega=w, n_bins=17, matrix_seed=0) for w in (0.5, 0.7, 0.8, 0.9)),
    Perturbation("sink", omega=0.5, n_bins=17),
    Perturbation("gaussian", omega=1.0),
)

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "cartpole-dqn-flip",
            "CartPole-v1, DQN (RL Zoo hyperparameters), 50k steps, flip omega 0.1-0.4",
            ("CartPole-v1",),
            "dqn",
            tuple(Perturbation("flip", omega=w) for w in (0.1, 0.2, 0.3, 0.4)),
            ("none", "re", "sr", "drc"),
            seeds=tuple(range(5)),
            steps=50_000,
        ),
        Preset(
            "cartpole-dqn-flip-margin",
            "CartPole-v1 DQN as cartpole-dqn-flip, DRC with margin ln 1.5 (a reward moves only where "
            "the critic finds its bin 1.5 times likelier than the observed one): do unsure corrections "
            "cost DQN its return?",
            ("CartPole-v1",),
            "dqn",
            tuple(Perturbation("flip", omega=w) for w in (0.1, 0.2, 0.3, 0.4)),
            ("drc",),
            seeds=tuple(range(5)),
            steps=50_000,
            session_kwargs={"margin": 0.405},
        ),
        Preset(
            "pendulum-ddpg-gcm",
            "Pendulum-v1, DDPG (lr 1e-3, batch 200, 256x256), GCM n_r=17, omega 0.7/0.9; "
            "30k steps by default (the paper: 150k, ~18 min a run here)",
            ("Pendulum-v1",),
            "ddpg",
            _gcm([17], [0.7, 0.9]),
            ("none", "re", "sr_w", "drc", "gdrc"),
            seeds=(0, 1),
            steps=30_000,
        ),
        Preset(
            "pendulum-ddpg-gcm-150k",
            "Pendulum-v1, DDPG as pendulum-ddpg-gcm at the paper's budget (150k steps), omega 0.9 only, "
            "none against drc and drc_w: does the 30k-step shortfall close with the paper's step count?",
            ("Pendulum-v1",),
            "ddpg",
            _gcm([17], [0.9]),
            ("none", "drc", "drc_w"),
            seeds=(0, 1),
            steps=150_000,
        ),
        Preset(
            "pendulum-sac-screen",
            "Pendulum-v1, SAC (RL Zoo), 20k steps: does corruption cost the agent? clean against none, "
            "3 seeds, GCM (one matrix) omega 0.5/0.7/0.9, sink omega 0.5, Gaussian sigma 1",
            ("Pendulum-v1",),
            "sac",
            AGENT_SCREEN,
            ("clean", "none"),
            seeds=(0, 1, 2),
            steps=20_000,
        ),
        Preset(
            "pendulum-sac-agents",
            "Pendulum-v1, SAC (RL Zoo), 20k steps, the screen's settings with every method; "
            "10 seeds for clean/none/gdrc, run drc/drc_w with --seeds 0 1 2 3 4",
            ("Pendulum-v1",),
            "sac",
            AGENT_SCREEN,
            ("clean", "none", "gdrc", "drc", "drc_w"),
            seeds=tuple(range(10)),
            steps=20_000,
        ),
        Preset(
            "pendulum-td3-screen",
            "Pendulum-v1, TD3 (RL Zoo: 10k random steps, then one update a step), 20k steps: does "
            "corruption cost the agent? clean against none, 3 seeds, the screen's settings",
            ("Pendulum-v1",),
            "td3",
            AGENT_SCREEN,
            ("clean", "none"),
            seeds=(0, 1, 2),
            steps=20_000,
        ),
        Preset(
            "pendulum-td3-agents",
            "Pendulum-v1, TD3 (RL Zoo), 20k steps, the screen's settings with every method; "
            "10 seeds for clean/none/gdrc, run drc/drc_w/gdrc_relabel with --seeds 0 1 2 3 4",
            ("Pendulum-v1",),
            "td3",
            AGENT_SCREEN,
            ("clean", "none", "gdrc", "drc", "drc_w", "gdrc_relabel", "gdrc_hold"),
            seeds=tuple(range(10)),
            steps=20_000,
        ),
        Preset(
            "reacher-ppo-screen",
            "Reacher-v5, PPO (the paper's settings), 100k steps: does corruption cost a MuJoCo agent? "
            "GCM n_r=10 with one matrix at omega 0.5/0.7/0.9, the sink matrix, and for do-no-harm "
            "Gaussian noise (sigma 1) and the true reward itself (sigma 0). "
            "Nearly every Reacher reward lies in the top bin of (-12, 0), so the GCM's shifts of "
            "1.2 bury the reward's signal (a few tenths) in noise. 10 seeds for clean/none/gdrc; "
            "run drc/drc_w with --seeds 0 1 2 3 4",
            ("Reacher-v5",),
            "ppo",
            (
                *(Perturbation("gcm", omega=w, n_bins=10, matrix_seed=0) for w in (0.5, 0.7, 0.9)),
                Perturbation("sink", omega=0.5, n_bins=10),
                Perturbation("gaussian", omega=1.0),
                Perturbation("gaussian", omega=0.0),
            ),
            ("clean", "none", "gdrc", "drc", "drc_w"),
            seeds=tuple(range(10)),
            steps=100_000,
        ),
        *(
            Preset(
                f"reacher-ppo-{name}",
                f"Reacher-v5 PPO as reacher-ppo-screen, default GDRC with {what}: does a decoder that "
                "keeps the observed reward where the critic is unsure undo the harm GDRC's mode does "
                "to the agent at GCM omega 0.7? Report it with reacher-ppo-screen's results",
                ("Reacher-v5",),
                "ppo",
                tuple(Perturbation("gcm", omega=w, n_bins=10, matrix_seed=0) for w in (0.5, 0.7)),
                ("gdrc",),
                seeds=tuple(range(10)),
                steps=100_000,
                session_kwargs=kwargs,
            )
            for name, what, kwargs in (
                ("posterior", "the posterior decoder", {"decoder": "posterior"}),
                ("margin", "a margin of ln 2 (a reward moves only to a bin twice as likely as its own)", {"margin": 0.693}),
            )
        ),
        Preset(
            "hopper-ppo-gcm",
            "Hopper-v5, PPO (4000-step epochs, the paper's sizes), GCM n_r=10, omega 0.3/0.7, 200k steps",
            ("Hopper-v5",),
            "ppo",
            _gcm([10], [0.3, 0.7]),
            ("none", "re", "drc", "gdrc"),
            seeds=(0, 1),
            steps=200_000,
        ),
        Preset(
            "hopper-ppo-clean",
            "Hopper-v5 PPO as hopper-ppo-gcm on the true reward (GCM with omega 0 moves nothing): "
            "the return a perfect correction could reach at this budget",
            ("Hopper-v5",),
            "ppo",
            _gcm([10], [0.0]),
            ("none",),
            seeds=(0, 1, 2),
            steps=200_000,
        ),
        Preset(
            "hopper-ppo-gcm-gdrc-known-range",
            "Hopper-v5 PPO as hopper-ppo-gcm, GDRC told the perturbation's range (0.5, 6.5): "
            "is GDRC's shortfall there its range estimate or its choice of n_o?",
            ("Hopper-v5",),
            "ppo",
            _gcm([10], [0.3, 0.7]),
            ("gdrc",),
            seeds=(0, 1),
            steps=200_000,
            session_kwargs={"reward_range": (0.5, 6.5)},
        ),
        Preset(
            "mujoco-ppo-gcm",
            "The paper's full MuJoCo grid: 4 envs x GCM n_r 6/10/16 x omega 0.1-0.7, 10 seeds, 1M steps",
            MUJOCO,
            "ppo",
            _gcm([6, 10, 16], [0.1, 0.3, 0.5, 0.7]),
            ("none", "re", "sr_w", "drc", "gdrc"),
            seeds=tuple(range(10)),
            steps=1_000_000,
        ),
        Preset(
            "mujoco-ppo-continuous",
            "MuJoCo PPO under continuous perturbations (Gaussian, uniform, range-uniform): "
            "no known discretization, so GDRC against RE and no correction",
            MUJOCO,
            "ppo",
            _continuous(),
            ("none", "re", "gdrc"),
            seeds=tuple(range(10)),
            steps=1_000_000,
        ),
        Preset(
            "quick-dqn",
            "The DQN half of the smoke run: CartPole-v1, flip omega 0.3, every method, 3000 steps, small critics",
            ("CartPole-v1",),
            "dqn",
            (Perturbation("flip", omega=0.3),),
            ("none", "re", "sr_w", "sr", "drc", "drc_w", "gdrc", "gdrc_relabel"),
            seeds=(0,),
            steps=3000,
            eval_episodes=3,
            algo_kwargs={"learning_starts": 500},
            # Small critics: the smoke run checks the plumbing, not the critic's quality.
            session_kwargs={"hidden": [32, 32], "train_steps": 10},
        ),
        Preset(
            "quick-agents",
            "The agent-statistics smoke run: Pendulum-v1 SAC on the true and on a fixed-matrix GCM "
            "reward, 2 seeds, 600 steps (100 of them trained on)",
            ("Pendulum-v1",),
            "sac",
            (Perturbation("gcm", omega=0.5, n_bins=17, matrix_seed=0),),
            ("clean", "none"),
            seeds=(0, 1),
            steps=600,
            eval_episodes=1,
            algo_kwargs={"learning_starts": 500},
        ),
        Preset(
            "quick-ppo",
            "The PPO half of the smoke run: Hopper-v5, GCM n_r=10 omega 0.3, two 1024-step epochs",
            ("Hopper-v5",),
            "ppo",
            (Perturbation("gcm", omega=0.3, n_bins=10),),
            ("none", "re", "sr_w", "drc", "gdrc"),
            seeds=(0,),
            steps=2048,
            eval_episodes=2,
            algo_kwargs={"n_steps": 1024, "batch_size": 256, "n_epochs": 2},
            session_kwargs={"hidden": [32, 32], "train_steps": 10},
        ),
    )
}


#: Names that stand for several presets.
GROUPS: dict[str, tuple[str, ...]] = {
    # The smoke run for a 2-core machine (about a minute): both hooks, every method.
    "quick": ("quick-dqn", "quick-ppo"),
    # The results recorded in benchmarks/experiments.
    "paper-2core": ("cartpole-dqn-flip", "pendulum-ddpg-gcm", "hopper-ppo-gcm"),
}


def expand(names: Sequence[str]) -> list[str]:
    """Preset names with groups expanded.

    :raises ValueError: naming an unknown preset.
    """
    out = [p for n in names for p in GROUPS.get(n, (n,))]
    unknown = [n for n in out if n not in PRESETS]
    if unknown:
        raise ValueError(f"unknown preset(s) {unknown}; one of {sorted(PRESETS) + sorted(GROUPS)}")
    return out


def runs_of(names: Sequence[str], **overrides: Any) -> list[RunSpec]:
    """The runs of several presets (or groups), in order; ``overrides`` as :meth:`Preset.runs`."""
    return [r for n in expand(names) for r in PRESETS[n].runs(**overrides)]

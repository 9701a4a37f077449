"""The pre-registered agent benchmark: ``benchmarks/agent-benchmark/grid.json`` as runs.

The grid file is the registration; this module only reads it. A :class:`Grid` names tasks
(env, algorithm, budget, agent settings, the corruption's bins), corruption cells and
do-no-harm cells, the seeds, the matrix draws and the arms (which methods run where).
:func:`runs` turns an arm into :class:`~.spec.RunSpec` s, seed-major, so a grid stopped
part-way has every cell at the seeds it reached. Baselines (a zero-action and a random
policy) are evaluated here too: they train nothing.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from .spec import Perturbation, RunSpec

#: The registered grid, beside the benchmark's report (the commands run from the repo root;
#: the package is installed into the venv, away from the repo).
GRID = pathlib.Path("benchmarks/agent-benchmark/grid.json")
#: The cell of the clean reward itself (a do-no-harm cell): no perturbation at all.
CLEAN_REWARD = "clean_reward"
BASELINE_POLICIES = ("zero", "random")


@dataclasses.dataclass(frozen=True)
class Task:
    id: str
    env: str
    algo: str
    steps: int
    algo_kwargs: dict[str, Any]
    n_r: int
    reward_range: tuple[float, float] | None
    gaussian_sigma: float


@dataclasses.dataclass(frozen=True)
class Cell:
    """A corruption of a task, as the grid names it: ``kind`` and ``omega`` (``clean_reward``: none)."""

    kind: str
    omega: float
    do_no_harm: bool

    @property
    def label(self) -> str:
        if self.kind == CLEAN_REWARD:
            return "clean reward"
        sym = "σ" if self.kind == "gaussian" else "ω"
        return f"{self.kind} {sym}={self.omega:g}"


@dataclasses.dataclass(frozen=True)
class Grid:
    name: str
    seeds: tuple[int, ...]
    draw_base: int
    draw_count: int
    eval_episodes: int
    tasks: tuple[Task, ...]
    corruption_cells: tuple[tuple[str, float], ...]
    do_no_harm_cells: tuple[dict[str, Any], ...]
    arms: dict[str, Any]
    screen_tasks: tuple[str, ...] = ()

    def task(self, task_id: str) -> Task:
        for t in self.tasks:
            if t.id == task_id:
                return t
        raise ValueError(f"no task {task_id!r} in grid {self.name}; one of {[t.id for t in self.tasks]}")

    def cells(self, task: Task) -> list[Cell]:
        """The task's cells: the corruption cells, then the do-no-harm ones."""
        out = [Cell(kind, omega, do_no_harm=False) for kind, omega in self.corruption_cells]
        for c in self.do_no_harm_cells:
            if c["kind"] == CLEAN_REWARD:
                out.append(Cell(CLEAN_REWARD, 0.0, do_no_harm=True))
            elif c["kind"] == "gaussian":
                out.append(Cell("gaussian", task.gaussian_sigma, do_no_harm=True))
            else:
                raise ValueError(f"unknown do-no-harm cell {c!r}")
        return out

    def matrix_seed(self, seed: int) -> int:
        """The GCM matrix draw of a run of ``seed`` (the corruption as a random factor)."""
        return self.draw_base + seed % self.draw_count

    def perturbation(self, task: Task, cell: Cell, seed: int) -> Perturbation:
        if cell.kind == CLEAN_REWARD:
            return Perturbation.clean()
        if cell.kind == "gcm":
            return Perturbation("gcm", cell.omega, n_bins=task.n_r, reward_range=task.reward_range, matrix_seed=self.matrix_seed(seed))
        if cell.kind == "sink":
            return Perturbation("sink", cell.omega, n_bins=task.n_r, reward_range=task.reward_range)
        return Perturbation(cell.kind, cell.omega, reward_range=task.reward_range if cell.kind == "range_uniform" else None)


def _pair(v: Sequence[float] | None) -> tuple[float, float] | None:
    return None if v is None else (float(v[0]), float(v[1]))


def load(path: str | pathlib.Path = GRID) -> Grid:
    d = json.loads(pathlib.Path(path).read_text())
    tasks = tuple(
        Task(t["id"], t["env"], t["algo"], int(t["steps"]), dict(t["algo_kwargs"]), int(t["n_r"]),
             _pair(t["reward_range"]), float(t["gaussian_sigma"]))
        for t in d["tasks"]
    )
    draws = d["matrix_draws"]
    return Grid(
        name=d["name"],
        seeds=tuple(int(s) for s in d["seeds"]),
        draw_base=int(draws["base"]),
        draw_count=int(draws["count"]),
        eval_episodes=int(d["eval_episodes"]),
        tasks=tasks,
        corruption_cells=tuple((c["kind"], float(c["omega"])) for c in d["corruption_cells"]),
        do_no_harm_cells=tuple(d["do_no_harm_cells"]),
        arms=d["arms"],
        screen_tasks=tuple(d.get("screen", {}).get("tasks", ())),
    )


def _spec(grid: Grid, task: Task, cell: Cell, method: str, seed: int, trusted_share: float = 0.0) -> RunSpec:
    return RunSpec(
        env=task.env,
        algo=task.algo,
        perturbation=Perturbation.clean() if method == "clean" else grid.perturbation(task, cell, seed),
        method=method,
        seed=seed,
        steps=task.steps,
        eval_episodes=grid.eval_episodes,
        algo_kwargs=dict(task.algo_kwargs),
        trusted_share=trusted_share,
    )


def _arm_cells(grid: Grid, arm: str) -> list[tuple[str, Task, Cell]]:
    """(method, task, cell) of every cell an arm runs in."""
    spec = grid.arms[arm]
    if spec.get("cells") == "all":  # every method in every cell
        return [(m, t, c) for t in grid.tasks for c in grid.cells(t) for m in spec["methods"]]
    out = []
    for method, where in spec["methods"].items():
        for task_id, kind, omega in where:
            task = grid.task(task_id)
            out += [(method, task, c) for c in grid.cells(task) if (c.kind, c.omega) == (kind, float(omega))]
    return out


def runs(grid: Grid, arm: str, tasks: Sequence[str] | None = None, seeds: Sequence[int] | None = None) -> list[RunSpec]:
    """The runs of ``arm`` (a key of the grid's ``arms``), seed-major, each once.

    ``none`` in the clean-reward cell is the ``clean`` run (the reward is the true one either
    way), so it is not listed twice; ``clean`` is one run per task and seed for every cell.
    """
    if arm not in grid.arms:
        raise ValueError(f"no arm {arm!r} in grid {grid.name}; one of {sorted(grid.arms)}")
    if tasks is not None:
        for t in tasks:
            grid.task(t)  # unknown ids fail loudly
    chosen = [(m, t, c) for m, t, c in _arm_cells(grid, arm) if tasks is None or t.id in tasks]
    # The trusted arm runs each of its cells once per registered share of trusted steps.
    shares = [float(x) for x in grid.arms[arm].get("trusted_share", [0.0])]
    out: dict[str, RunSpec] = {}
    for seed in seeds if seeds is not None else grid.seeds:
        for method, task, cell in chosen:
            if method == "none" and cell.kind == CLEAN_REWARD:
                continue
            for share in shares:
                spec = _spec(grid, task, cell, method, seed, share)
                out.setdefault(json.dumps(spec.to_dict(), sort_keys=True), spec)
    return list(out.values())


def task_of(grid: Grid, spec: dict[str, Any]) -> Task | None:
    """The grid's task a recorded run belongs to (env, algorithm, budget, agent settings), or None."""
    for t in grid.tasks:
        if (spec["env"], spec["algo"], int(spec["steps"]), spec.get("algo_kwargs") or {}) == (t.env, t.algo, t.steps, t.algo_kwargs):
            return t
    return None


def cell_of(grid: Grid, task: Task, spec: dict[str, Any]) -> Cell | None:
    """The grid's cell of a recorded non-clean run, or None (a run of another grid)."""
    p = spec["perturbation"]
    for c in grid.cells(task):
        if c.kind == CLEAN_REWARD and p["kind"] == "gaussian" and float(p["omega"]) == 0.0:
            return c
        if c.kind == p["kind"] and float(p["omega"]) == c.omega and c.kind != CLEAN_REWARD:
            if c.kind == "gcm" and p.get("matrix_seed") != grid.matrix_seed(int(spec["seed"])):
                return None
            return c
    return None


def baseline_key(task: Task, policy: str, seed: int, episodes: int) -> str:
    return f"{task.id}/{policy}/{seed}/{episodes}"


def baseline(task: Task, policy: str, seed: int, episodes: int) -> dict[str, Any]:
    """True returns of a zero-action or a uniform random policy on the evaluation starts of
    ``seed`` (those ``runner.evaluate`` uses), as a record of the baselines file."""
    if policy not in BASELINE_POLICIES:
        raise ValueError(f"unknown baseline {policy!r}; one of {BASELINE_POLICIES}")
    env = gym.make(task.env)
    space = env.action_space
    assert isinstance(space, gym.spaces.Box), "the grid's tasks have continuous actions"
    space.seed(seed)
    returns = []
    for ep in range(episodes):
        env.reset(seed=10_000 + 100 * seed + ep)  # runner.evaluate's starts
        done, total = False, 0.0
        while not done:
            action = np.zeros(space.shape, dtype=space.dtype) if policy == "zero" else space.sample()
            _, r, terminated, truncated, _ = env.step(action)
            total += float(r)
            done = terminated or truncated
        returns.append(round(total, 4))
    env.close()  # type: ignore[no-untyped-call, unused-ignore]  # untyped in gymnasium 1.2
    return {"key": baseline_key(task, policy, seed, episodes), "task": task.id, "policy": policy, "seed": seed,
            "eval_returns": returns, "eval_mean": float(np.mean(returns))}

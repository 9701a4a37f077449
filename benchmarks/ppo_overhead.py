"""Wall time of PPO on Hopper-v5 with and without reward correction, side by side.

    python benchmarks/ppo_overhead.py --server 127.0.0.1:50051 --steps 20000 --repeats 3
    python benchmarks/ppo_overhead.py --server ADDR --n-envs 8 --variants "plain PPO" "PPO + GDRC (lattice)" "PPO + GDRC pipelined"

Variants: plain PPO (no callback), PPO + DRC (n_r 10 on the paper's range), PPO + GDRC
(default: bins on the lattice), the same with the round trained in the background while
the next rollout is collected (``pipelined=True``), the same never waiting for a round
(``merge_rounds=True``: a rollout that ends while a round trains goes with the next), and PPO + GDRC with the paper's
candidate ensemble. ``--n-envs`` steps several envs per rollout step (the rollout keeps
the paper's 4000 steps in all: ``n_steps = 4000 // n_envs``). Every
variant trains on the same GCM-perturbed env (n_r 10, omega 0.3) with the paper's PPO
settings (4000-step epochs, so one round per epoch). Variants run interleaved, repeat by
repeat, so machine noise hits them alike; medians and ratios to plain PPO are printed as
one markdown table. A benchmark, not a test.

CPU time is counted beside the wall time: the benchmark's own (PPO and the envs) and,
with ``--server-pid``, the server's (``/proc/PID/stat``), so a table shows how much of a
correction's cost is work on the server's cores rather than a wait. On a machine with
``C`` cores, a run cannot be shorter than ``(PPO cpu + server cpu) / C``: that bound is
printed as ``cpu bound``. ``in hook`` is the wall time the loop spent inside the
callback (recording steps, the correction at each rollout's end, waiting for a round, the
last round's flush): the loop's stall, which machine speed moves far less than it moves
the whole run (on a noisy VM, plain PPO's repeats differ by more than 10%). ``flush s``
is the part of it spent at the end of ``learn()`` waiting for the last rollout's round, a
cost paid once per ``learn()`` whatever its length.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time

import gymnasium as gym
import reward_critic as rc
import torch
from reward_critic import perturb
from reward_critic.sb3 import RewardCorrectionCallback, action_dim
from reward_critic_experiments.algos import make_model
from stable_baselines3.common.vec_env import DummyVecEnv

VARIANTS = {
    "plain PPO": None,
    "PPO + DRC": dict(method="drc", n_bins=10, reward_range=(0.5, 6.5)),
    "PPO + GDRC (lattice)": dict(method="gdrc"),
    "PPO + GDRC pipelined": dict(method="gdrc", pipelined=True),
    "PPO + GDRC pipelined, merged": dict(method="gdrc", pipelined=True, merge_rounds=True),
    "PPO + GDRC (candidates)": dict(method="gdrc", bins="candidates"),
}


def server_cpu(pid: int | None) -> float:
    """The process's user + system CPU seconds (0 without a pid)."""
    if pid is None:
        return 0.0
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class TimedCallback(RewardCorrectionCallback):
    """The callback, with the wall time the loop spends in it added up in ``in_hook``."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        self.in_hook = 0.0
        self.in_flush = 0.0

    def _timed(self, hook):  # noqa: ANN001, ANN202 (a benchmark helper)
        t0 = time.perf_counter()
        try:
            return hook()
        finally:
            self.in_hook += time.perf_counter() - t0

    def _on_step(self) -> bool:
        return self._timed(super()._on_step)

    def _on_rollout_end(self) -> None:
        self._timed(super()._on_rollout_end)

    def _on_training_end(self) -> None:
        before = self.in_hook
        self._timed(super()._on_training_end)
        self.in_flush = self.in_hook - before


@dataclasses.dataclass
class Run:
    wall: float  # seconds of learn()
    own_cpu: float  # CPU seconds of this process (PPO, the envs, the client)
    server_cpu: float  # CPU seconds of the server (0 without --server-pid)
    in_hook: float  # wall seconds inside the callback
    in_flush: float  # of which at the end of learn(), waiting for the last round


def one(client: rc.Client, kw: dict | None, steps: int, seed: int, n_envs: int = 1, server_pid: int | None = None) -> Run:
    """One learn() of the variant ``kw`` (None: plain PPO)."""
    env = DummyVecEnv([lambda i=i: perturb.GCMPerturbation(gym.make("Hopper-v5"), n_bins=10, omega=0.3, seed=seed * 100 + i, matrix_seed=seed) for i in range(n_envs)])
    model = make_model("ppo", "Hopper-v5", env, seed, {"n_steps": 4000 // n_envs} if n_envs > 1 else {})
    session = None
    callback = None
    if kw is not None:
        kw = dict(kw)
        pipelined = kw.pop("pipelined", False)
        merge_rounds = kw.pop("merge_rounds", False)
        session = client.create_session(obs_dim=11, act_dim=action_dim(env.action_space), seed=seed, **kw)
        callback = TimedCallback(session, pipelined=pipelined, merge_rounds=merge_rounds)
    s0, c0, t0 = server_cpu(server_pid), time.process_time(), time.perf_counter()
    model.learn(steps, callback=callback)
    run = Run(time.perf_counter() - t0, time.process_time() - c0, server_cpu(server_pid) - s0, callback.in_hook if callback else 0.0, callback.in_flush if callback else 0.0)
    if session is not None:
        print(f"  rounds {session.stats().rounds}", flush=True)
        session.delete()
    env.close()
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--n-envs", type=int, default=1, help="envs stepped per rollout step")
    ap.add_argument("--server-pid", type=int, help="the server's pid, to count its CPU time (same machine)")
    args = ap.parse_args()
    torch.set_num_threads(1)  # leave the other core to the server
    runs: dict[str, list[Run]] = {v: [] for v in args.variants}
    with rc.Client(args.server) as client:
        # One short plain run first, not counted: the process's first learn() pays torch's
        # and MuJoCo's warm-up, which would otherwise land on the first variant.
        one(client, None, 4000, seed=99, n_envs=args.n_envs)
        for r in range(args.repeats):
            for v in args.variants:
                run = one(client, VARIANTS[v], args.steps, seed=r, n_envs=args.n_envs, server_pid=args.server_pid)
                runs[v].append(run)
                print(f"repeat {r} {v}: {run.wall:.1f} s (cpu: PPO {run.own_cpu:.1f} s, server {run.server_cpu:.1f} s; in hook {run.in_hook:.2f} s, flush {run.in_flush:.2f} s)", flush=True)
    def medians(rs: list[Run]) -> Run:
        return Run(*(statistics.median(getattr(r, f.name) for r in rs) for f in dataclasses.fields(Run)))

    base = medians(runs["plain PPO"]).wall if "plain PPO" in runs else None
    print(f"\n{args.steps} steps, {args.n_envs} envs, {args.repeats} repeats, medians\n")
    cores = os.cpu_count() or 1
    print(f"| variant | median s | runs | x plain PPO | in hook s | flush s | PPO cpu s | server cpu s | cpu bound ({cores} cores) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for v, rs in runs.items():
        m = medians(rs)
        bound = max(m.own_cpu, (m.own_cpu + m.server_cpu) / cores)
        ratio = f"{m.wall / base:.2f}" if base else ""
        hook = f"{m.in_hook:.2f}" + (f" ({m.in_hook / base:.3f})" if base else "")
        bound_text = f"{bound:.1f}" + (f" ({bound / base:.2f})" if base else "")
        runs_text = ", ".join(f"{r.wall:.1f}" for r in rs)
        print(f"| {v} | {m.wall:.1f} | {runs_text} | {ratio} | {hook} | {m.in_flush:.2f} | {m.own_cpu:.1f} | {m.server_cpu:.1f} | {bound_text} |")


if __name__ == "__main__":
    main()

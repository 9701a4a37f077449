"""``python -m reward_critic_experiments``: run and report the paper's experiments.

    python -m reward_critic_experiments list
    python -m reward_critic_experiments run quick --server 127.0.0.1:50051 --out results/quick.jsonl
    python -m reward_critic_experiments report results/quick.jsonl --out results/quick
    python -m reward_critic_experiments synthetic --server 127.0.0.1:50051 --out results/synthetic
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING

from reward_critic.errors import RewardCriticError
from tqdm.auto import tqdm

if TYPE_CHECKING:
    from reward_critic.client import Client

    from .spec import RunSpec


def _client(args: argparse.Namespace) -> Client:
    from reward_critic.client import Client

    token = None
    if args.token_file:
        with open(args.token_file) as f:
            token = f.read().strip()
    return Client(args.server, token=token, timeout=None)


def cmd_list(args: argparse.Namespace) -> int:
    from .presets import GROUPS, PRESETS

    for p in PRESETS.values():
        n = len(p.runs())
        print(f"{p.name:24} {n:5} runs  {p.description}")
    for name, members in GROUPS.items():
        print(f"{name:24} group: {' + '.join(members)}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    import torch

    from .methods import METHODS
    from .presets import runs_of

    if args.steps is not None and args.steps < 1:
        raise ValueError("--steps must be positive")
    if args.eval_episodes is not None and not 1 <= args.eval_episodes <= 100:
        raise ValueError("--eval-episodes must be in 1..100 (evaluation seeds of different training seeds stay apart)")
    if args.methods:
        unknown = [m for m in args.methods if m not in METHODS]
        if unknown:
            raise ValueError(f"unknown method {unknown[0]!r}; one of {METHODS}")
    torch.set_num_threads(args.torch_threads)
    specs = runs_of(args.presets, seeds=args.seeds, steps=args.steps, methods=args.methods, eval_episodes=args.eval_episodes, omegas=args.omegas,
                    kinds=args.kinds)
    return _run_specs(specs, args, lambda _: args.out)


def _run_specs(specs: list[RunSpec], args: argparse.Namespace, out_of: Callable[[RunSpec], str]) -> int:
    """Runs the specs not yet in their results file ``out_of(spec)``, appending each record as
    it finishes (under a file lock: lanes may share a file). With ``--claims``, a run another
    lane has claimed is left to it."""
    from . import results, runner

    keys: dict[str, RunSpec] = {}
    for s in specs:
        try:
            keys.setdefault(runner.run_key(s), s)  # the same run named twice runs once
        except ValueError as e:  # e.g. drc asked of a perturbation without known bins
            print(f"skipped {s.env} {s.perturbation.label} {s.method}: {e}", file=sys.stderr)
    outs = {out_of(s) for s in keys.values()}
    done = set().union(*(results.done_keys(o) for o in outs)) if outs else set()
    todo = [(k, s) for k, s in keys.items() if k not in done]
    print(f"{len(keys)} runs, {len(keys) - len(todo)} already in {', '.join(sorted(outs))}, {len(todo)} to run", flush=True)
    if args.dry_run:
        for _, s in todo:
            print(json.dumps(s.to_dict()))
        return 0
    failed = 0
    claims = getattr(args, "claims", None)
    with _client(args) as client, tqdm(total=len(todo), desc="runs", unit="run", disable=args.no_progress) as bar:
        if todo:
            client.list_sessions()  # fail fast, once, when the server is not there
        for key, spec in todo:
            bar.set_postfix_str(f"{spec.env} {spec.perturbation.label} {spec.method} seed {spec.seed}")
            if key in results.done_keys(out_of(spec)):  # finished meanwhile by another process on the same file
                tqdm.write(f"{spec.env} {spec.algo} {spec.perturbation.label} {spec.method} seed {spec.seed}: already done")
                bar.update(1)
                continue
            if claims and not results.claim(claims, key):  # another lane runs it
                bar.update(1)
                continue
            try:
                record = runner.run(spec, client, progress=not args.no_progress)
            except Exception:  # one broken run must not take the rest of a long grid with it
                failed += 1
                if claims:
                    results.release(claims, key)
                tqdm.write(f"run failed: {json.dumps(spec.to_dict())}\n{traceback.format_exc()}", file=sys.stderr)
                bar.update(1)
                continue
            results.append(out_of(spec), record)
            tqdm.write(
                f"{spec.env} {spec.algo} {spec.perturbation.label} {spec.method} seed {spec.seed}: "
                f"true return {record['eval_mean']:.1f} ({record['train_seconds']:.0f} s)"
            )
            bar.update(1)
    if failed:
        print(f"{failed} run(s) failed; rerun the same command to retry them", file=sys.stderr)
    return 1 if failed else 0


def _bench_out(args: argparse.Namespace, spec: RunSpec) -> str:
    """``DIR/ARM-TASK.jsonl``: one results file per arm and task (lanes may share one)."""
    from . import benchmark

    grid = benchmark.load(args.grid)
    task = benchmark.task_of(grid, spec.to_dict())
    assert task is not None, "the grid's own runs belong to its tasks"
    return os.path.join(args.out, f"{args.arm}-{task.id}.jsonl")


def cmd_bench(args: argparse.Namespace) -> int:
    """The pre-registered agent benchmark (benchmarks/agent-benchmark)."""
    import pathlib

    from . import benchmark, results

    grid = benchmark.load(args.grid)
    if args.bench_command == "plan":
        for arm in grid.arms:
            specs = benchmark.runs(grid, arm, args.tasks)
            print(f"{arm:10} {len(specs):4} runs")
        print(f"(every listed task, the screened ones too: {', '.join(grid.screen_tasks)}; the report drops what the screen drops)")
        return 0
    if args.bench_command == "run":
        import torch

        torch.set_num_threads(args.torch_threads)
        specs = [s for s in benchmark.runs(grid, args.arm, args.tasks, args.seeds) if not args.methods or s.method in args.methods]
        return _run_specs(specs, args, lambda spec: _bench_out(args, spec))
    if args.bench_command == "screen":
        from . import benchmark_report

        files = sorted(pathlib.Path(args.results).glob("*.jsonl"))
        records = [r for f in files if f.name != "baselines.jsonl" for r in results.load(f)]
        baselines = results.load(pathlib.Path(args.results) / "baselines.jsonl")
        failed = 0
        for task_id in args.tasks or grid.screen_tasks:
            verdict = benchmark_report.competence(grid, grid.task(task_id), records, baselines)
            print(f"{task_id}: {verdict}")
            failed += not verdict.startswith("kept")
        return 1 if failed else 0
    if args.bench_command == "baselines":
        path = os.path.join(args.out, "baselines.jsonl")
        done = results.done_keys(path)
        for task in grid.tasks:
            if args.tasks and task.id not in args.tasks:
                continue
            for policy in benchmark.BASELINE_POLICIES:
                for seed in grid.seeds:
                    if benchmark.baseline_key(task, policy, seed, grid.eval_episodes) not in done:
                        results.append(path, benchmark.baseline(task, policy, seed, grid.eval_episodes))
                print(f"{task.id} {policy}: done", flush=True)
        return 0
    from . import benchmark_report

    files = sorted(pathlib.Path(args.results).glob("*.jsonl"))
    records = list({r["key"]: r for f in files if f.name != "baselines.jsonl" for r in results.load(f)}.values())
    baselines = results.load(pathlib.Path(args.results) / "baselines.jsonl")
    print(benchmark_report.write(grid, records, baselines, pathlib.Path(args.out)))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from . import report, results

    missing = [p for p in args.results if not os.path.exists(p)]
    if missing:
        raise ValueError(f"no such results file: {', '.join(missing)}")
    # The same run in two files (or twice in one) counts once.
    records = list({r["key"]: r for path in args.results for r in results.load(path)}.values())
    if not records:
        print(f"no results in {args.results}", file=sys.stderr)
        return 1
    written = report.write(records, args.out)
    for path in written:
        print(path)
    return 0


def cmd_agents(args: argparse.Namespace) -> int:
    import pathlib
    import re

    from . import agents, results

    records = list({r["key"]: r for path in args.results for r in results.load(path)}.values())
    if not records:
        print(f"no results in {args.results}", file=sys.stderr)
        return 1
    out = pathlib.Path(args.out)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    settings = agents.settings(records)
    text = agents.markdown([agents.verdict(s) for s in settings])
    for s in settings:
        name = re.sub(r"[^a-z0-9]+", "_", s.name.lower()).strip("_")
        agents.plot_learning(s, records, str(out / "plots" / f"agent_{name}.png"))
        text += f"\n![{s.name}](plots/agent_{name}.png)\n"
    (out / "agents.md").write_text(text)
    print(out / "agents.md")
    return 0


def cmd_synthetic(args: argparse.Namespace) -> int:
    from . import synthetic

    with _client(args) as client:
        written = synthetic.main(client, args)
    for path in written:
        print(path)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    import pathlib

    from . import replay

    perts = [*(replay.GCM_GRID if "gcm" in args.noise else ()), *(replay.CONTINUOUS if "continuous" in args.noise else ())]
    if args.omegas:
        perts = [p for p in perts if p.omega in args.omegas]
    if args.n_r:
        perts = [p for p in perts if p.n_bins in args.n_r or p.kind != "gcm"]
    todo = replay.settings(args.envs, args.seeds, args.steps, perts)
    with _client(args) as client:
        replay.run(client, todo, args.methods, pathlib.Path(args.out), log=lambda m: print(m, flush=True))
    return 0


def cmd_replay_report(args: argparse.Namespace) -> int:
    import pathlib

    from . import replay

    records = list({r["key"]: r for path in args.results for r in replay.load(pathlib.Path(path))}.values())
    if not records:
        print(f"no results in {args.results}", file=sys.stderr)
        return 1
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "replay.md").write_text(replay.markdown(records))
    for path in [out / "replay.md", *replay.plot(records, out)]:
        print(path)
    return 0


def _default_grid() -> str:
    from .benchmark import GRID

    return str(GRID)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m reward_critic_experiments", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)

    def server_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--server", default=os.environ.get("REWARD_CRITIC_ADDRESS", "127.0.0.1:50051"), help="host:port (env REWARD_CRITIC_ADDRESS)")
        p.add_argument("--token-file", help="a file holding the bearer token, when the server requires one")

    sub.add_parser("list", help="the presets and their run counts").set_defaults(func=cmd_list)

    p = sub.add_parser("run", help="run presets; finished runs in --out are skipped")
    p.add_argument("presets", nargs="+", help="preset or group names (see `list`)")
    server_args(p)
    p.add_argument("--out", required=True, help="results file (JSON lines), appended to")
    p.add_argument("--seeds", type=int, nargs="+", help="override the preset's seeds")
    p.add_argument("--steps", type=int, help="override the preset's training steps")
    p.add_argument("--methods", nargs="+", help="override the preset's methods")
    p.add_argument("--omegas", type=float, nargs="+", help="only the preset's perturbations of these strengths")
    p.add_argument("--kinds", nargs="+", help="only the preset's perturbations of these kinds (gcm, sink, gaussian, ...)")
    p.add_argument("--eval-episodes", type=int, help="override the preset's evaluation episodes (20)")
    p.add_argument("--torch-threads", type=int, default=1, help="torch threads for the agent (1: leave cores to the server)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--dry-run", action="store_true", help="print the runs still to do and stop")
    p.set_defaults(func=cmd_run)

    bench = sub.add_parser("bench", help="the pre-registered agent benchmark (benchmarks/agent-benchmark)")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    for name, text in (("plan", "the runs each arm lists"), ("run", "run (or resume) an arm's runs"),
                       ("screen", "is each screened task's clean agent above both baselines? (exit 1 if not)"),
                       ("baselines", "evaluate the zero-action and random policies"), ("report", "the report from the results")):
        p = bench_sub.add_parser(name, help=text)
        p.add_argument("--grid", default=str(_default_grid()), help="the grid file (default: the registered one)")
        p.add_argument("--tasks", nargs="+", help="only these task ids")
        if name == "run":
            server_args(p)
            p.add_argument("--arm", required=True, help="base, headline, told_more")
            p.add_argument("--out", required=True, help="results directory: one ARM-TASK.jsonl a task")
            p.add_argument("--seeds", type=int, nargs="+", help="only these of the grid's seeds")
            p.add_argument("--methods", nargs="+", help="only these of the arm's methods")
            p.add_argument("--torch-threads", type=int, default=1)
            p.add_argument("--no-progress", action="store_true")
            p.add_argument("--dry-run", action="store_true")
            p.add_argument("--claims", help="a directory the lanes share: each run is taken by the first lane to claim it")
        if name == "baselines":
            p.add_argument("--out", required=True, help="results directory (baselines.jsonl)")
        if name == "screen":
            p.add_argument("--results", required=True, help="results directory")
        if name == "report":
            p.add_argument("--results", required=True, help="results directory")
            p.add_argument("--out", required=True, help="directory for report.md and its plot")
        p.set_defaults(func=cmd_bench)

    p = sub.add_parser("report", help="markdown tables, CSV and PNG plots from results files")
    p.add_argument("results", nargs="+", help="results files (JSON lines)")
    p.add_argument("--out", required=True, help="directory for results.md, summary.csv and plots")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("agents", help="does a correction make the agent better? IQM with 95% intervals, cost, gap closure")
    p.add_argument("results", nargs="+", help="results files (JSON lines)")
    p.add_argument("--out", required=True, help="directory for agents.md and its plots")
    p.set_defaults(func=cmd_agents)

    p = sub.add_parser("synthetic", help="the simulator-free benchmark (paper Fig. 1 and 2) through the server")
    server_args(p)
    p.add_argument("--out", required=True, help="directory for synthetic.json, synthetic.md and plots")
    p.add_argument("--n-r", type=int, nargs="+", default=[6, 10], help="true numbers of reward bins")
    p.add_argument("--omega", type=float, default=0.4)
    p.add_argument("--candidates", type=int, nargs="+", default=list(range(2, 19)), help="n_o values of the DRC sweep")
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--samples", type=int, default=4000, help="samples a round")
    p.add_argument("--dim", type=int, default=8, help="feature dimension")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_synthetic)

    p = sub.add_parser("replay", help="the MuJoCo replay suite: recorded rollouts, perturbed, streamed through the server in rounds")
    server_args(p)
    p.add_argument("--out", required=True, help="results file (JSON lines), appended to; finished settings are skipped")
    p.add_argument("--envs", nargs="+", default=["Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Reacher-v5"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="rollout seeds (a missing rollout is recorded first)")
    p.add_argument("--steps", type=int, default=56_000, help="steps per rollout")
    p.add_argument("--noise", nargs="+", default=["gcm", "continuous"], choices=["gcm", "continuous"])
    p.add_argument("--omegas", type=float, nargs="+", help="only these strengths")
    p.add_argument("--n-r", type=int, nargs="+", help="only GCM settings with these n_r")
    p.add_argument("--methods", nargs="+", default=["none", "drc", "gdrc", "gdrc_next", "gdrc_candidates"])
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("replay-report", help="tables and plots from replay results")
    p.add_argument("results", nargs="+")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_replay_report)

    args = ap.parse_args(argv)
    try:
        func: Callable[[argparse.Namespace], int] = args.func
        return func(args)
    except ValueError as e:  # bad preset, method or perturbation: say which, no traceback
        print(f"error: {e}", file=sys.stderr)
        return 2
    except RewardCriticError as e:  # e.g. the server is not reachable
        print(f"error: {args.server}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env bash
# Runs, or resumes, the pre-registered agent benchmark (PREREGISTRATION.md, grid.json) in two
# lanes against one server, in the registered order: the MuJoCo screen (clean seeds 0-4 and
# the baselines), then the arm given (default: base), seed-major, then the report.
# Finished runs are kept in benchmarks/results/agent-benchmark/ARM-TASK.jsonl and skipped when
# this runs again, so it can be stopped at any time and restarted in a later session.
#   benchmarks/agent-benchmark/run.sh [ARM]        from the repo root, after ./scripts/test made .venv
# PY and SERVER name another venv's python and another server binary (a copy, so that a
# rebuild of target/ does not change the binary under a running grid).
set -euo pipefail
cd "$(dirname "$0")/../.."
arm=${1:-base}
py=${PY:-.venv/bin/python}
server=${SERVER:-target/release/reward-critic-server}
results=benchmarks/results/agent-benchmark
bench() { "$py" -m reward_critic_experiments bench "$@"; }

data=$(mktemp -d)
log=$(mktemp)
"$server" --listen 127.0.0.1:0 --data-dir "$data" >"$log" 2>/dev/null &
pid=$!
trap 'kill $pid 2>/dev/null; wait $pid 2>/dev/null; rm -rf "$data" "$log"' EXIT
for _ in $(seq 100); do grep -q listening "$log" && break; sleep 0.1; done
addr=$(sed -n 's/^listening on //p' "$log")
until "$server" --health-check --listen "$addr" >/dev/null; do sleep 0.1; done

bench baselines --out "$results"
lane() {  # lane PENDULUM_TASK MUJOCO_TASK...: each MuJoCo task is screened first
    local tasks=("$1")
    for mujoco in "${@:2}"; do
        bench run --arm base --tasks "$mujoco" --methods clean --seeds 0 1 2 3 4 --server "$addr" --out "$results" --no-progress
        if bench screen --results "$results" --tasks "$mujoco"; then tasks+=("$mujoco"); fi
    done
    bench run --arm "$arm" --tasks "${tasks[@]}" --server "$addr" --out "$results" --no-progress
}
lane pendulum-td3 reacher-ppo > "$results/lane-a.log" 2>&1 &
lane pendulum-sac halfcheetah-ppo walker2d-ppo > "$results/lane-b.log" 2>&1 &
wait
bench report --results "$results" --out benchmarks/agent-benchmark

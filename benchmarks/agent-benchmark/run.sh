#!/usr/bin/env bash
# Runs, or resumes, the pre-registered agent benchmark (PREREGISTRATION.md, grid.json) in two
# lanes against one server, in the registered order: the baselines and the MuJoCo screen
# (clean seeds 0-4), then the arm given (default: base), seed-major, then the report. Arms
# joined by commas (base,headline) run seed by seed: every arm's seed 0, then seed 1, ...
# Finished runs are kept in benchmarks/results/agent-benchmark/ARM-TASK.jsonl and skipped when
# this runs again, so it can be stopped at any time and restarted in a later session.
#   benchmarks/agent-benchmark/run.sh [ARM[,ARM...]]   from the repo root, after ./scripts/test made .venv
# PY and SERVER name another venv's python and another server binary (a copy, so that a
# rebuild of target/ does not change the binary under a running grid).
set -euo pipefail
cd "$(dirname "$0")/../.."
IFS=, read -r -a arms <<<"${1:-base}"
py=${PY:-.venv/bin/python}
server=${SERVER:-target/release/reward-critic-server}
results=benchmarks/results/agent-benchmark
# The grid's seeds, its tasks and the screened ones, as the package reads grid.json.
grid=$("$py" -c '
from reward_critic_experiments import benchmark
grid = benchmark.load()
print(*grid.seeds)
print(*(t.id for t in grid.tasks))
print(*grid.screen_tasks)')
{ read -r seeds; read -r -a all_tasks; read -r -a screened; } <<<"$grid"
bench() { "$py" -m reward_critic_experiments bench "$@"; }

data=$(mktemp -d)
log=$(mktemp)
"$server" --listen 127.0.0.1:0 --data-dir "$data" >"$log" 2>/dev/null &
pid=$!
# The two lanes work through one list: each run is taken by the first lane to claim it
# (a directory in $claims), so neither lane idles while the other has runs left.
claims=$(mktemp -d)
# On exit, stop the lanes too: their loops (the background jobs) and the runs they started.
trap 'kill $(jobs -p) 2>/dev/null; pkill -f -- "--claims $claims" 2>/dev/null; wait $pid 2>/dev/null; rm -rf "$data" "$log" "$claims"' EXIT
for _ in $(seq 100); do grep -q listening "$log" && break; sleep 0.1; done
addr=$(sed -n 's/^listening on //p' "$log")
until "$server" --health-check --listen "$addr" >/dev/null; do sleep 0.1; done

bench baselines --out "$results"
run() { bench run "$@" --server "$addr" --out "$results" --claims "$claims" --no-progress || true; }  # a failed run is retried by the next start
# The screen first: the screened tasks' clean seeds 0-4, then each task's verdict.
screen_runs() { for task in "${screened[@]}"; do run --arm base --tasks "$task" --methods clean --seeds 0 1 2 3 4; done; }
# `wait` names the lanes: a bare one would wait for the server too.
screen_runs >>"$results/lane-a.log" 2>&1 &
a=$!
screen_runs >>"$results/lane-b.log" 2>&1 &
wait $a $!
tasks=()
for task in "${all_tasks[@]}"; do
    if [[ " ${screened[*]} " != *" $task "* ]] || bench screen --results "$results" --tasks "$task"; then tasks+=("$task"); fi
done
lane() {
    for seed in $seeds; do
        for arm in "${arms[@]}"; do
            run --arm "$arm" --tasks "${tasks[@]}" --seeds "$seed"
        done
    done
}
lane >>"$results/lane-a.log" 2>&1 &
a=$!
lane >>"$results/lane-b.log" 2>&1 &
wait $a $!
bench report --results "$results" --out benchmarks/agent-benchmark

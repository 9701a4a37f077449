#!/usr/bin/env bash
# Two servers side by side for ppo_overhead.py: both run, and the benchmark alternates
# between them, one repeat of the variants per turn, so the machine's drift falls on both.
# Summarise the output with benchmarks/ppo_overhead_summary.py OUT A,B.
#
#   benchmarks/ppo_overhead_ab.sh ENVS STEPS TURNS OUT "A_LABEL" "A_CMD" "B_LABEL" "B_CMD" [VARIANT ...]
#
# A_CMD and B_CMD start a server (without --listen/--data-dir), e.g. "/tmp/old/reward-critic-server"
# or "env RAYON_NUM_THREADS=1 target/release/reward-critic-server". PYTHON defaults to python3.
set -euo pipefail
envs=$1 steps=$2 turns=$3 out=$4 a_label=$5 a_cmd=$6 b_label=$7 b_cmd=$8
shift 8
variants=("$@")
[ ${#variants[@]} -gt 0 ] || variants=("plain PPO" "PPO + GDRC (lattice)" "PPO + GDRC pipelined")
here=$(cd "$(dirname "$0")" && pwd)
work=$(mktemp -d)
trap 'kill $a_pid $b_pid 2>/dev/null; rm -rf "$work"' EXIT
$a_cmd --listen 127.0.0.1:50061 --data-dir "$work/a" > "$work/a.log" 2>&1 & a_pid=$!
$b_cmd --listen 127.0.0.1:50062 --data-dir "$work/b" > "$work/b.log" 2>&1 & b_pid=$!
sleep 3
for turn in $(seq 1 "$turns"); do
    for side in a b; do
        if [ $side = a ]; then label=$a_label port=50061 pid=$a_pid; else label=$b_label port=50062 pid=$b_pid; fi
        echo "=== rep $turn server $label" >> "$out"
        "${PYTHON:-python3}" "$here/ppo_overhead.py" --server 127.0.0.1:$port --server-pid $pid \
            --steps "$steps" --repeats 1 --n-envs "$envs" --variants "${variants[@]}" >> "$out" 2>&1
    done
done
echo done >> "$out"

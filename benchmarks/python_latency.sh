#!/usr/bin/env bash
# Latency of correct from the Python client (issue 4). Starts a release server on a
# free port with a throwaway data dir, runs benchmarks/python_latency.py (in .venv), stops it.
# Usage: benchmarks/python_latency.sh (after ./scripts/test made .venv)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p reward-critic-server --bin reward-critic-server
data=$(mktemp -d)
out=$(mktemp)
target/release/reward-critic-server --listen 127.0.0.1:0 --data-dir "$data" >"$out" 2>/dev/null &
pid=$!
trap 'kill $pid 2>/dev/null; wait $pid 2>/dev/null; rm -rf "$data" "$out"' EXIT
for _ in $(seq 100); do grep -q listening "$out" && break; sleep 0.1; done
addr=$(sed -n 's/^listening on //p' "$out")
until target/release/reward-critic-server --health-check --listen "$addr" >/dev/null; do sleep 0.1; done
.venv/bin/python benchmarks/python_latency.py "$addr"

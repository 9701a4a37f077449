#!/usr/bin/env bash
# Runs a command against a fresh release server: builds it, starts it on a free
# loopback port with a throwaway data dir, waits for SERVING, runs the command
# with ADDR (host:port) and SERVER_PID exported, then stops the server.
# Usage: benchmarks/with_server.sh COMMAND [ARGS...]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p reward-critic-server --bin reward-critic-server
data=$(mktemp -d)
out=$(mktemp)
target/release/reward-critic-server --listen 127.0.0.1:0 --data-dir "$data" >"$out" 2>/dev/null &
pid=$!
trap 'kill $pid 2>/dev/null; wait $pid 2>/dev/null; rm -rf "$data" "$out"' EXIT
for _ in $(seq 100); do grep -q listening "$out" && break; sleep 0.1; done
ADDR=$(sed -n 's/^listening on //p' "$out")
until target/release/reward-critic-server --health-check --listen "$ADDR" >/dev/null; do sleep 0.1; done
export ADDR SERVER_PID=$pid
"$@"

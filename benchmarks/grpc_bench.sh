#!/usr/bin/env bash
# gRPC latency/throughput of correct (issue 3). Starts a release server on a
# free port with a throwaway data dir, runs the Rust client benchmark, stops it.
# Usage: benchmarks/grpc_bench.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p reward-critic-server --bin reward-critic-server
cargo build --release -q -p reward-critic-client --example grpc_bench
data=$(mktemp -d)
out=$(mktemp)
target/release/reward-critic-server --listen 127.0.0.1:0 --data-dir "$data" >"$out" 2>/dev/null &
pid=$!
trap 'kill $pid 2>/dev/null; wait $pid 2>/dev/null; rm -rf "$data" "$out"' EXIT
for _ in $(seq 100); do grep -q listening "$out" && break; sleep 0.1; done
addr=$(sed -n 's/^listening on //p' "$out")
until target/release/reward-critic-server --health-check --listen "$addr" >/dev/null; do sleep 0.1; done
target/release/examples/grpc_bench "http://$addr"
rss() { awk '/VmRSS/ {printf "%.0f MiB", $2 / 1024}' "/proc/$pid/status"; }
echo "server RSS before idle sessions: $(rss)"
target/release/examples/grpc_bench "http://$addr" --idle-sessions=100
echo "server RSS with 100 idle GDRC sessions: $(rss)"

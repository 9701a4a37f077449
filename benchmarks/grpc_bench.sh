#!/usr/bin/env bash
# gRPC latency/throughput of correct and the memory of 100 idle sessions (issue 3),
# from the Rust client, against a fresh release server.
# Usage: benchmarks/grpc_bench.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -q -p reward-critic-client --example grpc_bench
benchmarks/with_server.sh bash -c '
rss() { awk "/VmRSS/ {printf \"%.0f MiB\", \$2 / 1024}" "/proc/$SERVER_PID/status"; }
target/release/examples/grpc_bench "http://$ADDR"
for n in 1 8 32; do target/release/examples/grpc_bench "http://$ADDR" --clients=$n; done
echo "server RSS before idle sessions: $(rss)"
target/release/examples/grpc_bench "http://$ADDR" --idle-sessions=100
echo "server RSS with 100 idle GDRC sessions: $(rss)"'

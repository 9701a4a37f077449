#!/usr/bin/env bash
# Latency of correct from the Python client (issue 4), against a fresh release server.
# Usage: benchmarks/python_latency.sh (after ./scripts/test made .venv)
set -euo pipefail
cd "$(dirname "$0")/.."
benchmarks/with_server.sh bash -c '.venv/bin/python benchmarks/python_latency.py "$ADDR"'

#!/usr/bin/env bash
# Runs, or resumes, the recorded experiment grids of benchmarks/experiments/README.md on a
# 2-core machine: two lanes in parallel against one fresh server (CartPole DQN in one;
# Hopper PPO and Pendulum DDPG, seed by seed, in the other), then drc_w and the 150k
# Pendulum runs two at a time, then writes the report.
# Finished runs are kept in benchmarks/results/experiments/*.jsonl and skipped when this
# runs again, so it can be stopped at any time and restarted in a later session.
# Usage: benchmarks/experiments/run.sh        (from the repo root, after ./scripts/test made .venv)
set -euo pipefail
cd "$(dirname "$0")/../.."
results=benchmarks/results/experiments
lanes='
py=.venv/bin/python; r=benchmarks/results/experiments
run() { $py -m reward_critic_experiments run "$1" --seeds "$2" --server "$ADDR" --out "$r/$1.jsonl" --no-progress; }
(for s in 0 1 2 3 4; do run cartpole-dqn-flip $s; done) &
(for s in 0 1; do run hopper-ppo-gcm $s; run pendulum-ddpg-gcm $s; done) &
wait
# drc_w (ours) beside the Pendulum grid: both seeds at omega 0.9, seed 0 at 0.7, as recorded.
$py -m reward_critic_experiments run pendulum-ddpg-gcm --methods drc_w --seeds 0 --server "$ADDR" --out "$r/pendulum-ddpg-gcm.jsonl" --no-progress &
$py -m reward_critic_experiments run pendulum-ddpg-gcm --methods drc_w --seeds 1 --omegas 0.9 --server "$ADDR" --out "$r/pendulum-ddpg-gcm.jsonl" --no-progress &
wait
# The 150k-step budget of the paper at omega 0.9, seed 0 (~80 min a run, two in parallel).
$py -m reward_critic_experiments run pendulum-ddpg-gcm-150k --seeds 0 --methods none --server "$ADDR" --out "$r/pendulum-ddpg-gcm-150k.jsonl" --no-progress &
$py -m reward_critic_experiments run pendulum-ddpg-gcm-150k --seeds 0 --methods drc --server "$ADDR" --out "$r/pendulum-ddpg-gcm-150k.jsonl" --no-progress &
wait
# GDRC told the true range on Hopper (seed 0), one omega a lane.
for w in 0.3 0.7; do
  $py -m reward_critic_experiments run hopper-ppo-gcm-gdrc-known-range --seeds 0 --omegas $w --server "$ADDR" --out "$r/hopper-ppo-gcm-gdrc-known-range.jsonl" --no-progress &
done
wait
'
benchmarks/with_server.sh bash -c "$lanes"
.venv/bin/python -m reward_critic_experiments report "$results"/{cartpole-dqn-flip,pendulum-ddpg-gcm,pendulum-ddpg-gcm-150k,hopper-ppo-gcm,hopper-ppo-gcm-gdrc-known-range}.jsonl --out benchmarks/experiments

"""Latency of correct from the Python client (docs/architecture.md budgets), against a running server.

    benchmarks/python_latency.sh     # starts a server, runs this, stops it
"""

import statistics
import sys
import time

import numpy as np
import reward_critic as rc


def timed(fn, n):
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return sorted(out)


def main(address):
    with rc.Client(address) as c:
        s = c.create_session(obs_dim=19, act_dim=3, method="gdrc")
        rng = np.random.default_rng(0)
        obs, act, rew = rng.uniform(-1, 1, (4000, 19)), rng.uniform(-1, 1, (4000, 3)), rng.uniform(0, 6, 4000)
        t = time.perf_counter()
        s.correct(obs, act, rew)
        print(f"one GDRC training round from Python: {time.perf_counter() - t:.2f} s")
        big = timed(lambda: s.correct(obs, act, rew, train=False), 50)
        print(f"inference correct, 4000 samples: p50 {statistics.median(big):.2f} ms, p99 {big[int(0.99 * (len(big) - 1))]:.2f} ms (50 calls)")
        o1, a1, r1 = obs[:1], act[:1], rew[:1]
        timed(lambda: s.correct(o1, a1, r1, train=False), 300)
        one = timed(lambda: s.correct(o1, a1, r1, train=False), 3000)
        print(f"one-sample unary round trip: p50 {statistics.median(one):.3f} ms, p99 {one[int(0.99 * (len(one) - 1))]:.3f} ms (3000 calls)")
        with s.stream() as st:
            timed(lambda: st.correct(o1, a1, r1, train=False), 300)
            streamed = timed(lambda: st.correct(o1, a1, r1, train=False), 3000)
        print(f"one-sample stream round trip: p50 {statistics.median(streamed):.3f} ms, p99 {streamed[int(0.99 * (len(streamed) - 1))]:.3f} ms (3000 calls)")
        s.delete()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051")

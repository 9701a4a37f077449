"""Mode against posterior decoding on a task whose critic strength is a dial.

    python benchmarks/posterior_toy.py --server 127.0.0.1:50051 --sigmas 0 0.5 1 2

Rewards sit on 10 bins of width 0.6; the true bin is a step function of obs[:, 0]; 30% of
rewards are redrawn uniformly over the bins (symmetric noise). The critic sees the
observation plus Gaussian noise of standard deviation ``sigma``: 0 lets it read the true
bin, 2 leaves it next to nothing. DRC is told the discretization; 5 rounds of 2000 fresh
samples; the recovered share (within 5% of a bin of the truth) is the last round's, the
same data for both decoders. Prints one markdown table. A benchmark, not a test.
"""

from __future__ import annotations

import argparse

import numpy as np
import reward_critic as rc

BINS, WIDTH, OMEGA, ROWS, ROUNDS = 10, 0.6, 0.3, 2000, 5


def draw(rng: np.random.Generator, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    obs = rng.normal(size=(ROWS, 4)).astype(np.float32)
    true = (np.floor((obs[:, 0] + 3) / 6 * BINS).clip(0, BINS - 1) + 0.5) * WIDTH
    noisy = np.where(rng.random(ROWS) < OMEGA, (rng.integers(0, BINS, ROWS) + 0.5) * WIDTH, true).astype(np.float32)
    seen = (obs + sigma * rng.normal(size=obs.shape)).astype(np.float32)
    return seen, np.zeros((ROWS, 1), np.float32), noisy, true


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--server", default="127.0.0.1:50051")
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.5, 1.0, 2.0])
    args = ap.parse_args()
    print("| feature noise sigma | observed | mode | posterior | agreement / base rate | noise estimate |")
    print("| --- | --- | --- | --- | --- | --- |")
    with rc.Client(args.server) as client:
        for sigma in args.sigmas:
            row = {}
            for decoder in ("mode", "posterior"):
                rng = np.random.default_rng(0)
                s = client.create_session(4, 1, method="drc", n_bins=BINS, reward_range=(0, BINS * WIDTH), decoder=decoder, hidden=(64, 64), seed=3)
                for _ in range(ROUNDS):
                    obs, act, noisy, true = draw(rng, sigma)
                    out = s.correct(obs, act, noisy, train=True)
                row[decoder] = float(np.mean(np.abs(out - true) < 0.05 * WIDTH))
                observed = float(np.mean(np.abs(noisy - true) < 0.05 * WIDTH))
                check = s.stats().self_check
                s.delete()
            assert check is not None
            print(f"| {sigma:g} | {observed:.3f} | {row['mode']:.3f} | {row['posterior']:.3f} | "
                  f"{check.agreement:.3f} / {check.base_rate:.3f} | {check.noise:.2f} |")


if __name__ == "__main__":
    main()

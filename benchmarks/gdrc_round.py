"""One GDRC round, Rust (this project) against PyTorch doing the same math, in one run.

Workload (docs/architecture.md): 4000 samples, 22 features, 9 critics n_o = 2, 4, ..., 18,
MLP 22 -> 256 -> 256 -> n_o with tanh, plain cross-entropy, Adam lr 1e-3, 40 full-batch
steps per critic, then each critic's cross-entropy on the round (what GDRC's selection
needs). PyTorch runs the paper's loop: the 9 critics in turn.

The two are interleaved (torch round, rust round, ...) so machine noise hits both alike;
medians are reported. Run from the repo root:

    python benchmarks/gdrc_round.py --rounds 5

Needs torch and numpy (benchmarks/requirements.txt); builds the Rust example itself.
"""

import argparse
import json
import platform
import statistics
import subprocess
import time

import numpy as np
import torch


def torch_round(x, rewards, candidates, steps=40, hidden=256):
    lo, hi = np.percentile(rewards.numpy(), [1, 99])
    xt = x
    for n in candidates:
        width = (hi - lo) / n
        y = torch.clamp(torch.floor((rewards - lo) / width), 0, n - 1).long()
        net = torch.nn.Sequential(
            torch.nn.Linear(xt.shape[1], hidden), torch.nn.Tanh(),
            torch.nn.Linear(hidden, hidden), torch.nn.Tanh(),
            torch.nn.Linear(hidden, n),
        )
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)
        for _ in range(steps):
            opt.zero_grad()
            loss = torch.nn.functional.cross_entropy(net(xt), y)
            loss.backward()
            opt.step()
        with torch.no_grad():
            torch.nn.functional.cross_entropy(net(xt), y)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()

    subprocess.run(["cargo", "build", "--release", "--example", "gdrc_round", "-q"], check=True)
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(4000, 22, generator=gen) * 2 - 1
    rewards = torch.rand(4000, generator=gen) * 6
    candidates = list(range(2, 19, 2))

    torch_times, rust_times = [], []
    torch_round(x, rewards, candidates, steps=2)  # warm-up
    for _ in range(args.rounds):
        t = time.perf_counter()
        torch_round(x, rewards, candidates)
        torch_times.append(time.perf_counter() - t)
        # One Rust process per round; its second round is timed (the first warms up).
        out = subprocess.run(["target/release/examples/gdrc_round", "2"], check=True, capture_output=True, text=True).stdout
        rust_times.append(json.loads(out.strip().splitlines()[-1])["seconds"])

    tm, rm = statistics.median(torch_times), statistics.median(rust_times)
    print(f"machine: {platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}")
    print(f"torch rounds (s): {' '.join(f'{t:.2f}' for t in torch_times)}")
    print(f"rust  rounds (s): {' '.join(f'{t:.2f}' for t in rust_times)}")
    print(f"median torch {tm:.2f} s, rust {rm:.2f} s, ratio rust/torch {rm / tm:.2f}")


if __name__ == "__main__":
    main()

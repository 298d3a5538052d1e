"""What learned holds (TrainConfig.hold_max) add to a training update: plain and hold updates of the
default profile's hybrid-td3 alternating in one process, on the same replay, medians of the repeats.

    PYTHONPATH=. python scripts/hold_cost.py [--hold-max 6] [--repeats 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np
import torch

from cranecli.learn.agents import make_agent
from cranecli.learn.config import profile_config
from cranecli.throughput import _replay_for


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hold-max", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = profile_config("default")
    agents = {"plain": make_agent(cfg), "hold": make_agent(replace(cfg, hold_max=args.hold_max))}
    rb = _replay_for(cfg, agents["plain"], np.random.default_rng(0))
    times: dict[str, list[float]] = {name: [] for name in agents}
    for _ in range(args.repeats):
        for name, agent in agents.items():
            rb.hold_max = agent.cfg.hold_max
            batches = [rb.sample(cfg.batch_size) for _ in range(10)]
            agent.update(batches[0])  # warm-up
            t = time.perf_counter()
            for b in batches:
                agent.update(b)
            times[name].append((time.perf_counter() - t) / len(batches) * 1e3)
    plain, hold = (statistics.median(times[n]) for n in ("plain", "hold"))
    print(f"update_ms plain {plain:.1f}  hold_max={args.hold_max} {hold:.1f}  ratio {hold / plain:.2f} "
          f"(threads {args.threads}, medians of {args.repeats})")


if __name__ == "__main__":
    main()

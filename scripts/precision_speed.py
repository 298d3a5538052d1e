"""Training-update time at each `update_precision`, alternating in one process, medians.

    python scripts/precision_speed.py [--threads 1] [--repeats 5] [--updates 10]

Each repeat times `--updates` updates of the default profile's agent (batch 128) at float32, then
the same number at bfloat16 (autocast, `cranecli.learn.parts.update_precision`), on the same replay
batches, so the machine's load falls on both alike: quote the ratio. `crane bench` reports both
precisions too, at the profile's two threads.
"""

from __future__ import annotations

import argparse
import itertools
import json

import numpy as np
import torch

from cranecli.learn.agents import make_agent
from cranecli.learn.config import profile_config
from cranecli.throughput import synthetic_replay, precision_update_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--updates", type=int, default=10)
    ap.add_argument("--algos", default="hybrid-td3,td3")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = {"threads": args.threads, "repeats": args.repeats}
    for algo in args.algos.split(","):
        cfg = profile_config("default", algo=algo)
        agent = make_agent(cfg, "cpu")
        rb = synthetic_replay(cfg, agent, np.random.default_rng(0))
        batches = [rb.sample(cfg.batch_size) for _ in range(args.updates)]
        ms = precision_update_ms(agent, cfg, itertools.cycle(batches).__next__, args.repeats, args.updates)
        f32, bf16 = ms["float32"], ms["bfloat16"]
        out[algo] = {"float32_ms": round(f32, 1), "bfloat16_ms": round(bf16, 1), "ratio": round(f32 / bf16, 2)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()

"""Update and decision time of two copies of the package in one process, alternating, medians.

    git -C /path/to/repo archive <old-commit> cranecli | tar -x -C /tmp/old
    python scripts/update_speed.py --old /tmp/old/cranecli [--profile]

Each repeat times `--updates` updates of the default profile (batch 128, 2 threads) of every agent
built by the old and by the current code, in turn, on the same replay batches; decisions are timed at
batch 1 on one thread as `crane bench` does. The machine's noise hits both sides alike.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ALGOS = ("hybrid-td3", "td3", "dueling-dqn")


def load_package(directory: Path, alias: str):
    """Import the package in `directory` under `alias` (its relative imports follow the alias)."""
    spec = importlib.util.spec_from_file_location(alias, directory / "__init__.py",
                                                  submodule_search_locations=[str(directory)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[alias] = mod
    spec.loader.exec_module(mod)
    return mod


def bench_module(pkg: str):
    """The module holding the benchmark replay: crane's throughput.py, learn/bench.py before it."""
    try:
        return importlib.import_module(pkg + ".throughput")
    except ImportError:
        return importlib.import_module(pkg + ".learn.bench")


def setup(pkg: str, algo: str):
    bench = bench_module(pkg)
    agents = importlib.import_module(pkg + ".learn.agents")
    config = importlib.import_module(pkg + ".learn.config")
    cfg = config.profile_config("default", algo=algo)
    torch.manual_seed(0)
    agent = agents.make_agent(cfg, "cpu")
    rng = np.random.default_rng(0)
    # the builder's name since 2026-12-24; older trees call it _replay_for
    make_replay = getattr(bench, "synthetic_replay", None) or bench._replay_for
    replay = make_replay(cfg, agent, rng)
    H, n = cfg.net.history, cfg.env.lidar.rows * cfg.env.lidar.columns
    # Decisions slide over these scans one new scan at a time, as in an episode (and `crane bench`).
    win = (rng.random((200 + H, n)).astype(np.float32), rng.random((H, 6)).astype(np.float32),
           np.tile([1.0, 20.0, 5.0], (H, 1)).astype(np.float32), np.array([2.0, 30.0, 3.0], np.float32))
    return cfg, agent, replay, win


THREADS = 2


def time_updates(agent, batches) -> tuple[float, float]:
    """Wall and process CPU ms per update (CPU time tells a busy machine from a slow update)."""
    torch.set_num_threads(THREADS)
    t, c = time.perf_counter(), time.process_time()
    for b in batches:
        agent.update(b)
    return (time.perf_counter() - t) / len(batches) * 1e3, (time.process_time() - c) / len(batches) * 1e3


def time_decisions(agent, win, n: int = 200) -> tuple[float, float]:
    """Wall and process CPU ms per decision (batch 1, one thread)."""
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    scans, rest, H = win[0], win[1:], win[1].shape[0]
    t, c = time.perf_counter(), time.process_time()
    for i in range(n):
        agent.act(scans[i:i + H], *rest, explore=False, rng=rng)
    return (time.perf_counter() - t) / n * 1e3, (time.process_time() - c) / n * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--old", type=Path, required=True, help="directory of the old cranecli package")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--updates", type=int, default=10)
    ap.add_argument("--algos", default=",".join(ALGOS))
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the update")
    ap.add_argument("--profile", action="store_true", help="also print the new hybrid update's profile")
    args = ap.parse_args()
    global THREADS
    THREADS = args.threads
    load_package(args.old.resolve(), "cranecli_old")
    from cranecli.throughput import dense_gflops

    res: dict = {"dense_gflops": dense_gflops(args.threads), "threads": args.threads}
    for algo in args.algos.split(","):
        sides = {name: setup(name, algo) for name in ("cranecli_old", "cranecli")}
        rb = sides["cranecli"][2]
        for name, (cfg, agent, _, win) in sides.items():  # warm-up
            time_updates(agent, [rb.sample(cfg.batch_size) for _ in range(3)])
            time_decisions(agent, win, 20)
        times: dict = {name: {k: [] for k in ("update_ms", "update_cpu_ms", "decision_ms", "decision_cpu_ms")}
                       for name in sides}
        for _ in range(args.repeats):
            batches = [rb.sample(128) for _ in range(args.updates)]
            for name, (cfg, agent, _, win) in sides.items():
                wall, cpu = time_updates(agent, batches)
                times[name]["update_ms"].append(wall)
                times[name]["update_cpu_ms"].append(cpu)
                wall, cpu = time_decisions(agent, win)
                times[name]["decision_ms"].append(wall)
                times[name]["decision_cpu_ms"].append(cpu)
        res["dense_gflops_after_" + algo] = dense_gflops(args.threads)
        res[algo] = {("before" if n == "cranecli_old" else "after"): {k: statistics.median(v) for k, v in t.items()}
                     for n, t in times.items()}
        print(algo, json.dumps(res[algo]), flush=True)
    print(json.dumps(res, indent=1))
    if args.profile:
        from torch.profiler import profile

        cfg, agent, rb, _ = setup("cranecli", "hybrid-td3")
        batches = [rb.sample(cfg.batch_size) for _ in range(13)]
        time_updates(agent, batches[:3])
        with profile() as prof:
            time_updates(agent, batches[3:])
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20))


if __name__ == "__main__":
    main()

"""Replay a policy's collisions and say what it hit, what it saw and what its critic thought.

    python scripts/collision_probe.py RUN [--suite data/suite] [--sets seed-1 seed-2 ...] [--out F.csv]

For each collision trial in RUN/suite/<set>/test/trials.parquet, the trial is run again exactly (the
protocol's reset options: the same lift, truck phases and env seed; a deterministic policy takes the
same decisions, which the replay checks), and at the collision it records: the obstacle the load
touched (static building or moving truck), the step, the operation and speeds of the fatal decision,
the clearance the load had before it, the nearest lidar return the policy saw, and the critic's
scores of the six candidate actions (each operation at the actor's speed, and reversed) of the fatal
decision (hybrid-td3 policies; the greedy choice's values, agent.candidates: Q1, or min(Q1, Q2) for
a policy file with Q2). Prints a summary; writes one row per collision with --out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from cranecli.evaluation.protocol import Trial, trial_randomness
from cranecli.learn.policy import PolicyFileError, load_policy
from cranecli.world.env import TowerCraneEnv
from cranecli.world.episode import play
from cranecli.world.storage import load_set


def probe_set(planner, set_dir: Path, trials: pd.DataFrame, seed: int) -> list[dict]:
    ws = load_set(set_dir)
    n_obstacles = {w.world_id: w.n_obstacles for w in ws.worlds}
    env = TowerCraneEnv(tasks=set_dir, action_mode=planner.action_mode, config=planner.agent.cfg.env)
    max_range = planner.agent.cfg.env.lidar.max_range
    n_rays = planner.agent.cfg.env.lidar.rows * planner.agent.cfg.env.lidar.columns
    rows = []
    try:
        for r in trials[trials.outcome == "collision"].itertuples():
            env_seed, phases = trial_randomness(seed, r.world_id, r.task_id, r.repeat, n_obstacles[r.world_id])
            if env_seed != r.env_seed:
                raise SystemExit(f"{set_dir}: trial {r.trial} was not made with protocol seed {seed} (--seed)")
            steps = []

            def watch(obs, info, action, reward):
                steps.append((obs, info, action))

            played = play(env, planner, env_seed, Trial(r.trial, r.world_id, r.task_id, r.repeat, env_seed,
                                                         phases).reset_options(), watch)
            (before, info_before, _), (_, _, action) = steps[-2], steps[-1]
            c, load = env.scene.client, env.scene.load_id
            dist = [min([p[8] for p in c.getClosestPoints(load, b, 20.0)] or [np.inf]) for b in env.scene.obstacle_ids]
            hit = int(np.argmin(dist))
            row = {"set": set_dir.parent.name, "world_id": r.world_id, "task_id": r.task_id, "repeat": r.repeat,
                   "replayed": played.outcome, "step": len(steps) - 1, "truck": bool(env.world.dynamic[hit]),
                   "clearance_before": float(info_before["clearance"]),
                   "nearest_return_m": float(np.min(before["observation"][:n_rays]) * max_range)}
            if isinstance(action, tuple):
                row["operation"] = int(action[0])
                row["speeds"] = " ".join(f"{v:+.2f}" for v in np.asarray(action[1]))
            if hasattr(planner.agent, "candidates") and planner.action_mode == "hybrid":
                _, scores, _ = planner.agent.candidates(*planner.history.window())
                row["q_chosen"] = float(scores[row["operation"]])
                row["q_best_other"] = float(np.max(np.delete(scores, row["operation"])))
                row["q_spread"] = float(np.max(scores) - np.min(scores))
            rows.append(row)
    finally:
        env.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="run folder with a policy and a suite evaluation (crane eval --suite)")
    ap.add_argument("--suite", type=Path, default=Path("data/suite"), help="the suite the run was evaluated on")
    ap.add_argument("--sets", nargs="*", help="suite sets to replay (default: all the run's)")
    ap.add_argument("--seed", type=int, default=0, help="the protocol seed of the evaluation (crane eval --seed)")
    ap.add_argument("--out", type=Path, help="write one row per collision to this CSV")
    args = ap.parse_args(argv)
    try:
        planner = load_policy(args.run)
    except PolicyFileError as e:
        print(f"collision_probe: {e}", file=sys.stderr)
        return 2
    sets = args.sets or sorted(p.parent.name for p in (args.run / "suite").glob("*/test/trials.parquet"))
    if not sets:
        print(f"collision_probe: {args.run} has no suite evaluation (crane eval --policy RUN --suite ...)",
              file=sys.stderr)
        return 2
    rows = []
    for name in sets:
        trials_path = args.run / "suite" / name / "test" / "trials.parquet"
        if not trials_path.exists():
            print(f"collision_probe: {trials_path} is missing", file=sys.stderr)
            return 2
        rows += probe_set(planner, args.suite / name / "test", pd.read_parquet(trials_path), args.seed)
    df = pd.DataFrame(rows)
    if df.empty:
        print("no collisions")
        return 0
    same = float((df.replayed == "collision").mean())
    print(f"{len(df)} collisions in {len(sets)} sets; replayed as collisions: {same:.0%}")
    df = df[df.replayed == "collision"]
    print(f"hit a truck: {df.truck.mean():.0%}; step median {df.step.median():.0f} (p10 {df.step.quantile(.1):.0f}, "
          f"p90 {df.step.quantile(.9):.0f}); clearance before the fatal step median {df.clearance_before.median():.2f} m; "
          f"nearest lidar return median {df.nearest_return_m.median():.2f} m")
    if "operation" in df:
        ops = df.operation.value_counts(normalize=True).reindex([0, 1, 2], fill_value=0)
        full = df.speeds.map(lambda s: np.abs(np.array(s.split(), float)).min() >= 0.99).mean()
        print(f"fatal operation slew / trolley / hoist: {ops[0]:.0%} / {ops[1]:.0%} / {ops[2]:.0%}; "
              f"all three speeds at the bound: {full:.0%}")
    if "q_chosen" in df:
        print(f"critic at the fatal decision: value of the chosen action median {df.q_chosen.median():.2f} "
              f"(p10 {df.q_chosen.quantile(.1):.2f}, p90 {df.q_chosen.quantile(.9):.2f}); spread over the six "
              f"candidates median {df.q_spread.median():.2f}; chosen above -5 (collision not foreseen): "
              f"{(df.q_chosen > -5).mean():.0%}")
    if args.out:
        df.to_csv(args.out, index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())

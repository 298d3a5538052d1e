"""Where a planner's operation switches happen along its solved paths: near the goal or on the way.

    python scripts/switch_profile.py EVAL [EVAL ...] [--near 3.0]

Each EVAL is an evaluation folder with paths.parquet, trials.parquet and summary.json (runs/NAME/eval, or a suite
set's runs/NAME/suite/<set>/test). For every solved trial the path's commanded moving set per step
(the chosen operation of a hybrid or discrete planner; for a continuous one the drives whose recorded
speed exceeds the env's moving threshold) gives its switches (a change of that set from one step to
the next, as the env counts them; the row says for how many trials this equals the count
trials.parquet records: a continuous command clipped at a joint limit is recorded as its clipped
speed) and where each happened: within
--near metres (Cartesian) of the path's last point, which a solved path ends within the goal
tolerance of, or farther; and how many of them are one-step visits (a moving set held for one step
only, between two switches), and how many are returns: a switch back to the moving set held before
the one it leaves (A B A), which a path that finished each operation before the next would not make.
Prints one row per folder and one for all folders together.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from cranecli.world.actions import DISCRETE_ACTIONS
from cranecli.world.config import EnvConfig
from cranecli.world.kinematics import joints_to_cartesian

JOINTS = ["theta", "r", "h"]
SPEEDS = ["speed_slew", "speed_trolley", "speed_hoist"]


def moving_sets(path: pd.DataFrame, mode: str, threshold: float) -> np.ndarray:
    """(steps, 3) bool: the drives each step commanded (the path's rows after the start row), as
    world/actions.command reads the action of each mode."""
    steps = path.iloc[1:]
    ops = steps["operation"].to_numpy()
    if mode == "hybrid":
        return np.eye(3, dtype=bool)[ops]
    if mode == "discrete":
        return np.asarray(DISCRETE_ACTIONS)[ops] != 0
    return np.abs(steps[SPEEDS].to_numpy()) > threshold


def trial_switches(path: pd.DataFrame, mode: str, threshold: float, near: float) -> dict[str, int]:
    """Switches of one path (its rows in step order, the start first) and where they fall."""
    moving = moving_sets(path, mode, threshold)
    # As the env flags them: a change of the commanded set after a step that moved something.
    changed = np.any(moving[1:] != moving[:-1], axis=1) & moving[:-1].any(axis=1)
    at = np.nonzero(changed)[0] + 1  # index of the step that starts the new set
    joints = path[JOINTS].to_numpy()
    xyz = joints_to_cartesian(joints)
    to_end = np.linalg.norm(xyz[at] - xyz[-1], axis=1)  # from the position the new set starts at
    one_step = np.isin(at + 1, at)  # the set entered at `at` changes again right after
    held = moving[np.r_[0, at]]  # the set of each stretch between switches, in order
    returns = int(np.all(held[2:] == held[:-2], axis=1).sum())
    return {"switches": len(at), "near": int((to_end <= near).sum()), "one_step": int(one_step.sum()),
            "returns": returns}


def profile(folder: Path, near: float, threshold: float) -> pd.DataFrame:
    mode = json.loads((folder / "summary.json").read_text())["policy"]["action_mode"]
    trials = pd.read_parquet(folder / "trials.parquet")
    paths = pd.read_parquet(folder / "paths.parquet", columns=["trial", "step", "operation", *JOINTS, *SPEEDS])
    solved = trials.loc[trials["success"].astype(bool), ["trial", "switches"]].set_index("trial")
    rows = []
    for trial, g in paths[paths["trial"].isin(solved.index)].groupby("trial"):
        row = trial_switches(g.sort_values("step"), mode, threshold, near)
        row["agrees"] = row["switches"] == int(solved.loc[trial, "switches"])
        rows.append(row)
    return pd.DataFrame(rows)


def summary(name: str, df: pd.DataFrame, near: float) -> dict[str, object]:
    sw = df["switches"].sum()
    return {"eval": name, "solved trials": len(df), "switches per solved": round(df["switches"].mean(), 2),
            f"within {near:g} m of the end": round(df["near"].mean(), 2),
            "share near": f"{df['near'].sum() / sw:.0%}" if sw else "-",
            "one-step visits": round(df["one_step"].mean(), 2),
            "returns (A B A)": round(df["returns"].mean(), 2),
            "agrees with trials.parquet": f"{int(df['agrees'].sum())} / {len(df)}"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("evals", nargs="+", type=Path)
    ap.add_argument("--near", type=float, default=3.0, help="metres from the path's end (default 3)")
    a = ap.parse_args()
    threshold = EnvConfig().moving_threshold
    frames, rows = [], []
    for folder in a.evals:
        if not all((folder / f).is_file() for f in ("paths.parquet", "trials.parquet", "summary.json")):
            sys.exit(f"{folder}: needs paths.parquet, trials.parquet and summary.json (an evaluation folder)")
        df = profile(folder, a.near, threshold)
        frames.append(df)
        rows.append(summary(str(folder), df, a.near))
    if len(frames) > 1:
        rows.append(summary("all", pd.concat(frames), a.near))
    table = pd.DataFrame(rows)
    print("| " + " | ".join(table.columns) + " |")
    print("|" + "---|" * len(table.columns))
    for r in table.itertuples(index=False):
        print("| " + " | ".join(str(v) for v in r) + " |")


if __name__ == "__main__":
    main()

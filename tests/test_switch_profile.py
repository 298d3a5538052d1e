"""scripts/switch_profile.py: switches counted as the env counts them, and where they fall."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("switch_profile", ROOT / "scripts" / "switch_profile.py")
sp = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sp)


def _path(ops: list[int], joints: np.ndarray) -> pd.DataFrame:
    """A hybrid path: the start row (operation -1) and one row per step."""
    rows = pd.DataFrame(joints, columns=sp.JOINTS)
    rows["operation"] = [-1, *ops]
    for c in sp.SPEEDS:
        rows[c] = 0.0
    return rows


def test_hybrid_switches_and_where_they_fall():
    # slew, slew, trolley (switch 1, far; held one step), hoist (switch 2; one step), trolley (switch 3,
    # near the end; the path ends there, so not a visit between two switches)
    joints = np.array([[0.0, 20.0, 10.0], [0.05, 20, 10], [0.1, 20, 10], [0.1, 22, 10], [0.1, 22, 8],
                       [0.1, 23, 8]])
    out = sp.trial_switches(_path([0, 0, 1, 2, 1], joints), "hybrid", 0.05, near=3.0)
    assert out["switches"] == 3
    # from the end (0.1 rad, 23 m, 8 m): the trolley start at (0.1, 20, 10) is 3.6 m away, the hoist
    # start at (0.1, 22, 10) 2.2 m, the last trolley start at (0.1, 22, 8) 1 m.
    assert out["near"] == 2
    assert out["one_step"] == 2
    assert out["returns"] == 1  # trolley, hoist, trolley


def test_returns_count_each_switch_back_to_the_set_before():
    # S T S T H S: returns at the second S and the second T; H then S is not a return (T came before H)
    ops = [0, 1, 0, 1, 2, 0]
    out = sp.trial_switches(_path(ops, np.zeros((len(ops) + 1, 3))), "hybrid", 0.05, near=3.0)
    assert out["switches"] == 5 and out["returns"] == 2
    out = sp.trial_switches(_path([2, 0, 1, 2], np.zeros((5, 3))), "hybrid", 0.05, near=3.0)
    assert out["returns"] == 0  # H S T H: every operation once before the last


def test_continuous_sets_follow_the_moving_threshold():
    path = _path([-1, -1, -1], np.zeros((4, 3)))
    path[sp.SPEEDS] = [[0, 0, 0], [1.0, 0.04, 0], [1.0, 0.5, 0], [1.0, 0.5, 0]]
    out = sp.trial_switches(path, "continuous", 0.05, near=3.0)
    assert out["switches"] == 1  # {slew} -> {slew, trolley}; 0.04 is below the threshold


def test_reference_hybrid_switches_equal_the_recorded_ones():
    df = sp.profile(ROOT / "runs" / "reference" / "hybrid-td3-s1" / "eval", 3.0, 0.05)
    assert len(df) > 400 and df["agrees"].all()

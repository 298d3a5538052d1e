"""The committed reference policies still load and act as when they were evaluated: a prefix of the
600-trial protocol re-run now retraces the committed paths step by step over their first steps.

This is what keeps a change to the networks' inputs (e.g. NetConfig.goal_scales) or to the env from
silently breaking them: such a change alters the very first decisions. The comparison stops after
PREFIX_STEPS and allows float rounding (ATOL) because the closed loop is chaotic across CPUs: torch
picks its kernels by CPU (AVX2 / AVX512, MKL, oneDNN), so the same weights give actions that differ in
the 6th digit, and over a long lift that grows into another path. Measured on a machine other than the
one that made the committed trials: the continuous TD3 reference's trial 1 differed by 1.5e-6 rad at
step 12 and ended in a timeout after 150 steps instead of a collision at step 88, while its first 11
steps, and trials 0 and 2 whole, agreed. On one machine the whole tables are identical (README,
Reproducibility).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cranecli.cli import app

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "runs" / "reference"
LEARNED = sorted(p.parent.name for p in REFERENCE.glob("*/policy.safetensors"))
TRIALS = 4
PREFIX_STEPS = 8
ATOL = 1e-3  # metres / radians / speed units: rounding is ~1e-6, a changed input moves them by far more
CONTINUOUS = ["theta", "r", "h", "speed_slew", "speed_trolley", "speed_hoist", "clearance"]


@pytest.mark.parametrize("name", LEARNED)
def test_reference_policy_retraces_its_committed_paths(name, tmp_path):
    run = tmp_path / name  # a copy: eval writes RUN/eval/, the committed one stays untouched
    run.mkdir()
    for f in ("policy.safetensors", "policy.json", "config.json"):
        shutil.copy(REFERENCE / name / f, run / f)
    res = CliRunner().invoke(app, ["eval", "--policy", str(run), "--trials", str(TRIALS),
                                   "--worlds", str(ROOT / "data" / "worlds" / "test")])
    assert res.exit_code == 0, res.output
    now_trials = pd.read_parquet(run / "eval" / "trials.parquet")
    committed_trials = pd.read_parquet(REFERENCE / name / "eval" / "trials.parquet")
    assert list(now_trials.columns) == list(committed_trials.columns)
    keys = ["trial", "world_id", "task_id", "repeat", "env_seed"]
    pd.testing.assert_frame_equal(now_trials[keys], committed_trials[keys].head(TRIALS))

    def prefix(path: Path) -> pd.DataFrame:
        p = pd.read_parquet(path)
        return p[(p.trial < TRIALS) & (p.step <= PREFIX_STEPS)].reset_index(drop=True)

    now, committed = prefix(run / "eval" / "paths.parquet"), prefix(REFERENCE / name / "eval" / "paths.parquet")
    assert len(now) == len(committed) and len(now) > TRIALS  # every trial moved at least once
    assert (now[["trial", "step", "operation"]].values == committed[["trial", "step", "operation"]].values).all()
    diff = np.abs(now[CONTINUOUS].to_numpy() - committed[CONTINUOUS].to_numpy())
    assert diff.max() <= ATOL, f"largest difference {diff.max():.2e} in {CONTINUOUS[int(diff.max(0).argmax())]}"


def test_every_learned_reference_is_covered():
    """Three seeds of each compared method (scripts/reference.sh), and policies of those only."""
    expected = {f"{m}-s{s}" for m in ("hybrid-td3", "td3", "dueling-dqn") for s in (0, 1, 2)}
    assert expected == set(LEARNED)

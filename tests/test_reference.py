"""The committed reference policies still load and act as when they were evaluated: a prefix of the
600-trial protocol re-run now reproduces the committed trials (timing columns aside). This is what
keeps a change to the networks' inputs (e.g. NetConfig.goal_scales) from silently breaking them."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.evaluation.runner import TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "runs" / "reference"
LEARNED = sorted(p.parent.name for p in REFERENCE.glob("*/policy.safetensors"))


@pytest.mark.parametrize("name", LEARNED)
def test_reference_policy_reproduces_its_committed_trials(name, tmp_path):
    run = tmp_path / name  # a copy: eval writes RUN/eval/, the committed one stays untouched
    run.mkdir()
    for f in ("policy.safetensors", "policy.json", "config.json"):
        shutil.copy(REFERENCE / name / f, run / f)
    res = CliRunner().invoke(app, ["eval", "--policy", str(run), "--trials", "3",
                                   "--worlds", str(ROOT / "data" / "worlds" / "test")])
    assert res.exit_code == 0, res.output
    now = pd.read_parquet(run / "eval" / "trials.parquet")
    committed = pd.read_parquet(REFERENCE / name / "eval" / "trials.parquet").head(len(now))
    keep = [c for c in now.columns if c not in TIMING_COLUMNS]
    assert len(now) == 3
    pd.testing.assert_frame_equal(now[keep].reset_index(drop=True), committed[keep].reset_index(drop=True))


def test_every_learned_reference_is_covered():
    assert {"hybrid-td3", "hybrid-td3-priority", "td3", "dueling-dqn"} <= set(LEARNED)

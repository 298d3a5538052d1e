"""scripts/val_vs_suite.py: one row per run folder with a training curve and the full suite."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("val_vs_suite", ROOT / "scripts" / "val_vs_suite.py")
vs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(vs)

RUN = ROOT / "runs" / "reference" / "hybrid-td3-s0"


def test_a_reference_run_reads_as_its_curve_and_its_suite():
    row = vs.run_row(RUN)
    val = pd.read_parquet(RUN / "evals.parquet")["eval_success"]
    assert row["val_last"] == pytest.approx(val.iloc[-1]) and row["val_last5"] == pytest.approx(val.iloc[-5:].mean())
    # 600 suite lifts, one trial each: the success count over them (crane compare's 71.3%)
    assert round(row["suite"] * 600) == 428


def test_folders_without_a_curve_or_a_full_suite_are_skipped(tmp_path):
    assert vs.run_row(tmp_path) is None
    assert vs.run_row(ROOT / "runs" / "explore" / "ensemble3-col20-min") is None  # a suite, no training


def test_too_few_runs_is_one_sentence_and_a_non_zero_exit(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "val_vs_suite.py"), str(RUN), str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode != 0 and "Traceback" not in out.stderr and "fewer than 3" in out.stderr

"""How well a run's validation curve foretells its generalisation-suite success: one row per run
folder that holds both evals.parquet (training) and a complete suite/ (`crane eval --suite`), then
the correlation over runs and the residual spread of a straight-line fit.

    python scripts/val_vs_suite.py runs/reference/* runs/explore/*

Folders without both are skipped. A run's validation is 60 lifts, one trial each, per epoch; its suite
is 600 lifts. The runs differ in configuration, so this measures the selector, not any lever.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import pearsonr, spearmanr

from cranecli.evaluation.report import load_run_eval

SUITE_SETS = 10


def run_row(run: Path) -> dict | None:
    evals = run / "evals.parquet"
    if not evals.is_file() or not (run / "suite").is_dir():
        return None
    suite = load_run_eval(run, "suite")  # read as crane compare reads it: one evaluation per world set
    if len(suite.sets) < SUITE_SETS:
        return None
    val = pd.read_parquet(evals)["eval_success"].to_numpy()
    return {"run": str(run), "val_last": float(val[-1]), "val_last5": float(val[-5:].mean()),
            "suite": float(suite.trials["success"].mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    rows = [r for r in map(run_row, ap.parse_args().runs) if r is not None]
    if len(rows) < 3:
        raise SystemExit("val_vs_suite: fewer than 3 run folders hold both evals.parquet and a full suite/")
    df = pd.DataFrame(rows)
    print("| run | val last | val mean of last 5 | suite |\n|---|---|---|---|")
    for r in df.itertuples():
        print(f"| {r.run} | {r.val_last:.3f} | {r.val_last5:.3f} | {r.suite:.3f} |")
    print(f"\n{len(df)} runs")
    for col in ("val_last", "val_last5"):
        slope, icept = np.polyfit(df[col], df["suite"], 1)
        resid = df["suite"] - (slope * df[col] + icept)
        print(f"{col}: Pearson {pearsonr(df[col], df['suite']).statistic:.3f}, Spearman "
              f"{spearmanr(df[col], df['suite']).statistic:.3f}, suite - val {np.mean(df['suite'] - df[col]):+.3f} "
              f"on average, fit suite = {slope:.2f} val + {icept:.2f}, residual sd {resid.std(ddof=2):.3f}")


if __name__ == "__main__":
    main()

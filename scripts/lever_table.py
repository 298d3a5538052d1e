"""The learner's lever table: per configuration (seeds pooled as `crane compare` pools them), the
validation curve, the suite and test success with their lift-level intervals, switches and drive
events per solved lift, and the training wall time.

    python scripts/lever_table.py runs/work/hybrid-td3-s0 runs/work/hybrid-td3-s1 ... > table.md

Each run folder needs evals.parquet (training), suite/ (`crane eval --suite data/suite`) and eval/
(`crane eval --trials 600`). Selection reads the validation columns; suite and test are the scores.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from cranecli.evaluation.report import load_run_eval, pool_rows
from cranecli.evaluation.stats import bootstrap_interval


def _val(run: Path) -> dict[str, float]:
    ev = pd.read_parquet(run / "evals.parquet")
    s = ev["eval_success"].to_numpy()
    return {"last": s[-1], "last5": s[-5:].mean(), "best": s.max(), "epochs": len(s),
            "wall_min": float(ev["wall_s"].iloc[-1]) / 60}


def _per_solved(members, key: str) -> float:
    """Mean over every solved trial of the pooled seeds."""
    trials = pd.concat([m.trials for m in members])
    return float(trials.loc[trials["success"].astype(bool), key].mean())


def _scores(runs: list[Path], eval_name: str) -> dict[str, dict]:
    evals = [load_run_eval(r, eval_name) for r in runs]
    out = {}
    for row in pool_rows(evals):
        lo, hi = bootstrap_interval(row.matrix)
        out[row.label] = {"runs": [Path(m.run_dir) for m in row.members], "rate": row.matrix.success_rate,
                          "lo": lo, "hi": hi, "seeds": [f"{v:.3f}" for v in row.matrix.seed_rates],
                          "switches": _per_solved(row.members, "switches"),
                          "drive": _per_solved(row.members, "drive_events")}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args()
    suite, test = _scores(args.runs, "suite"), _scores(args.runs, "eval")
    print("| configuration | seeds | val last / mean of last 5 / best | suite [95% over lifts] | per seed |"
          " test (600 trials) [95%] | per seed | switches / drive events per solved lift (suite) |"
          " training wall (min, per run) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, s in suite.items():
        t = next((v for v in test.values() if set(v["runs"]) == set(s["runs"])), None)
        vals = [_val(r) for r in s["runs"]]
        v = {k: np.mean([x[k] for x in vals]) for k in ("last", "last5", "best", "wall_min")}
        walls = ", ".join(f"{x['wall_min']:.0f}" for x in vals)
        test_cell = "-" if t is None else f"{t['rate']:.1%} [{t['lo']:.1%}, {t['hi']:.1%}]"
        test_seeds = "-" if t is None else " ".join(t["seeds"])
        print(f"| {label} | {len(vals)} | {v['last']:.2f} / {v['last5']:.2f} / {v['best']:.2f} |"
              f" {s['rate']:.1%} [{s['lo']:.1%}, {s['hi']:.1%}] | {' '.join(s['seeds'])} | {test_cell} |"
              f" {test_seeds} | {s['switches']:.2f} / {s['drive']:.2f} | {walls} |")


if __name__ == "__main__":
    main()

"""`crane compare`: Wilson intervals, exact McNemar, the fairness rule, refusals and the report files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.errors import CraneError
from cranecli.evaluation.grid_planner import GridPlanner
from cranecli.evaluation.report import (comparison_table, common_solved, load_run_eval,
                                        mcnemar_exact, wilson_interval, write_report)
from cranecli.evaluation.runner import EvalRequest, execute, prepare

from planners import GreedyPlanner

runner = CliRunner()


# --------------------------------------------------------------------------- statistics


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and round(hi, 3) == 0.278
    lo, hi = wilson_interval(10, 10)
    assert round(lo, 3) == 0.722 and hi == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(300, 600)
    assert lo < 0.5 < hi and abs((hi - lo) / 2 - 0.04) < 0.001


def test_mcnemar_exact_known_values():
    assert round(mcnemar_exact(1, 9), 4) == 0.0215
    assert mcnemar_exact(9, 1) == mcnemar_exact(1, 9)
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(5, 5) == 1.0
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)


# --------------------------------------------------------------------------- hand-made runs


def fake_run(root: Path, name: str, success: list[bool], path_length: list[float],
             digest: str = "abc", trials: int | None = None, method: str | None = None) -> Path:
    """A run folder with just what compare reads: eval/summary.json and eval/trials.parquet."""
    n = len(success)
    ev = root / name / "eval"
    ev.mkdir(parents=True)
    df = pd.DataFrame({
        "world_id": np.zeros(n, int), "task_id": np.arange(n) % 5, "repeat": np.arange(n) // 5,
        "outcome": ["reached" if s else "collision" for s in success], "success": success,
        "path_length": path_length, "switches": np.arange(n), "steps": np.full(n, 20),
        "energy": np.ones(n), "decision_ms_mean": np.full(n, 0.5),
    })
    df.to_parquet(ev / "trials.parquet")
    protocol = {"seed": 0, "trials": trials or n, "repeats": 10, "order": "repeat-major",
                "lidar_noise": 0.0, "max_steps": 150, "safety_distance": 0.5, "goal_tolerance": 1.0,
                "worlds": {"path": "nowhere", "digest": digest}}
    (ev / "summary.json").write_text(json.dumps({"protocol": protocol,
                                                 "policy": {"name": method or name}}))
    return root / name


def test_fairness_rule_uses_only_commonly_solved_trials(tmp_path):
    # A solves trials 0-3, B solves 1-4; the non-common ones carry absurd lengths.
    a = fake_run(tmp_path, "A", [True] * 4 + [False] * 6, [1000.0, 10, 20, 30] + [0.0] * 6)
    b = fake_run(tmp_path, "B", [False] + [True] * 4 + [False] * 5, [0.0, 12, 22, 32, 5000] + [0.0] * 5)
    runs = [load_run_eval(a), load_run_eval(b)]
    common = common_solved(runs)
    assert common["task_id"].tolist() == [1, 2, 3]
    table, n_common = comparison_table(runs)
    assert n_common == 3
    assert table["path_length"].tolist() == pytest.approx([20.0, 22.0])
    assert table["switches"].tolist() == pytest.approx([2.0, 2.0])
    assert table["success_rate"].tolist() == [0.4, 0.4]
    row_b = table.iloc[1]
    assert (row_b["mcnemar_b"], row_b["mcnemar_c"]) == (1, 1) and row_b["mcnemar_p"] == 1.0
    assert table.iloc[0]["trial_ci95_low"] == pytest.approx(wilson_interval(4, 10)[0])


def test_mcnemar_in_the_table_is_paired(tmp_path):
    base = [True] * 9 + [False]
    other = [False] * 9 + [True]  # b = 9 (only A), c = 1 (only B)
    runs = [load_run_eval(fake_run(tmp_path, "A", base, [1.0] * 10)),
            load_run_eval(fake_run(tmp_path, "B", other, [1.0] * 10))]
    table, n_common = comparison_table(runs)
    assert n_common == 0 and np.isnan(table.iloc[0]["path_length"])
    assert table.iloc[1]["mcnemar_p"] == pytest.approx(mcnemar_exact(9, 1))


def test_refuses_different_world_sets_and_protocols(tmp_path):
    a = fake_run(tmp_path, "A", [True] * 10, [1.0] * 10)
    b = fake_run(tmp_path, "B", [True] * 10, [1.0] * 10, digest="other")
    c = fake_run(tmp_path, "C", [True] * 10, [1.0] * 10, trials=600)
    with pytest.raises(CraneError, match="different world sets"):
        comparison_table([load_run_eval(a), load_run_eval(b)])
    with pytest.raises(CraneError, match=r"different protocols \(trials"):
        comparison_table([load_run_eval(a), load_run_eval(c)])
    res = runner.invoke(app, ["compare", str(a), str(b), "--out", str(tmp_path / "rep")])
    assert res.exit_code == 1 and "different world sets" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "rep").exists()


def test_missing_evaluation_names_the_fix(tmp_path):
    res = runner.invoke(app, ["compare", str(tmp_path / "runs" / "none")])
    assert res.exit_code == 1
    assert "run `crane eval --policy" in res.output
    res = runner.invoke(app, ["compare"])
    assert res.exit_code == 1 and "give the evaluated runs" in res.output


# --------------------------------------------------------------------------- real evaluations


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory) -> tuple[Path, Path, Path]:
    """Two real evaluations (grid, greedy) of the first 6 trials of the tiny set, inline."""
    root = tmp_path_factory.mktemp("compare")
    res = runner.invoke(app, ["gen-worlds", "--out", str(root / "worlds"), "--seed", "3",
                              "--train", "1", "--test", "2", "--tasks", "3"])
    assert res.exit_code == 0, res.output
    worlds = root / "worlds" / "test"
    runs = []
    for name, factory in (("grid", GridPlanner), ("greedy", GreedyPlanner)):
        run = root / "runs" / name
        execute(prepare(EvalRequest(factory, worlds, run / "eval", run, trials=6)))
        runs.append(run)
    # A learning curve for one of them, with training and evaluation rows.
    rows = [{"epoch": e, "episode": k, "success": float(k < e), "return": float(e), "kind": kind}
            for e in range(5) for k in range(4) for kind in ("train", "eval")]
    pd.DataFrame(rows).to_parquet(runs[1] / "metrics.parquet")
    return runs[0], runs[1], worlds


def test_compare_writes_table_and_figures(evaluated, tmp_path):
    grid, greedy, _ = evaluated
    out = tmp_path / "reports" / "r1"
    res = runner.invoke(app, ["compare", str(grid), str(greedy), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "trials every run solved" in " ".join(res.output.split())
    lines = [line.rstrip() for line in res.stdout.splitlines()]
    assert max(map(len, lines)) <= 80  # the headline table and its note fit a standard terminal
    assert str(out / "table.md") in "".join(lines)  # where every column is (the path may wrap)
    md = (out / "table.md").read_text()
    assert "grid" in md and "greedy" in md and "95% CI" in md
    csv = pd.read_csv(out / "table.csv")
    assert csv["run"].tolist() == ["grid", "greedy"] and csv["trials"].tolist() == [6, 6]
    for name in ("learning_curves.png", "path_length_per_task.png", "lifting_paths.png"):
        png = out / "figures" / name
        assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"


def test_compare_default_out_and_skipped_learning_curves(evaluated, tmp_path, monkeypatch):
    grid, _, _ = evaluated
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["compare", str(grid)])
    assert res.exit_code == 0, res.output
    out = tmp_path / "reports" / "grid"
    assert (out / "table.csv").is_file() and (out / "figures" / "lifting_paths.png").is_file()
    assert not (out / "figures" / "learning_curves.png").exists()
    assert "skipped" in res.output and "metrics.parquet" in res.output


def test_path_figure_without_the_world_set(evaluated, tmp_path):
    grid, greedy, worlds = evaluated
    moved = tmp_path / "runs"
    for r in (grid, greedy):
        shutil.copytree(r, moved / r.name)
    runs = [load_run_eval(moved / "grid"), load_run_eval(moved / "greedy")]
    rep = write_report(runs, tmp_path / "rep", worlds=tmp_path / "gone")
    assert "figures/lifting_paths.png" in rep.figures
    rep = write_report(runs, tmp_path / "rep", worlds=worlds)  # an explicit set, and a rewrite
    assert (tmp_path / "rep" / "figures" / "lifting_paths.png").is_file()


def test_learning_curve_rows_split_by_kind():
    from cranecli.evaluation.report import _metric_groups

    df = pd.DataFrame({"epoch": [0, 0, 1], "success": [0.0, 1.0, 1.0],
                       "kind": ["train", "eval", "train"]})
    groups = _metric_groups(df)
    assert set(groups) == {"train", "eval"} and len(groups["train"]) == 2
    flagged = _metric_groups(df.drop(columns="kind").assign(eval=[False, True, False]))
    assert set(flagged) == {"train", "eval"}
    assert set(_metric_groups(df.drop(columns="kind"))) == {"train"}


# --------------------------------------------------------------------------- figures


def test_path_figure_picks_lifts_where_outcomes_differ_first(tmp_path):
    from cranecli.evaluation.report import _pick_lifts

    # Tasks 0-4 of repeat 0: all solved except task 3, which only A solves.
    a = fake_run(tmp_path, "A", [True] * 10, [1.0] * 10)
    b = fake_run(tmp_path, "B", [True, True, True, False, True] * 2, [1.0] * 10)
    lifts = _pick_lifts([load_run_eval(a), load_run_eval(b)], 2)
    assert lifts[0] == (0, 3, 0) and len(lifts) == 2


def test_learning_curves_leave_shielded_evaluations_out(tmp_path):
    from cranecli.evaluation.report import learning_curves, pool_rows

    run = fake_run(tmp_path, "A", [True] * 10, [1.0] * 10)
    summary = json.loads((run / "eval" / "summary.json").read_text())
    summary["policy"]["shield_margin"] = 0.5
    (run / "eval" / "summary.json").write_text(json.dumps(summary))
    pd.DataFrame({"epoch": [0, 1], "success": [0.0, 1.0]}).to_parquet(run / "metrics.parquet")
    rows = pool_rows([load_run_eval(run)])
    why = learning_curves(rows, tmp_path / "lc.png")
    assert why is not None and "shielded" in why and not (tmp_path / "lc.png").exists()

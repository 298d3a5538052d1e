"""The restart rule (TrainConfig.restart_below): a run whose validation stays low starts over as a new seed."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from safetensors.torch import load_file
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.learn.config import apply_overrides, profile_config, restart_seed, validate
from cranecli.learn.run_folder import prepare_run

runner = CliRunner()
# Columns that measure time, not what was trained.
CLOCKS = {"wall_s", "collect_s", "update_s"}


def _cfg(seed: int, below: float):
    # Smoke validation never reaches 1.0, so restart_below=1.0 restarts at the window's end.
    return replace(profile_config("smoke"), epochs=3, seed=seed, restart_below=below, restart_epochs=(0, 0))


def _train(tiny_set, run: Path, cfg, stop_after: int | None = None, resume: bool = False):
    tr = prepare_run(cfg, run, tiny_set / "train", tiny_set / "val", resume, False, "test")
    tr.run(**({} if stop_after is None else {"stop_after_episodes": stop_after}))
    tr.close()
    return tr


def _table(path: Path) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in CLOCKS} for row in pq.read_table(path).to_pylist()]


@pytest.fixture(scope="module")
def restarted(tiny_set, tmp_path_factory):
    run = tmp_path_factory.mktemp("restart") / "run"
    _train(tiny_set, run, _cfg(5, 1.0))
    return run


def test_restart_seed_is_the_run_seed_first_then_a_fixed_function_of_seed_and_attempt():
    assert restart_seed(5, 0) == 5
    assert restart_seed(5, 1) == restart_seed(5, 1) != restart_seed(5, 2)
    assert restart_seed(5, 1) != restart_seed(6, 1)
    assert 0 <= restart_seed(2**32 - 1, 1) < 2**32


def test_a_restarted_run_is_the_fresh_run_of_its_next_seed(restarted, tiny_set, tmp_path):
    fresh = tmp_path / "fresh"
    _train(tiny_set, fresh, _cfg(restart_seed(5, 1), 0.0))
    assert _table(restarted / "metrics.parquet") == _table(fresh / "metrics.parquet")
    assert _table(restarted / "evals.parquet") == _table(fresh / "evals.parquet")
    a, b = load_file(restarted / "policy.safetensors"), load_file(fresh / "policy.safetensors")
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)
    meta = json.loads((restarted / "policy.json").read_text())
    assert meta["trained_seed"] == restart_seed(5, 1) and len(meta["restarts"]) == 1


def test_the_abandoned_attempt_is_kept_whole_and_says_why(restarted):
    kept = restarted / "attempts" / "seed-5"
    record = json.loads((kept / "attempt.json").read_text())
    assert record["seed"] == 5 and record["next_seed"] == restart_seed(5, 1) and record["epochs"] == 1
    assert record["window"] == [0, 0] and record["validation_mean"] < record["restart_below"] == 1.0
    evals = pq.read_table(kept / "evals.parquet").to_pylist()
    assert [r["epoch"] for r in evals] == [0]
    assert record["validation_mean"] == evals[0]["eval_success"]
    assert len(pq.read_table(kept / "metrics.parquet")) == 3  # the smoke profile's 3 episodes per epoch
    assert (kept / "best" / "policy.json").is_file()
    # one restart at most (max_restarts=1): the second attempt ran its whole budget
    assert [r["epoch"] for r in pq.read_table(restarted / "evals.parquet").to_pylist()] == [0, 1, 2]


def test_a_run_stopped_after_its_restart_resumes_to_the_same_result(restarted, tiny_set, tmp_path):
    run = tmp_path / "run"
    _train(tiny_set, run, _cfg(5, 1.0), stop_after=5)  # epoch 0 (3 episodes), restart, 2 more
    assert (run / "attempts" / "seed-5" / "attempt.json").is_file()
    _train(tiny_set, run, _cfg(5, 1.0), resume=True)
    assert _table(run / "metrics.parquet") == _table(restarted / "metrics.parquet")
    a, b = load_file(run / "policy.safetensors"), load_file(restarted / "policy.safetensors")
    assert all((a[k] == b[k]).all() for k in a)


def test_validation_above_the_bar_or_a_budget_inside_the_window_never_restarts(tiny_set, tmp_path):
    _train(tiny_set, tmp_path / "low-bar", _cfg(5, 0.0))
    assert not (tmp_path / "low-bar" / "attempts").exists()
    short = replace(_cfg(5, 1.0), restart_epochs=(1, 2))  # the window ends at the last epoch
    _train(tiny_set, tmp_path / "short", short)
    assert not (tmp_path / "short" / "attempts").exists()


def test_the_default_profile_takes_the_rule_for_the_hybrid_only():
    assert profile_config("default").restart_below == 0.5
    assert profile_config("default").restart_epochs == (10, 15)
    assert profile_config("default", algo="td3").restart_below == 0.0
    assert profile_config("smoke").restart_below == 0.0
    assert profile_config("default", restart_below=0.0).restart_below == 0.0
    with pytest.raises(ValueError, match="restart_epochs"):
        validate(apply_overrides(profile_config("default"), ["restart_epochs=[15,10]"]))
    with pytest.raises(ValueError, match="restart_below"):
        validate(apply_overrides(profile_config("default"), ["restart_below=1.5"]))


def test_crane_train_says_when_it_starts_over(tiny_set, tmp_path):
    res = runner.invoke(app, ["train", "--profile", "smoke", "--epochs", "3", "--worlds", str(tiny_set / "train"),
                              "--run", str(tmp_path / "r"), "--seed", "2", "--set", "restart_below=1.0",
                              "--set", "restart_epochs=[0,0]"])
    assert res.exit_code == 0, res.output
    assert f"starts over as seed {restart_seed(2, 1)}" in " ".join(res.output.split())
    assert (tmp_path / "r" / "attempts" / "seed-2" / "attempt.json").is_file()

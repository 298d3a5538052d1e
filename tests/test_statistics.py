"""Lift-level statistics, pooled seeds, the validation split, the suite and operation counts."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings, strategies as st
from scipy.stats import bootstrap
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.errors import CraneError
from cranecli.evaluation.metrics import drive_events, motion_signs
from cranecli.evaluation.report import (comparison_table, load_run_eval, pool_rows, wilson_interval)
from cranecli.evaluation.stats import (agreement, bootstrap_interval, lift_matrix, lift_rates,
                                       paired_test)
from cranecli.world.storage import load_set

runner = CliRunner()
MAX_STEP = np.array([0.05, 2.0, 2.0])


# --------------------------------------------------------------------------- fixtures


def trials_frame(lift_success: np.ndarray, repeats: int, world_set: str = "A",
                 flip: np.ndarray | None = None) -> pd.DataFrame:
    """Trials of len(lift_success) lifts (10 per world) x repeats; each repeat ends as its lift
    does, except the (lift, repeat) cells set in `flip`."""
    rows = []
    for i, ok in enumerate(lift_success):
        for rep in range(repeats):
            s = bool(ok) != bool(flip is not None and flip[i, rep])
            rows.append({"world_set": world_set, "world_id": i // 10, "task_id": i % 10,
                         "repeat": rep, "success": s})
    return pd.DataFrame(rows)


def write_eval(root: Path, name: str, trials: pd.DataFrame, digest: str = "abc", seed: int | None = None,
               config: dict | None = None, method: str = "hybrid-td3", train_digest: str = "t0") -> Path:
    """A run folder with what compare reads: eval/summary.json, eval/trials.parquet, config.json."""
    run = root / name
    ev = run / "eval"
    ev.mkdir(parents=True)
    n = len(trials)
    df = trials.drop(columns=["world_set"]).assign(
        outcome=np.where(trials["success"], "reached", "collision"), path_length=np.full(n, 30.0),
        switches=np.full(n, 4), drive_events=np.full(n, 8), steps=np.full(n, 20), energy=np.ones(n),
        decision_ms_mean=np.full(n, 1.0))
    df.to_parquet(ev / "trials.parquet")
    protocol = {"seed": 0, "trials": n, "repeats": int(trials["repeat"].max()) + 1,
                "order": "repeat-major", "lidar_noise": 0.0, "max_steps": 150, "safety_distance": 0.5,
                "goal_tolerance": 1.0, "worlds": {"path": "nowhere", "digest": digest}}
    (ev / "summary.json").write_text(json.dumps({"protocol": protocol, "policy": {"name": method}}))
    if seed is not None:
        conf = {"algo": method, "seed": seed, "torch_threads": 1, "her": {"strategy": "near"},
                **(config or {})}
        (run / "config.json").write_text(json.dumps({"config": conf, "seed": seed,
                                                      "train_worlds": {"digest": train_digest}}))
    return run


# --------------------------------------------------------------------------- the interval


def test_interval_of_agreeing_repeats_is_a_lift_count_interval():
    rng = np.random.default_rng(1)
    lifts = rng.random(60) < 0.8  # 48 of 60 lifts, every repeat alike
    t = trials_frame(lifts, repeats=10)
    m = lift_matrix([t])
    lo, hi = bootstrap_interval(m)
    k = int(lifts.sum())
    wl, wh = wilson_interval(k, 60)  # the binomial interval of 60 lifts
    tl, th = wilson_interval(10 * k, 600)  # the one that treats 600 trials as independent
    assert m.success_rate == pytest.approx(k / 60)
    assert abs((hi - lo) - (wh - wl)) < 0.2 * (wh - wl)
    assert (hi - lo) > 2.5 * (th - tl)
    assert agreement(t) == 1.0


def test_one_seed_one_set_is_the_percentile_bootstrap_over_lifts():
    rng = np.random.default_rng(2)
    flip = rng.random((60, 5)) < 0.15
    t = trials_frame(rng.random(60) < 0.7, repeats=5, flip=flip)
    rates = lift_rates(t)["rate"].to_numpy()
    lo, hi = bootstrap_interval(lift_matrix([t]))
    ref = bootstrap((rates,), np.mean, method="percentile", n_resamples=20_000, random_state=0)
    assert lo == pytest.approx(ref.confidence_interval.low, abs=0.012)
    assert hi == pytest.approx(ref.confidence_interval.high, abs=0.012)


def test_interval_is_reproducible_and_covers_the_estimate():
    t = trials_frame(np.arange(40) % 3 > 0, repeats=2)
    a, b = bootstrap_interval(lift_matrix([t])), bootstrap_interval(lift_matrix([t]))
    assert a == b and a[0] <= lift_matrix([t]).success_rate <= a[1]


@settings(max_examples=25, deadline=None)
@given(st.lists(st.booleans(), min_size=5, max_size=40), st.integers(1, 3))
def test_interval_lies_in_the_unit_range_and_around_the_rate(lifts, seeds):
    frames = [trials_frame(np.array(lifts) ^ (np.arange(len(lifts)) % (s + 2) == 0), 2) for s in range(seeds)]
    m = lift_matrix(frames)
    lo, hi = bootstrap_interval(m, resamples=2_000)
    assert 0.0 <= lo <= m.success_rate + 1e-9 and m.success_rate - 1e-9 <= hi <= 1.0


def test_pooled_seeds_widen_the_interval_by_their_spread():
    rng = np.random.default_rng(3)
    base = rng.random(60) < 0.7
    same = [trials_frame(base, 2) for _ in range(3)]
    spread = [trials_frame(base & (rng.random(60) < q), 2) for q in (1.0, 0.8, 0.6)]
    w_same = np.diff(bootstrap_interval(lift_matrix(same)))[0]
    w_spread = np.diff(bootstrap_interval(lift_matrix(spread)))[0]
    assert w_spread > w_same


def test_strata_keep_their_sizes():
    """Stratified by world set: a set of all successes and one of all failures give exactly 0.5."""
    t = pd.concat([trials_frame(np.ones(30, bool), 1, "A"), trials_frame(np.zeros(30, bool), 1, "B")])
    lo, hi = bootstrap_interval(lift_matrix([t]))
    assert lo == pytest.approx(0.5) and hi == pytest.approx(0.5)


def test_paired_test_over_lifts():
    rng = np.random.default_rng(4)
    ref = rng.random(60) < 0.6
    better = ref | (rng.random(60) < 0.5)
    a, b = lift_matrix([trials_frame(ref, 3)]), lift_matrix([trials_frame(better, 3)])
    t = paired_test(a, b)
    assert t.difference == pytest.approx(better.mean() - ref.mean())
    assert t.ci95_low > 0 and t.wilcoxon_p < 0.01 and t.lifts_worse == 0
    same = paired_test(a, a)
    assert same.difference == 0 and same.wilcoxon_p == 1.0 and same.ci95_low == same.ci95_high == 0


def test_paired_test_of_the_same_trainings_resamples_their_seeds_jointly():
    """Three trainings far apart, each evaluated two ways that differ on a few lifts: drawn jointly, the
    seeds' spread cancels from the difference; drawn independently it widens the interval past 0."""
    rng = np.random.default_rng(6)
    base = rng.random(60) < 0.9
    ref = [base & (rng.random(60) < q) for q in (1.0, 0.7, 0.4)]
    other = [r.copy() for r in ref]
    for o in other:
        o[np.flatnonzero(~o)[:4]] = True  # four more lifts solved by each training
    a = lift_matrix([trials_frame(r, 2) for r in ref])
    b = lift_matrix([trials_frame(o, 2) for o in other])
    joint, apart = paired_test(a, b, same_trainings=True), paired_test(a, b)
    assert joint.difference == apart.difference == pytest.approx(4 / 60)
    assert joint.ci95_low > 0 and apart.ci95_low < 0
    assert joint.ci95_high - joint.ci95_low < 0.5 * (apart.ci95_high - apart.ci95_low)
    same = paired_test(a, a, same_trainings=True)
    assert same.ci95_low == same.ci95_high == 0
    assert paired_test(a, a).ci95_low < 0  # the independent draw sees the trainings' spread
    with pytest.raises(ValueError, match="one row per training"):
        paired_test(a, lift_matrix([trials_frame(ref[0], 2)]), same_trainings=True)


def test_compare_pairs_the_seeds_of_one_runs_other_evaluation(tmp_path):
    """A row of the first row's own runs evaluated another way (eval-shield/) is marked "same runs"
    and tested with their seeds drawn jointly, whatever order the runs were given in."""
    rng = np.random.default_rng(7)
    plain, shielded, runs = [], [], []
    for s, q in ((0, 1.0), (1, 0.5)):
        t = trials_frame((rng.random(60) < 0.9) & (rng.random(60) < q), 2)
        run = write_eval(tmp_path, f"a-s{s}", t, seed=s)
        sh = run / "eval-shield"
        shutil.copytree(run / "eval", sh)
        summary = json.loads((sh / "summary.json").read_text())
        summary["policy"]["shield_margin"] = 0.5
        (sh / "summary.json").write_text(json.dumps(summary))
        better = t.assign(success=t["success"] | (t["world_id"] == 0))
        table = pd.read_parquet(sh / "trials.parquet").assign(success=better["success"].to_numpy())
        table.to_parquet(sh / "trials.parquet")
        plain.append(t)
        shielded.append(better)
        runs.append(run)
    out = tmp_path / "rep"
    args = [str(runs[0]), str(runs[1]), str(runs[1] / "eval-shield"), str(runs[0] / "eval-shield")]
    res = runner.invoke(app, ["compare", *args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    csv = pd.read_csv(out / "table.csv")
    assert csv["same_runs"].tolist() == [False, True]
    want = paired_test(lift_matrix(plain), lift_matrix(shielded), same_trainings=True)
    assert csv["diff_ci95_low"].iloc[1] == pytest.approx(want.ci95_low)
    assert csv["diff_ci95_high"].iloc[1] == pytest.approx(want.ci95_high)
    assert "same runs" in (out / "table.md").read_text()


# --------------------------------------------------------------------------- pooling in compare


def test_compare_pools_seeds_of_one_config(tmp_path):
    rng = np.random.default_rng(5)
    runs = [write_eval(tmp_path, f"hyb-s{s}", trials_frame(rng.random(60) < 0.8, 2), seed=s)
            for s in (0, 1)]
    runs.append(write_eval(tmp_path, "td3-s0", trials_frame(rng.random(60) < 0.5, 2), seed=0,
                           config={"algo": "td3"}, method="td3"))
    out = tmp_path / "rep"
    res = runner.invoke(app, ["compare", *map(str, runs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    csv = pd.read_csv(out / "table.csv")
    assert csv["run"].tolist() == ["hyb", "td3-s0"] and csv["seeds"].tolist() == [2, 1]
    assert csv["lifts"].tolist() == [60, 60] and csv["trials"].tolist() == [240, 120]
    assert {"run", "method", "seeds", "lifts", "trials", "success_rate", "ci95_low",
            "ci95_high"} <= set(csv.columns)
    seed_rates = [float(v) for v in csv["seed_rates"].iloc[0].split()]
    assert csv["success_rate"].iloc[0] == pytest.approx(np.mean(seed_rates), abs=1e-3)
    assert pd.isna(csv["mcnemar_p"].iloc[1])  # trials do not pair between 2 seeds and 1
    res = runner.invoke(app, ["compare", *map(str, runs), "--no-pool", "--out", str(tmp_path / "r2")])
    assert res.exit_code == 0 and len(pd.read_csv(tmp_path / "r2" / "table.csv")) == 3


def test_pooling_groups_by_config_minus_seed(tmp_path):
    t = trials_frame(np.ones(20, bool), 1)
    a = write_eval(tmp_path, "a-s0", t, seed=0)
    b = write_eval(tmp_path, "a-s1", t, seed=1, config={"torch_threads": 2})  # threads pool too
    c = write_eval(tmp_path, "b-s2", t, seed=2, config={"her": {"strategy": "priority"}})
    d = write_eval(tmp_path, "a-s3", t, seed=3, train_digest="other worlds")
    rows = pool_rows([load_run_eval(r) for r in (a, b, c, d)])
    assert [len(r.members) for r in rows] == [2, 1, 1]
    assert rows[0].label == "a" and rows[0].seeds == [0, 1]
    old = write_eval(tmp_path, "a-s4", t, seed=4, config={"her": {"strategy": "near", "redraw_reached": False}})
    assert len(pool_rows([load_run_eval(a), load_run_eval(old)])) == 1  # a removed option, off
    on = write_eval(tmp_path, "a-s5", t, seed=5, config={"her": {"strategy": "near", "redraw_reached": True}})
    assert len(pool_rows([load_run_eval(a), load_run_eval(on)])) == 2
    twice = write_eval(tmp_path, "again", t, seed=0)
    with pytest.raises(CraneError, match="same seed"):
        pool_rows([load_run_eval(a), load_run_eval(twice)])


def test_a_setting_added_since_pools_at_its_default(tmp_path):
    """A run saved before policy_weights existed wrote the online networks, the setting's default:
    it pools with a run that records "online", not with one that records "target"."""
    t = trials_frame(np.ones(20, bool), 1)
    before = write_eval(tmp_path, "a-s0", t, seed=0)
    off = write_eval(tmp_path, "a-s1", t, seed=1, config={"policy_weights": "online"})
    on = write_eval(tmp_path, "a-s2", t, seed=2, config={"policy_weights": "target"})
    rows = pool_rows([load_run_eval(r) for r in (before, off, on)])
    assert [len(r.members) for r in rows] == [2, 1]


def test_best_policies_pool_apart_from_the_last_epochs(tmp_path):
    """Each run's best/ (picked on validation) reads its run's config: the best/ of two seeds pool
    together, beside (not with) the same seeds' last-epoch policies."""
    t = trials_frame(np.ones(20, bool), 1)
    runs = [write_eval(tmp_path, f"a-s{s}", t, seed=s) for s in (0, 1)]
    bests = [write_eval(r, "best", t) for r in runs]
    rows = pool_rows([load_run_eval(r) for r in (*runs, *bests)])
    assert [sorted(str(m.run_dir) for m in r.members) for r in rows] == [
        sorted(map(str, runs)), sorted(map(str, bests))]
    assert load_run_eval(bests[0]).config()["seed"] == 0


def test_compare_refuses_mixed_world_sets(tmp_path):
    t = trials_frame(np.ones(20, bool), 1)
    a = write_eval(tmp_path, "a-s0", t, seed=0)
    b = write_eval(tmp_path, "a-s1", t, seed=1, digest="elsewhere")
    with pytest.raises(CraneError, match="different world sets"):
        comparison_table([load_run_eval(a), load_run_eval(b)])
    res = runner.invoke(app, ["compare", str(a), str(b), "--out", str(tmp_path / "rep")])
    assert res.exit_code == 1 and "Traceback" not in res.output and not (tmp_path / "rep").exists()


def test_compare_out_refuses_what_it_did_not_write(tmp_path):
    t = trials_frame(np.ones(20, bool), 1)
    a = write_eval(tmp_path, "a", t)
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "mine.txt").write_text("keep me")
    res = runner.invoke(app, ["compare", str(a), "--out", str(notes)])
    assert res.exit_code == 1 and "not a crane report" in res.output
    assert (notes / "mine.txt").read_text() == "keep me"
    res = runner.invoke(app, ["compare", str(a), "--out", str(notes / "mine.txt")])
    assert res.exit_code == 1 and "is a file" in res.output
    out = tmp_path / "rep"
    for _ in range(2):  # its own report is replaced
        res = runner.invoke(app, ["compare", str(a), "--out", str(out)])
        assert res.exit_code == 0, res.output


def test_compare_refuses_an_edited_trials_table(tmp_path):
    from cranecli.artifacts import sha256_file

    a = write_eval(tmp_path, "a", trials_frame(np.ones(20, bool), 1))
    summary = json.loads((a / "eval" / "summary.json").read_text())
    summary["files"] = {"trials.parquet": sha256_file(a / "eval" / "trials.parquet")}
    (a / "eval" / "summary.json").write_text(json.dumps(summary))
    load_run_eval(a)
    df = pd.read_parquet(a / "eval" / "trials.parquet")
    df.loc[0, "success"] = False
    df.to_parquet(a / "eval" / "trials.parquet")
    with pytest.raises(CraneError, match="sha256"):
        load_run_eval(a)


# --------------------------------------------------------------------------- the validation split


def test_val_split_is_disjoint_from_test_and_train(tiny_set):
    sets = {name: load_set(tiny_set / name) for name in ("train", "test", "val")}
    ids = {name: {w.world_id for w in s.worlds} for name, s in sets.items()}
    assert not ids["val"] & ids["test"] and not ids["val"] & ids["train"]
    assert min(ids["val"]) > max(ids["test"])
    centres = {name: {w.centres.tobytes() for w in s.worlds} for name, s in sets.items()}
    assert not centres["val"] & centres["test"]
    assert sets["val"].manifest["set"] == "val" and sets["val"].manifest["stream"] == 2


def test_committed_worlds_regenerate_unchanged(tmp_path):
    res = runner.invoke(app, ["gen-worlds", "--out", str(tmp_path / "w")])
    assert res.exit_code == 0, res.output
    committed = Path(__file__).resolve().parent.parent / "data" / "worlds"
    for split in ("train", "test", "val"):
        for name in ("worlds.parquet", "tasks.parquet", "manifest.json"):
            assert (tmp_path / "w" / split / name).read_bytes() == (committed / split / name).read_bytes()


def test_gen_worlds_splits_option(tmp_path):
    res = runner.invoke(app, ["gen-worlds", "--out", str(tmp_path / "w"), "--seed", "3", "--train", "3",
                              "--test", "2", "--val", "2", "--tasks", "4", "--splits", "test"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "w").iterdir()) == ["test"]
    res = runner.invoke(app, ["gen-worlds", "--out", str(tmp_path / "x"), "--splits", "train,bogus"])
    assert res.exit_code == 1 and "--splits" in res.output and not (tmp_path / "x").exists()


def test_train_evaluates_on_val_by_default_and_refuses_test(tiny_set, tmp_path):
    run = tmp_path / "run"
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"),
                              "--run", str(run)])
    assert res.exit_code == 0, res.output
    conf = json.loads((run / "config.json").read_text())
    assert Path(conf["eval_worlds"]["path"]) == tiny_set / "val"
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"),
                              "--eval-worlds", str(tiny_set / "test"), "--run", str(tmp_path / "r2")])
    assert res.exit_code == 1 and "only `crane eval` reads" in res.output
    assert not (tmp_path / "r2").exists()
    lone = tmp_path / "lone"
    shutil.copytree(tiny_set / "train", lone / "train")
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(lone / "train"),
                              "--run", str(tmp_path / "r3")])
    assert res.exit_code == 1 and "no validation set" in res.output


def test_train_seeds_makes_one_run_per_seed(tiny_set, tmp_path):
    run = tmp_path / "runs" / "hyb"
    args = ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"), "--run", str(run),
            "--seeds", "0,1", "--parallel", "2", "--epochs", "1"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    for s in (0, 1):
        conf = json.loads((run.with_name(f"hyb-s{s}") / "config.json").read_text())
        assert conf["seed"] == s and conf["config"]["epochs"] == 1
        assert (run.with_name(f"hyb-s{s}") / "policy.safetensors").is_file()
    res = runner.invoke(app, args[:-2] + ["--epochs", "2", "--resume"])  # both resume to 2 epochs
    assert res.exit_code == 0, res.output
    for s in (0, 1):
        ev = pd.read_parquet(run.with_name(f"hyb-s{s}") / "evals.parquet")
        assert ev["epoch"].tolist() == [0, 1]
    res = runner.invoke(app, ["train", "--seeds", "0,0", "--run", str(run)])
    assert res.exit_code == 1 and "distinct" in res.output


def _processes_naming(text: str) -> list[int]:
    """PIDs of the live processes whose command line holds `text` (Linux /proc)."""
    pids = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and text in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode():
                pids.append(int(d.name))
        except OSError:
            continue
    return pids


def test_stopping_a_several_seed_train_stops_its_seeds(tiny_set, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    run = tmp_path / "runs" / "hyb"
    parent = subprocess.Popen([sys.executable, "-m", "cranecli.cli", "train", "--profile", "smoke", "--worlds",
                               str(tiny_set / "train"), "--run", str(run), "--seeds", "0,1", "--parallel", "2",
                               "--epochs", "500"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not all(
                (run.with_name(f"hyb-s{s}") / "checkpoints" / "last").is_dir() for s in (0, 1)):
            time.sleep(0.2)
        assert len(_processes_naming(str(run.with_name("hyb-s")))) == 2, "both seeds should be training"
        parent.send_signal(signal.SIGTERM)
        assert parent.wait(timeout=90) != 0
        assert _processes_naming(str(run.with_name("hyb-s"))) == []  # no seed left training on its own
        for s in (0, 1):
            folder = run.with_name(f"hyb-s{s}")
            assert not (folder / ".crane.lock").exists()
            assert (folder / "checkpoints" / "last" / "state.json").is_file()  # resumable
    finally:
        parent.kill()
        for pid in _processes_naming(str(run.with_name("hyb-s"))):
            os.kill(pid, signal.SIGKILL)


# --------------------------------------------------------------------------- operation counts


def path_of(deltas: list[list[float]]) -> np.ndarray:
    return np.vstack([np.zeros(3), np.cumsum(np.asarray(deltas, float), axis=0)])


@pytest.mark.parametrize("deltas, events", [
    ([[0.05, 0, 0]] * 4, 2),  # one drive, one start and one stop
    ([[0.05, 2, 0]] * 4, 4),  # two drives together: each starts and stops once
    ([[0.05, 0, 0]] * 2 + [[0, 2, 0]] * 2 + [[0, 0, -2]] * 2, 6),  # one after another
    ([[0.05, 0, 0], [-0.05, 0, 0]], 3),  # start, reversal, stop
    ([[0.05, 0, 0], [0, 0, 0], [0.05, 0, 0]], 4),  # a pause stops and restarts the drive
    ([[0, 0, 0]] * 3, 0),  # nothing moves
    ([[1e-9, 0, 0]] * 3, 0),  # float residue is rest
    ([[0.05, 2, 2], [-0.05, -2, -2]], 9),  # three drives reverse at once
])
def test_drive_events_on_hand_made_paths(deltas, events):
    assert drive_events(path_of(deltas), MAX_STEP) == events


def test_motion_signs():
    s = motion_signs(path_of([[0.05, -1, 0], [0, 0, 2]]), MAX_STEP)
    assert s.tolist() == [[1, -1, 0], [0, 0, 1]]


def test_a_run_folder_without_the_named_evaluation_is_refused_not_pooled(tmp_path):
    """A run with eval/ and suite/ asked for eval-shield (or one with suite/ and val/ asked for eval)
    says which stage to run instead of reading its other evaluations as one."""
    t = trials_frame(np.ones(20, bool), 1)
    a = write_eval(tmp_path, "a-s0", t, seed=0)
    write_eval(a / "suite", "seed-1", t)  # a/suite/seed-1/eval: one set of a suite evaluation
    assert len(load_run_eval(a / "suite").trials) == 20  # the suite folder itself still reads
    for name in ("eval-shield", "suite-shield"):
        with pytest.raises(CraneError, match=f"no evaluation at .*{name}"):
            load_run_eval(a, name)
    (a / "eval").rename(a / "val")
    with pytest.raises(CraneError, match="no evaluation at .*a-s0/eval"):
        load_run_eval(a)
    res = runner.invoke(app, ["compare", str(a), "--out", str(tmp_path / "rep")])
    assert res.exit_code == 1 and "no evaluation at" in res.output and not (tmp_path / "rep").exists()

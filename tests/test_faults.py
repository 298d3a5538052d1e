"""The fault suite: bad arguments, crafted and corrupt artifacts, concurrent writers, interrupted
writes and kills. Every case asserts the exit code, one sentence on stderr, no traceback, and that
every file that existed before the command is byte-identical after it (and that none was added).

Each failing case names what went wrong in its assertion (`MISHANDLED traceback`, `DAMAGED ...`),
which is how docs/fault-suite.md counts them.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.learn.config import TrainConfig
from cranecli.world.model import Task, World
from cranecli.world.storage import MANIFEST_FILE, load_set, write_set

runner = CliRunner()
LOCK_NAME = ".crane.lock"
REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def trained(tiny_set, tmp_path_factory):
    """A smoke run (no eval/) and a copy of it with eval/ (2 trials) and a compare report."""
    root = tmp_path_factory.mktemp("trained")
    run = root / "run"
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"),
                              "--run", str(run)])
    assert res.exit_code == 0, res.output
    evaluated = root / "evaluated"
    shutil.copytree(run, evaluated)
    res = runner.invoke(app, ["eval", "--policy", str(evaluated), "--worlds", str(tiny_set / "test"),
                              "--trials", "2", "--workers", "1"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["compare", str(evaluated), "--out", str(root / "report")])
    assert res.exit_code == 0, res.output
    return root


@pytest.fixture
def ws(tiny_set, trained, tmp_path, monkeypatch):
    """A workspace: w/ (the world sets), run/ (trained), ev/ (trained and evaluated), report/."""
    shutil.copytree(tiny_set, tmp_path / "w")
    shutil.copytree(trained / "run", tmp_path / "run")
    shutil.copytree(trained / "evaluated", tmp_path / "ev")
    shutil.copytree(trained / "report", tmp_path / "report")
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("my notes\n")
    (tmp_path / "file.txt").write_text("a file\n")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def snapshot(root: Path) -> dict[str, str]:
    """sha256 of every file under root, by relative path."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and not p.is_symlink():
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def problems(before: dict[str, str], after: dict[str, str], res, want_exit: int, words: str,
             check_files: bool = True) -> list[str]:
    """What the command got wrong: traceback, wrong exit, not one sentence, damaged or new files."""
    out: list[str] = []
    text = res.output
    crashed = res.exception is not None and not isinstance(res.exception, SystemExit)
    if crashed or "Traceback" in text:
        out.append(f"MISHANDLED traceback ({type(res.exception).__name__}: {res.exception})")
    elif (res.exit_code == 0) != (want_exit == 0):
        out.append(f"MISHANDLED exit {res.exit_code} (want {'0' if want_exit == 0 else 'non-zero'})")
    if not out and want_exit:
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        if len(lines) != 1 or not lines[0].startswith("error: "):
            out.append(f"MISHANDLED not one sentence: {lines!r}")
        elif words and words.lower() not in lines[0].lower():
            out.append(f"MISHANDLED misleading: {lines[0]!r} lacks {words!r}")
    elif not out and words and words.lower() not in text.lower():
        out.append(f"MISHANDLED misleading: output lacks {words!r}")
    if check_files:
        changed = sorted(k for k in before if after.get(k) != before[k])
        added = sorted(set(after) - set(before))
        if changed:
            out.append(f"DAMAGED {changed[:4]}")
        if added:
            out.append(f"LEFTOVER {added[:4]}")
    return out


def run_case(ws: Path, args: list[str]):
    argv = [a.format(ws=ws) for a in args]
    return runner.invoke(app, argv)


@dataclass
class Case:
    id: str
    args: list[str]
    words: str = ""  # expected in the error sentence (or in the output of an accepted command)
    setup: Callable[[Path], None] | None = None
    want_exit: int = 1


def case_params(cases: list[Case]):
    return [pytest.param(c, id=c.id) for c in cases]


def check(ws: Path, c: Case) -> None:
    if c.setup:
        c.setup(ws)
    before = snapshot(ws)
    res = run_case(ws, c.args)
    found = problems(before, snapshot(ws), res, c.want_exit, c.words)
    assert not found, "; ".join(found) + "\n" + res.output


# --------------------------------------------------------------------------- helpers for setups


def edit_json(path: Path, fn: Callable[[dict], object]) -> None:
    data = json.loads(path.read_text())
    out = fn(data)
    path.write_text(json.dumps(data if out is None else out))


def craft_set(ws: Path, world_fn=None, task_fn=None, name: str = "bad") -> None:
    """A world set written by the real writer (valid sha256) holding crafted values."""
    src = load_set(ws / "w" / "test")
    worlds = [world_fn(w) if world_fn and i == 0 else w for i, w in enumerate(src.worlds)]
    tasks = [task_fn(t) if task_fn and i == 0 else t for i, t in enumerate(src.tasks)]
    extra = {k: v for k, v in src.manifest.items()
             if k not in ("schema_version", "package_version", "counts", "files")}
    write_set(ws / name, worlds, tasks, extra)


def obstacle(field_name: str, index, value):
    def fn(w: World) -> World:
        arr = getattr(w, field_name).copy()
        arr[index] = value
        return replace(w, **{field_name: arr})
    return fn


def task_goal(value):
    return lambda t: Task(t.world_id, t.task_id, t.start, np.asarray(value, float))


def hold_lock(folder: Path) -> subprocess.Popen:
    """A live process holding the folder's writer lock, as a crane command does."""
    code = ("import fcntl, json, os, sys, time\n"
            f"f = open({str(folder / LOCK_NAME)!r}, 'a+')\n"
            "fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)\n"
            "f.truncate(0); f.write(json.dumps({'pid': os.getpid(), 'command': 'crane train'})); f.flush()\n"
            "print('locked', flush=True)\n"
            "time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# --------------------------------------------------------------------------- 1. replace what it did not write

EV_ARGS = ["eval", "--policy", "{ws}/ev", "--worlds", "{ws}/w/test", "--workers", "1"]
REPLACE_CASES = [
    Case("compare-out-run-folder", ["compare", "{ws}/ev", "--out", "{ws}/run"], "not a crane report"),
    Case("compare-out-notes", ["compare", "{ws}/ev", "--out", "{ws}/notes"], "not a crane report"),
    Case("compare-out-file", ["compare", "{ws}/ev", "--out", "{ws}/file.txt"], "is a file"),
    Case("compare-out-eval-folder", ["compare", "{ws}/ev", "--out", "{ws}/ev/eval"], "not a crane report"),
    Case("eval-other-trials", EV_ARGS + ["--trials", "3"], "other inputs"),
    Case("eval-other-seed", EV_ARGS + ["--trials", "2", "--seed", "4"], "other inputs"),
    Case("eval-other-worlds", ["eval", "--policy", "{ws}/ev", "--worlds", "{ws}/w/val", "--trials", "2",
                               "--workers", "1"], "other inputs"),
    Case("eval-other-noise", EV_ARGS + ["--trials", "2", "--lidar-noise", "0.1"], "other inputs"),
    Case("eval-folder-is-notes", EV_ARGS + ["--trials", "2"], "no readable evaluation",
         setup=lambda ws: (shutil.rmtree(ws / "ev" / "eval"), (ws / "ev" / "eval").mkdir(),
                           (ws / "ev" / "eval" / "n.txt").write_text("x"))),
    Case("eval-folder-is-file", EV_ARGS + ["--trials", "2"], "no readable evaluation",
         setup=lambda ws: (shutil.rmtree(ws / "ev" / "eval"), (ws / "ev" / "eval").write_text("x"))),
    Case("gen-worlds-over-notes", ["gen-worlds", "--out", "{ws}", "--splits", "train", "--train", "2"],
         "holds no world set", setup=lambda ws: shutil.move(str(ws / "notes"), str(ws / "train"))),
    Case("gen-worlds-other-seed", ["gen-worlds", "--out", "{ws}/w", "--seed", "9", "--train", "3",
                                   "--test", "2", "--val", "2", "--tasks", "4"], "different world set"),
    Case("train-force-over-notes", ["train", "--profile", "smoke", "--worlds", "{ws}/w/train",
                                    "--run", "{ws}/notes", "--force"], "not a crane run"),
    Case("train-over-run", ["train", "--profile", "smoke", "--worlds", "{ws}/w/train", "--run", "{ws}/run"],
         "already holds a run"),
]


@pytest.mark.parametrize("case", case_params(REPLACE_CASES))
def test_no_stage_replaces_what_it_did_not_write(ws, case):
    check(ws, case)


def test_the_same_eval_inputs_refresh_the_evaluation(ws):
    import pyarrow.parquet as pq

    from cranecli.evaluation.runner import TIMING_COLUMNS

    def results():
        t = pq.read_table(ws / "ev" / "eval" / "trials.parquet")
        return t.drop([c for c in TIMING_COLUMNS if c in t.column_names]).to_pylist()

    before = results()
    res = run_case(ws, EV_ARGS + ["--trials", "2"])
    assert res.exit_code == 0 and res.exception is None, res.output
    assert results() == before  # the wall-clock columns are the only ones that may differ


# --------------------------------------------------------------------------- 2. run folders

TRAIN = ["train", "--profile", "smoke", "--worlds", "{ws}/w/train"]


ws_holders: list[subprocess.Popen] = []

RUN_CASES = [
    Case("train-resume-while-locked", TRAIN + ["--run", "{ws}/run", "--resume"], "being written",
         setup=lambda ws: ws_holders.append(hold_lock(ws / "run"))),
    Case("train-force-while-locked", TRAIN + ["--run", "{ws}/run", "--force"], "being written",
         setup=lambda ws: ws_holders.append(hold_lock(ws / "run"))),
    Case("eval-while-locked", ["eval", "--policy", "{ws}/run", "--worlds", "{ws}/w/test", "--trials", "1",
                               "--workers", "1"], "being written",
         setup=lambda ws: ws_holders.append(hold_lock(ws / "run"))),
    Case("resume-other-train-worlds", ["train", "--profile", "smoke", "--worlds", "{ws}/w/val",
                                       "--run", "{ws}/run", "--resume"], "world set"),
    Case("resume-config-disagrees", TRAIN + ["--run", "{ws}/run", "--resume"], "config.json",
         setup=lambda ws: edit_json(ws / "run" / "config.json",
                                    lambda d: d["config"].__setitem__("lr", 0.5))),
    Case("resume-other-algo", TRAIN + ["--run", "{ws}/run", "--resume", "--algo", "td3"], "algo"),
    Case("resume-other-seed", TRAIN + ["--run", "{ws}/run", "--resume", "--seed", "5"], "seed"),
    Case("resume-other-her", TRAIN + ["--run", "{ws}/run", "--resume", "--her", "future"], "her"),
    Case("run-is-a-file", TRAIN + ["--run", "{ws}/file.txt"], "is a file"),
    Case("resume-run-is-a-file", TRAIN + ["--run", "{ws}/file.txt", "--resume"], "file.txt"),
    Case("resume-without-checkpoint", TRAIN + ["--run", "{ws}/run", "--resume"], "nothing to resume",
         setup=lambda ws: shutil.rmtree(ws / "run" / "checkpoints")),
    Case("resume-empty-folder", TRAIN + ["--run", "{ws}/empty", "--resume"], "nothing to resume",
         setup=lambda ws: (ws / "empty").mkdir()),
]


@pytest.mark.parametrize("case", case_params(RUN_CASES))
def test_run_folders_have_one_writer_and_checked_resumes(ws, case):
    try:
        check(ws, case)
    finally:
        while ws_holders:
            p = ws_holders.pop()
            p.kill()
            p.wait()


def test_two_trainings_into_one_run_do_not_mix(ws):
    """Two seeds into one --run at once: one trains, the other is refused; config and weights agree."""
    run = ws / "both"
    procs = [subprocess.Popen([sys.executable, "-m", "cranecli.cli", *[a.format(ws=ws) for a in TRAIN],
                               "--run", str(run), "--seed", str(seed)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True, env=child_env()) for seed in (1, 2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    assert sorted(rc for rc, _ in results) == [0, 1], results
    err = next(e for rc, e in results if rc)
    assert "being written" in err or "already holds a run" in err, err
    assert "Traceback" not in err
    config = json.loads((run / "config.json").read_text())
    policy = json.loads((run / "policy.json").read_text())
    assert config["seed"] == policy["config"]["seed"] == json.loads(
        (run / "checkpoints" / "last" / "state.json").read_text())["config"]["seed"]


def test_a_stale_lock_is_named_and_taken_over(ws):
    pid = dead_pid()
    (ws / "run" / LOCK_NAME).write_text(json.dumps({"pid": pid, "command": "crane train"}))
    res = run_case(ws, TRAIN + ["--run", "{ws}/run", "--resume"])
    assert res.exit_code == 0 and res.exception is None, res.output
    assert "stale" in res.output and str(pid) in res.output
    assert not (ws / "run" / LOCK_NAME).exists()


def test_force_clears_everything_the_run_held(ws):
    (ws / "ev" / "notes.txt").write_text("mine\n")
    res = run_case(ws, TRAIN + ["--run", "{ws}/ev", "--force", "--epochs", "1"])
    assert res.exit_code == 0 and res.exception is None, res.output
    left = sorted(p.name for p in (ws / "ev").iterdir())
    assert "eval" not in left, left
    assert "notes.txt" in left  # not crane's: kept
    ev = json.loads((ws / "ev" / "config.json").read_text())
    assert ev["config"]["epochs"] == 1


# --------------------------------------------------------------------------- 3. every read verifies

EV0 = ["eval", "--policy", "{ws}/run", "--trials", "1", "--workers", "1", "--worlds"]
SET_ARGS = TRAIN + ["--run", "{ws}/new", "--set"]


def _policy_json(fn):
    return lambda ws: edit_json(ws / "run" / "policy.json", fn)


def _state_json(fn):
    return lambda ws: edit_json(ws / "run" / "checkpoints" / "last" / "state.json", fn)


READ_CASES = [
    # world sets: values, not only schema and digest
    Case("worlds-nan-centre", EV0 + ["{ws}/bad"], "worlds.parquet row",
         setup=lambda ws: craft_set(ws, obstacle("centres", (0, 0), np.nan))),
    Case("worlds-negative-size", EV0 + ["{ws}/bad"], "worlds.parquet row",
         setup=lambda ws: craft_set(ws, obstacle("half_extents", (1, 0), -1.0))),
    Case("worlds-inf-speed", EV0 + ["{ws}/bad"], "worlds.parquet row",
         setup=lambda ws: craft_set(ws, obstacle("speeds", 0, np.inf))),
    Case("worlds-obstacle-off-site", EV0 + ["{ws}/bad"], "worlds.parquet row",
         setup=lambda ws: craft_set(ws, obstacle("centres", (2, 0), 900.0))),
    Case("worlds-negative-length", EV0 + ["{ws}/bad"], "worlds.parquet row",
         setup=lambda ws: craft_set(ws, obstacle("lengths", 0, -5.0))),
    Case("tasks-goal-out-of-reach", EV0 + ["{ws}/bad"], "tasks.parquet row",
         setup=lambda ws: craft_set(ws, task_fn=task_goal([1.0, 80.0, 5.0]))),
    Case("tasks-goal-nan", EV0 + ["{ws}/bad"], "tasks.parquet row",
         setup=lambda ws: craft_set(ws, task_fn=task_goal([np.nan, 10.0, 5.0]))),
    Case("tasks-start-below-slew", EV0 + ["{ws}/bad"], "tasks.parquet row",
         setup=lambda ws: craft_set(ws, task_fn=lambda t: Task(t.world_id, t.task_id,
                                                               np.array([-1.0, 10.0, 2.0]), t.goal))),
    Case("tasks-duplicate-id", EV0 + ["{ws}/bad"], "tasks.parquet",
         setup=lambda ws: craft_set(ws, task_fn=lambda t: Task(t.world_id, t.task_id + 1, t.start, t.goal))),
    Case("worlds-negative-world-id", EV0 + ["{ws}/bad"], "world",
         setup=lambda ws: craft_set(ws, world_fn=lambda w: replace(w, world_id=-3))),
    Case("manifest-files-list", EV0 + ["{ws}/w/test"], "manifest.json",
         setup=lambda ws: edit_json(ws / "w" / "test" / MANIFEST_FILE,
                                    lambda d: d.__setitem__("files", list(d["files"])))),
    Case("manifest-counts-string", EV0 + ["{ws}/w/test"], "manifest.json",
         setup=lambda ws: edit_json(ws / "w" / "test" / MANIFEST_FILE,
                                    lambda d: d.__setitem__("counts", "many"))),
    Case("manifest-is-list", EV0 + ["{ws}/w/test"], "manifest.json",
         setup=lambda ws: (ws / "w" / "test" / MANIFEST_FILE).write_text("[1, 2]")),
    Case("worlds-edited-bytes", EV0 + ["{ws}/w/test"], "sha256",
         setup=lambda ws: (ws / "w" / "test" / "tasks.parquet").write_bytes(
             (ws / "w" / "test" / "tasks.parquet").read_bytes()[:-9] + b"123456789")),
    # compare reads what eval recorded
    Case("compare-edited-trials", ["compare", "{ws}/ev", "--out", "{ws}/rep"], "sha256",
         setup=lambda ws: (ws / "ev" / "eval" / "trials.parquet").write_bytes(
             (ws / "ev" / "eval" / "trials.parquet").read_bytes() + b"\0")),
    Case("compare-garbage-summary", ["compare", "{ws}/ev", "--out", "{ws}/rep"], "unreadable",
         setup=lambda ws: (ws / "ev" / "eval" / "summary.json").write_text("{not json")),
    Case("compare-summary-files-list", ["compare", "{ws}/ev", "--out", "{ws}/rep"], "unreadable",
         setup=lambda ws: edit_json(ws / "ev" / "eval" / "summary.json",
                                    lambda d: d.__setitem__("files", ["trials.parquet"]))),
    # every --set field
    Case("set-lidar-rows-negative", SET_ARGS + ["env.lidar.rows=-4"], "env.lidar.rows"),
    Case("set-lidar-columns-zero", SET_ARGS + ["env.lidar.columns=0"], "env.lidar.columns"),
    Case("set-unknown-algo", SET_ARGS + ["algo=ppo"], "algo"),
    Case("set-unknown-her", SET_ARGS + ["her.strategy=../../x"], "her.strategy"),
    Case("set-unknown-profile", SET_ARGS + ["profile=huge"], "profile"),
    Case("set-unknown-update-precision", SET_ARGS + ["update_precision=float16"], "update_precision"),
    Case("set-bfloat16-dueling-dqn", SET_ARGS + ["algo=dueling-dqn", "--set", "landing=false", "--set",
                                                 "update_precision=bfloat16"],
         "update_precision=bfloat16 is for hybrid-td3 and td3"),
    Case("set-impossible-buffer", SET_ARGS + ["buffer_steps=100000000000"], "buffer_steps"),
    Case("set-negative-goal-tolerance", SET_ARGS + ["env.reward.goal_tolerance=-1"], "goal_tolerance"),
    Case("set-zero-lidar-range", SET_ARGS + ["env.lidar.max_range=0"], "max_range"),
    Case("set-inverted-trolley-range", SET_ARGS + ["env.crane.trolley_range=[10, 5]"], "trolley_range"),
    Case("set-zero-max-step", SET_ARGS + ["env.crane.max_step=[0, 0, 0]"], "max_step"),
    Case("set-short-channels", SET_ARGS + ["net.channels=[4, 8]"], "net.channels"),
    Case("set-kernel-larger-than-scan", SET_ARGS + ["net.kernels=[[100, 100], [4, 2], [3, 1]]"], "net"),
    Case("set-negative-seed", SET_ARGS + ["seed=-1"], "seed"),
    Case("set-negative-noise", SET_ARGS + ["env.lidar.noise_std=-1"], "noise_std"),
    Case("set-huge-history", SET_ARGS + ["net.history=100000000"], "net.history"),
    Case("set-nan-ratio", SET_ARGS + ["her.ratio=NaN"], "her.ratio"),
    Case("set-negative-penalty", SET_ARGS + ["env.reward.collision_penalty=-1e400"], "collision_penalty"),
    Case("set-zero-ray-threads", SET_ARGS + ["env.lidar.ray_threads=0"], "ray_threads"),
    Case("set-epsilon-above-one", SET_ARGS + ["epsilon_start=3"], "epsilon_start"),
    Case("set-env-max-steps", SET_ARGS + ["env.max_steps=50"], "set max_steps instead"),
    Case("set-retired-look-ahead", SET_ARGS + ["env.clearance_ahead=8"], "removed after it measured worse"),
    Case("set-retired-proximity-lidar", SET_ARGS + ["net.lidar_proximity=true"], "net.lidar_proximity"),
    Case("set-retired-hold", SET_ARGS + ["hold_steps=3"], "hold_steps"),
    Case("set-retired-critics", SET_ARGS + ["critics=4"], "critics"),
    Case("set-retired-collision-share", SET_ARGS + ["collision_share=0.2"], "collision_share"),
    Case("set-retired-learned-hold", SET_ARGS + ["hold_max=6"], "hold_max"),
    # policy.json, state.json, config.json
    Case("policy-unknown-algo", EV0 + ["{ws}/w/test"], "algo",
         setup=_policy_json(lambda d: d.__setitem__("algo", "ppo"))),
    Case("policy-config-unknown-algo", EV0 + ["{ws}/w/test"], "algo",
         setup=_policy_json(lambda d: d["config"].__setitem__("algo", "ppo"))),
    Case("policy-bad-weights", EV0 + ["{ws}/w/test"], "weights",
         setup=_policy_json(lambda d: d.__setitem__("weights", "bogus"))),
    Case("policy-config-missing", EV0 + ["{ws}/w/test"], "policy",
         setup=_policy_json(lambda d: d.pop("config"))),
    Case("policy-negative-lidar", EV0 + ["{ws}/w/test"], "policy",
         setup=_policy_json(lambda d: d["config"]["env"]["lidar"].__setitem__("rows", -16))),
    Case("policy-json-list", EV0 + ["{ws}/w/test"], "policy",
         setup=lambda ws: (ws / "run" / "policy.json").write_text("[]")),
    Case("policy-truncated-weights", EV0 + ["{ws}/w/test"], "policy",
         setup=lambda ws: (ws / "run" / "policy.safetensors").write_bytes(
             (ws / "run" / "policy.safetensors").read_bytes()[:1000])),
    Case("state-garbage", TRAIN + ["--run", "{ws}/run", "--resume"], "state.json",
         setup=lambda ws: (ws / "run" / "checkpoints" / "last" / "state.json").write_text("garbage")),
    Case("state-partial", TRAIN + ["--run", "{ws}/run", "--resume"], "state.json",
         setup=_state_json(lambda d: {"version": 1})),
    Case("state-bad-episode", TRAIN + ["--run", "{ws}/run", "--resume"], "state.json",
         setup=_state_json(lambda d: d.__setitem__("episode", "many"))),
    Case("state-list", TRAIN + ["--run", "{ws}/run", "--resume"], "state.json",
         setup=lambda ws: (ws / "run" / "checkpoints" / "last" / "state.json").write_text("[]")),
    Case("config-garbage-on-resume", TRAIN + ["--run", "{ws}/run", "--resume", "--eval-worlds", "{ws}/w/val"],
         "config.json", setup=lambda ws: (ws / "run" / "config.json").write_text("garbage")),
    Case("config-partial-on-resume", TRAIN + ["--run", "{ws}/run", "--resume", "--eval-worlds", "{ws}/w/val"],
         "config.json", setup=lambda ws: (ws / "run" / "config.json").write_text('{"seed": 0}')),
    # options crane no longer has: refused by name unless off
    Case("policy-retired-option", EV0 + ["{ws}/w/test"], "her.redraw_reached",
         setup=_policy_json(lambda d: d["config"]["her"].__setitem__("redraw_reached", True))),
    Case("config-retired-option", EV0 + ["{ws}/w/test"], "env.reward.proximity_penalty",
         setup=lambda ws: edit_json(ws / "run" / "config.json", lambda d: d["config"]["env"]["reward"]
                                    .__setitem__("proximity_penalty", 0.3))),
    Case("state-retired-option", TRAIN + ["--run", "{ws}/run", "--resume"], "epsilon_random_speed",
         setup=_state_json(lambda d: d["config"].__setitem__("epsilon_random_speed", True))),
    Case("set-retired-option", SET_ARGS + ["actor_preact_penalty=0.001"], "actor_preact_penalty"),
]


@pytest.mark.parametrize("case", case_params(READ_CASES))
def test_every_read_verifies_what_it_reads(ws, case):
    check(ws, case)


def _set_retired_off(conf: dict, cls: type) -> None:
    """Put every setting `cls` (and each config group under it) lists in RETIRED into `conf` at its off
    value, as a run saved before the option was removed holds it."""
    from dataclasses import fields, is_dataclass

    conf.update(copy.deepcopy(getattr(cls, "RETIRED", {})))
    for f in fields(cls):
        if callable(f.default_factory) and is_dataclass(f.default_factory) and f.name in conf:
            _set_retired_off(conf[f.name], f.default_factory)


def test_a_policy_saved_with_retired_options_off_still_evaluates(ws):
    """Runs saved before an option was removed hold it at its off value: they evaluate as before."""
    for name in ("policy.json", "config.json"):
        edit_json(ws / "run" / name, lambda d: _set_retired_off(d["config"], TrainConfig))
    res = run_case(ws, EV0 + ["{ws}/w/test"])
    assert res.exit_code == 0 and res.exception is None, res.output


def _committed_runs_with_retired_options() -> list[Path]:
    """The committed run folders whose config.json trained with a removed option switched on."""
    from cranecli.world.config import RetiredSetting, without_retired

    found = []
    # The folders git keeps (.gitignore): a local work folder under runs/ is not part of the repository.
    committed = ("reference", "explore", "reference-next")
    for path in sorted(p for d in committed for p in (REPO / "runs" / d).rglob("config.json")):
        try:
            without_retired(TrainConfig, json.loads(path.read_text())["config"])
        except RetiredSetting:
            found.append(path.parent)
    return found


@pytest.mark.parametrize("run", [pytest.param(r, id=r.name) for r in _committed_runs_with_retired_options()])
def test_committed_runs_with_a_removed_option_are_refused_by_its_name(run, tmp_path):
    """Each is refused in one sentence naming the option; a copy is evaluated, never the original."""
    copy = tmp_path / run.name
    shutil.copytree(run, copy)
    before = snapshot(copy)
    res = runner.invoke(app, ["eval", "--policy", str(copy), "--trials", "1", "--workers", "1",
                              "--worlds", str(REPO / "data" / "worlds" / "test")])
    found = problems(before, snapshot(copy), res, 1, "an option crane no longer has")
    assert not found, "; ".join(found) + "\n" + res.output


# --------------------------------------------------------------------------- 4. limits

LIMIT_CASES = [
    Case("gen-worlds-train-100000", ["gen-worlds", "--out", "{ws}/big", "--train", "100000"], "--train"),
    Case("gen-worlds-tasks-100000", ["gen-worlds", "--out", "{ws}/big", "--tasks", "100000"], "--tasks"),
    Case("gen-worlds-test-huge", ["gen-worlds", "--out", "{ws}/big", "--test", "1000000000"], "--test"),
    Case("eval-repeats-huge", EV0 + ["{ws}/w/test", "--repeats", "100000000"], "--repeats"),
    Case("eval-workers-huge", EV0 + ["{ws}/w/test", "--workers", "100000"], "--workers"),
    Case("train-epochs-huge", TRAIN + ["--run", "{ws}/new", "--epochs", "1000000000"], "epochs"),
    Case("train-threads-huge", TRAIN + ["--run", "{ws}/new", "--threads", "100000"], "threads"),
]


@pytest.mark.parametrize("case", case_params(LIMIT_CASES))
def test_counts_that_cannot_finish_are_refused_first(ws, case):
    check(ws, case)


# --------------------------------------------------------------------------- 5. interrupted writes

KILL_BETWEEN_RENAMES = """
import os, sys
from pathlib import Path
import cranecli.artifacts as art
target = Path(sys.argv[1])
real = os.replace
def dying_replace(src, dst):
    real(src, dst)
    if Path(src) == target:  # the old folder was moved aside: die before the new one is in place
        os._exit(137)
art.os.replace = dying_replace
from cranecli.cli import app
sys.argv = ["crane", *sys.argv[2:]]
app()
"""


def child_env() -> dict[str, str]:
    """This interpreter's environment, with the cranecli under test first on the child's path."""
    import cranecli

    env = dict(os.environ)
    here = str(Path(cranecli.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([here, *[p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]])
    return env


def crane(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cranecli.cli", *args], capture_output=True, text=True,
                          env=child_env(), timeout=300, **kw)


def killed_in_swap(target: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", KILL_BETWEEN_RENAMES, str(target), *args],
                          capture_output=True, text=True, env=child_env(), timeout=300)


SWAP_CASES = [
    # (id, folder swapped, command killed in the swap, next command)
    ("eval-then-eval", "ev/eval", EV_ARGS + ["--trials", "2"], EV_ARGS + ["--trials", "2"]),
    ("eval-then-compare", "ev/eval", EV_ARGS + ["--trials", "2"], ["compare", "{ws}/ev", "--out", "{ws}/rep"]),
    ("worlds-then-eval", "w/test", ["gen-worlds", "--out", "{ws}/w", "--seed", "3", "--train", "3",
                                    "--test", "2", "--val", "2", "--tasks", "4"],
     ["eval", "--policy", "{ws}/run", "--worlds", "{ws}/w/test", "--trials", "1", "--workers", "1"]),
    ("report-then-compare", "report", ["compare", "{ws}/ev", "--out", "{ws}/report"],
     ["compare", "{ws}/ev", "--out", "{ws}/report"]),
]


@pytest.mark.parametrize("folder,killed,after", [pytest.param(*c[1:], id=c[0]) for c in SWAP_CASES])
def test_a_kill_between_the_renames_is_recovered(ws, folder, killed, after):
    target = ws / folder
    old = snapshot(target)
    proc = killed_in_swap(target, *[a.format(ws=ws) for a in killed])
    assert proc.returncode == 137, proc.stderr
    res = run_case(ws, after)
    assert res.exit_code == 0 and res.exception is None, res.output
    assert target.is_dir() and snapshot(target).keys() == old.keys()
    leftovers = [p.name for p in target.parent.iterdir() if p.name.startswith(f".{target.name}.")]
    assert not leftovers, leftovers


def test_half_written_temp_folders_of_a_killed_writer_are_cleaned(ws):
    pid = dead_pid()
    stale = ws / "ev" / f".eval.{pid}.tmp-abc"
    stale.mkdir()
    (stale / "trials.parquet").write_bytes(b"half")
    res = run_case(ws, EV_ARGS + ["--trials", "2"])
    assert res.exit_code == 0, res.output
    assert not stale.exists()


def test_a_kill_mid_checkpoint_resumes_to_the_uninterrupted_run(tiny_set, trained, tmp_path):
    """SIGKILL-equivalent exit between the renames of checkpoints/last at the end of epoch 1; the
    resume recovers the checkpoint and ends with a policy byte-identical to the uninterrupted one."""
    run = tmp_path / "run"
    args = ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"), "--run", str(run),
            "--epochs", "2"]
    # the first swap of checkpoints/last replaces nothing; the second (epoch 1) is killed
    proc = killed_in_swap(run / "checkpoints" / "last", *args)
    assert proc.returncode == 137, proc.stderr
    res = crane(*args[:-2], "--resume", "--epochs", "2")
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    want = trained / "run" / "policy.safetensors"
    assert (run / "policy.safetensors").read_bytes() == want.read_bytes()


# --------------------------------------------------------------------------- 6. kills


def children_of(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields_ = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields_[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigkill_of_eval_leaves_no_orphan_workers(ws):
    proc = subprocess.Popen([sys.executable, "-m", "cranecli.cli", *[a.format(ws=ws) for a in EV_ARGS[:-2]],
                             "--workers", "2", "--trials", "40", "--force"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=child_env())
    workers: list[int] = []
    deadline = time.time() + 60
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.5)
        workers = [c for c in children_of(proc.pid) if "resource_tracker" not in
                   Path(f"/proc/{c}/cmdline").read_bytes().decode(errors="ignore")]
    assert len(workers) >= 2, "the workers did not start"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(alive(w) for w in workers):
        time.sleep(0.2)
    left = [w for w in workers if alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"orphan workers {left}"


@pytest.mark.parametrize("stage,sig", [("train", signal.SIGINT), ("train", signal.SIGTERM),
                                       ("eval", signal.SIGINT), ("eval", signal.SIGTERM)])
def test_sigint_and_sigterm_end_with_one_line_and_keep_earlier_artifacts(ws, stage, sig):
    if stage == "train":
        args = [a.format(ws=ws) for a in TRAIN] + ["--run", str(ws / "run"), "--resume", "--epochs", "400"]
        ready = lambda: (ws / "run" / "metrics.parquet").stat().st_mtime > t0  # noqa: E731
    else:
        args = [a.format(ws=ws) for a in EV_ARGS] + ["--trials", "40", "--workers", "2", "--force"]
        ready = lambda: len(children_of(proc.pid)) >= 2  # noqa: E731
    before = snapshot(ws / "ev") if stage == "eval" else None
    t0 = time.time()
    time.sleep(0.01)
    # SIGINT at its default in the child, as in a terminal: a shell starts background jobs with SIGINT
    # ignored, and a suite run from such a job would otherwise hand that on (the command then runs on).
    proc = subprocess.Popen([sys.executable, "-m", "cranecli.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=child_env(),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline and not ready():
        time.sleep(0.3)
    time.sleep(1.0)
    proc.send_signal(sig)
    # An interrupted evaluation lets each worker finish the trial it holds (the pool shuts down with
    # wait=True): on a machine loaded by trainings that took over 60 s once (CI beside two of them).
    out, err = proc.communicate(timeout=240)
    assert proc.returncode != 0
    assert "Traceback" not in err, err
    # pybullet's C library prints its build date on import; it is not crane's to silence
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and "interrupted" in lines[0], lines
    if stage == "eval":
        assert snapshot(ws / "ev") == before
    else:  # the checkpoint the interrupt left is whole: its state reads and its policy loads
        state = json.loads((ws / "run" / "checkpoints" / "last" / "state.json").read_text())
        assert state["episode"] >= 6
        from cranecli.learn.policy import load_policy
        load_policy(ws / "run")


# --------------------------------------------------------------------------- 7. determinism


def test_the_same_seed_gives_a_byte_identical_policy_file(tiny_set, trained, tmp_path):
    res = crane("train", "--profile", "smoke", "--worlds", str(tiny_set / "train"), "--run", str(tmp_path / "r"))
    assert res.returncode == 0, res.stderr
    for name in ("policy.safetensors", "best/policy.safetensors"):
        assert (tmp_path / "r" / name).read_bytes() == (trained / "run" / name).read_bytes(), name


def test_nan_loss_names_a_checkpoint_that_exists(tiny_set, tmp_path, monkeypatch):
    from cranecli.learn.agents import make_agent
    import cranecli.learn.trainer as trainer_mod

    def diverging(cfg, device):
        agent = make_agent(cfg, device)
        agent.update = lambda batch: (_ for _ in ()).throw(FloatingPointError("critic loss is nan"))
        return agent

    monkeypatch.setattr(trainer_mod, "make_agent", diverging)
    res = runner.invoke(app, ["train", "--profile", "smoke", "--worlds", str(tiny_set / "train"),
                              "--run", str(tmp_path / "r")])
    assert res.exit_code == 1 and res.exception is None or isinstance(res.exception, SystemExit)
    line = res.stderr.strip()
    assert "diverged" in line
    assert "checkpoints/last" not in line or (tmp_path / "r" / "checkpoints" / "last").is_dir(), line

"""`crane gen-worlds` and the world set files: layout, task rules, determinism, clean failures.

The task rules are re-checked here independently of the generator: clearance by moving the
obstacles through their whole cycle (World.with_phases / centres_at) rather than swept boxes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.errors import CraneError
from cranecli.world.config import CraneConfig, WorldGenConfig
from cranecli.world.generate import generate_set, sample_task, world_sweep
from cranecli.world.geometry import box_box_distance
from cranecli.world.storage import SCHEMA_VERSION, load_set, set_digest, write_set

runner = CliRunner()
GEN, CRANE = WorldGenConfig(), CraneConfig()
SMALL = ["--train", "3", "--test", "2", "--tasks", "4"]


def gen(*args: str):
    return runner.invoke(app, ["gen-worlds", *args])


def file_digests(root: Path) -> dict[str, str]:
    """sha256 of every file under root (hidden ones included), by relative path."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def assert_clean_failure(result, *needles: str) -> None:
    """Non-zero exit, one line of output, no traceback, and the words that name the problem."""
    assert result.exit_code != 0
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    out = result.output
    assert "Traceback" not in out
    assert len(out.strip().splitlines()) == 1, out
    for needle in needles:
        assert needle in out, out


@pytest.fixture(scope="module")
def paper_sets(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("paper") / "worlds"
    result = gen("--out", str(out), "--seed", "7")
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def small_sets(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("small") / "worlds"
    result = gen("--out", str(out), "--seed", "3", *SMALL)
    assert result.exit_code == 0, result.output
    return out


# --------------------------------------------------------------------------- the paper's defaults


def test_paper_defaults_layout(paper_sets: Path) -> None:
    for name, n_worlds, first in (("train", 20, 0), ("test", 6, 20)):
        worlds = pq.read_table(paper_sets / name / "worlds.parquet").to_pandas()
        tasks = pq.read_table(paper_sets / name / "tasks.parquet").to_pandas()
        assert len(worlds) == n_worlds * 18
        assert sorted(worlds.world_id.unique()) == list(range(first, first + n_worlds))
        per_world = worlds.groupby("world_id").kind.value_counts().unstack()
        assert (per_world["dynamic"] == 6).all() and (per_world["static"] == 12).all()
        assert len(tasks) == n_worlds * 10
        assert (tasks.groupby("world_id").size() == 10).all()
        manifest = json.loads((paper_sets / name / "manifest.json").read_text())
        assert manifest["schema_version"] == SCHEMA_VERSION and manifest["seed"] == 7
        assert manifest["set"] == name


def test_obstacles_stand_in_front_of_the_mast(paper_sets: Path) -> None:
    for w in load_set(paper_sets / "train").worlds + load_set(paper_sets / "test").worlds:
        r = np.hypot(w.centres[:, 0], w.centres[:, 1])
        assert (w.centres[:, 1] >= 0).all()
        assert ((r >= GEN.site_min_radius - 1e-9) & (r <= GEN.site_radius + 1e-9)).all()
        np.testing.assert_allclose(w.centres[:, 2], w.half_extents[:, 2])  # on the ground
        d = w.dynamic
        np.testing.assert_allclose(np.linalg.norm(w.directions[d], axis=1), 1.0)
        assert ((w.lengths[d] >= GEN.dynamic_line_length[0]) & (w.lengths[d] <= GEN.dynamic_line_length[1])).all()
        assert ((w.speeds[d] >= GEN.dynamic_speed[0]) & (w.speeds[d] <= GEN.dynamic_speed[1])).all()
        along_x = np.abs(w.directions[d, 0]) >= np.abs(w.directions[d, 1])
        long_side = np.where(along_x, w.half_extents[d, 0], w.half_extents[d, 1])
        np.testing.assert_allclose(long_side, GEN.dynamic_half_length)
        assert (w.lengths[~d] == 0).all() and (w.speeds[~d] == 0).all()
        # Over the whole motion, every footprint keeps a couple of metres from the mast axis.
        for p in np.linspace(0.0, 1.0, 201):
            c = w.with_phases(np.full(w.n_obstacles, p)).centres_at(0)
            gap = box_box_distance(c[:, :2], w.half_extents[:, :2], np.zeros(2), np.zeros(2))
            assert gap.min() >= 2.0


def _motion_positions(world) -> np.ndarray:
    """(T, n, 3) obstacle centres over their cycle: dense phases plus the first 400 steps."""
    phases = np.linspace(0.0, 1.0, 801)
    by_phase = [world.with_phases(np.full(world.n_obstacles, p)).centres_at(0) for p in phases]
    by_step = [world.centres_at(t) for t in range(400)]
    return np.stack(by_phase + by_step)


def _independent_clearance(world, joints: np.ndarray) -> np.ndarray:
    """(k,) smallest load-obstacle distance over the obstacles' motion, for (k, 3) joints."""
    th, r, h = joints[:, 0], joints[:, 1], joints[:, 2]
    load_c = np.stack([r * np.cos(th), r * np.sin(th), h + CRANE.load_half_extents[2]], axis=-1)
    pos = _motion_positions(world)
    d = box_box_distance(load_c[:, None, None, :], np.asarray(CRANE.load_half_extents),
                         pos[None], world.half_extents[None, None])
    return d.min(axis=(1, 2))


def test_tasks_obey_the_rules(paper_sets: Path) -> None:
    lo = np.array([GEN.task_theta_range[0], GEN.task_radius_range[0], GEN.task_height_range[0]])
    hi = np.array([GEN.task_theta_range[1], GEN.task_radius_range[1], GEN.task_height_range[1]])
    for name in ("train", "test"):
        ws = load_set(paper_sets / name)
        for w in ws.worlds:
            tasks = ws.tasks_of(w.world_id)
            assert [t.task_id for t in tasks] == list(range(10))
            start = np.array([t.start for t in tasks])
            goal = np.array([t.goal for t in tasks])
            both = np.concatenate([start, goal])
            assert ((both >= lo) & (both <= hi)).all()
            assert (_independent_clearance(w, both) >= GEN.task_clearance).all()
            xyz = [np.stack([j[:, 1] * np.cos(j[:, 0]), j[:, 1] * np.sin(j[:, 0]), j[:, 2]], -1)
                   for j in (start, goal)]
            assert (np.linalg.norm(xyz[1] - xyz[0], axis=1) >= GEN.task_min_distance).all()
            # Fairness: Guo's 1 deg / 1 m steps, slew and trolley together, hoist alone.
            d = np.abs(goal - start)
            steps = np.ceil(np.maximum(np.degrees(d[:, 0]), d[:, 1]) + d[:, 2] - 1e-9)
            assert (steps <= GEN.task_max_discrete_steps).all()


def test_tasks_file_positions_match_the_joints(paper_sets: Path) -> None:
    tasks = pq.read_table(paper_sets / "test" / "tasks.parquet").to_pandas()
    np.testing.assert_allclose(tasks.start_x, tasks.start_r * np.cos(tasks.start_theta))
    np.testing.assert_allclose(tasks.goal_y, tasks.goal_r * np.sin(tasks.goal_theta))
    np.testing.assert_allclose(tasks.goal_z, tasks.goal_h)


# --------------------------------------------------------------------------- determinism


def test_same_command_gives_identical_bytes(tmp_path: Path, small_sets: Path) -> None:
    other = tmp_path / "again"
    assert gen("--out", str(other), "--seed", "3", *SMALL).exit_code == 0
    assert file_digests(other) == file_digests(small_sets)
    # Regenerating in place with the same settings is allowed and changes nothing.
    before = file_digests(small_sets)
    assert gen("--out", str(small_sets), "--seed", "3", *SMALL).exit_code == 0
    assert file_digests(small_sets) == before


def test_other_seed_gives_other_worlds(tmp_path: Path, small_sets: Path) -> None:
    other = tmp_path / "seed4"
    assert gen("--out", str(other), "--seed", "4", *SMALL).exit_code == 0
    for name in ("train", "test"):
        a = pq.read_table(small_sets / name / "worlds.parquet")
        b = pq.read_table(other / name / "worlds.parquet")
        assert not np.allclose(a.column("cx").to_numpy(), b.column("cx").to_numpy())


def test_worlds_do_not_depend_on_the_count_of_others() -> None:
    few, few_tasks = generate_set(2, 2, 11, GEN, CRANE)
    many, _ = generate_set(4, 5, 11, GEN, CRANE)
    for a, b in zip(few, many):
        np.testing.assert_array_equal(a.centres, b.centres)
        np.testing.assert_array_equal(a.phases, b.phases)
    test_like, _ = generate_set(2, 2, 11, GEN, CRANE, stream=1)
    assert not np.allclose(test_like[0].centres, few[0].centres)
    assert few_tasks[0].world_id == 0 and few_tasks[-1].world_id == 1


def test_train_and_test_sets_differ(small_sets: Path) -> None:
    train = load_set(small_sets / "train")
    test = load_set(small_sets / "test")
    assert train.world_ids == [0, 1, 2] and test.world_ids == [3, 4]
    assert set_digest(small_sets / "train") != set_digest(small_sets / "test")


# --------------------------------------------------------------------------- storage


def test_load_set_round_trips_exactly(tmp_path: Path) -> None:
    worlds, tasks = generate_set(2, 3, 5, GEN, CRANE, first_world_id=10)
    write_set(tmp_path / "s", worlds, tasks, {"set": "train", "seed": 5})
    ws = load_set(tmp_path / "s")
    assert ws.manifest["seed"] == 5 and ws.manifest["counts"]["obstacles"] == 36
    for a, b in zip(worlds, ws.worlds, strict=True):
        assert a.world_id == b.world_id
        for f in ("centres", "half_extents", "dynamic", "directions", "lengths", "speeds", "phases"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
            assert getattr(a, f).dtype == getattr(b, f).dtype
    for a, b in zip(tasks, ws.tasks, strict=True):
        assert (a.world_id, a.task_id) == (b.world_id, b.task_id)
        np.testing.assert_array_equal(a.start, b.start)
        np.testing.assert_array_equal(a.goal, b.goal)
    assert len(ws.tasks_of(11)) == 3 and ws.tasks_of(99) == []
    assert len(set_digest(tmp_path / "s")) == 16


def test_load_set_without_a_set_names_the_fix(tmp_path: Path) -> None:
    with pytest.raises(CraneError, match=r"no worlds at .*: run `crane gen-worlds` first"):
        load_set(tmp_path / "nothing")


def test_sample_task_gives_up_with_a_sentence() -> None:
    worlds, _ = generate_set(1, 0, 0, GEN, CRANE)
    impossible = WorldGenConfig(task_clearance=60.0, max_draws=200)
    with pytest.raises(CraneError, match="could not draw a lifting task"):
        sample_task(worlds[0], np.random.default_rng(0), impossible, CRANE, 0)


def test_sample_task_is_fast_enough_for_resets() -> None:
    import time

    worlds, _ = generate_set(1, 0, 1, GEN, CRANE)
    sweep = world_sweep(worlds[0])
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for i in range(50):
        sample_task(worlds[0], rng, GEN, CRANE, i, sweep=sweep)
    assert (time.perf_counter() - t0) / 50 < 0.05


# --------------------------------------------------------------------------- clean failures


def test_unwritable_out(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    before = tree(tmp_path)
    result = gen("--out", str(blocker / "worlds"), *SMALL)
    assert_clean_failure(result, "cannot write")
    assert tree(tmp_path) == before


@pytest.mark.parametrize("args, needle", [
    (["--train", "-1"], "--train"),
    (["--test", "0"], "--test"),
    (["--tasks", "0"], "--tasks"),
    (["--seed", "-3"], "--seed"),
])
def test_bad_counts(tmp_path: Path, args: list[str], needle: str) -> None:
    result = gen("--out", str(tmp_path / "w"), *args)
    assert_clean_failure(result, needle)
    assert tree(tmp_path) == []


def _copy_set(src: Path, dst: Path) -> Path:
    for p in src.rglob("*"):
        if p.is_file():
            target = dst / p.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(p.read_bytes())
    return dst


def test_truncated_parquet_is_reported_and_kept_until_force(tmp_path: Path, small_sets: Path) -> None:
    out = _copy_set(small_sets, tmp_path / "worlds")
    victim = out / "train" / "worlds.parquet"
    victim.write_bytes(victim.read_bytes()[:100])
    before, files = tree(tmp_path), file_digests(tmp_path)
    result = gen("--out", str(out), "--seed", "3", *SMALL)
    assert_clean_failure(result, "corrupt", "--force")
    assert tree(tmp_path) == before and file_digests(tmp_path) == files
    with pytest.raises(CraneError, match="corrupt"):
        load_set(out / "train")
    assert gen("--out", str(out), "--seed", "3", *SMALL, "--force").exit_code == 0
    assert file_digests(out) == file_digests(small_sets)


def test_wrong_schema_version_names_both_versions(tmp_path: Path, small_sets: Path) -> None:
    out = _copy_set(small_sets, tmp_path / "worlds")
    mpath = out / "test" / "manifest.json"
    manifest = json.loads(mpath.read_text())
    manifest["schema_version"] = 99
    mpath.write_text(json.dumps(manifest))
    before, files = tree(tmp_path), file_digests(tmp_path)
    result = gen("--out", str(out), "--seed", "3", *SMALL)
    assert_clean_failure(result, "schema version 99", f"version {SCHEMA_VERSION}")
    assert tree(tmp_path) == before and file_digests(tmp_path) == files


def test_missing_columns_are_corrupt(tmp_path: Path, small_sets: Path) -> None:
    out = _copy_set(small_sets, tmp_path / "worlds")
    tpath = out / "train" / "tasks.parquet"
    pq.write_table(pq.read_table(tpath).drop(["goal_h"]), tpath)
    mpath = out / "train" / "manifest.json"
    manifest = json.loads(mpath.read_text())
    manifest["files"]["tasks.parquet"] = hashlib.sha256(tpath.read_bytes()).hexdigest()
    mpath.write_text(json.dumps(manifest))
    with pytest.raises(CraneError, match="lacks columns goal_h"):
        load_set(out / "train")


def test_a_different_existing_set_needs_force(tmp_path: Path, small_sets: Path) -> None:
    out = _copy_set(small_sets, tmp_path / "worlds")
    files = file_digests(out)
    result = gen("--out", str(out), "--seed", "9", *SMALL)
    assert_clean_failure(result, "different world set", "--force")
    assert file_digests(out) == files
    assert gen("--out", str(out), "--seed", "9", *SMALL, "--force").exit_code == 0
    assert load_set(out / "train").manifest["seed"] == 9
    assert sorted(p.name for p in out.iterdir()) == ["test", "train", "val"]  # no temp leftovers

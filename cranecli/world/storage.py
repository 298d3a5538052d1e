"""A world set on disk: worlds.parquet, tasks.parquet and manifest.json, written whole or not at all.

Later stages read sets only through `load_set`, which checks the schema version, the checksums
recorded in the manifest and the columns, so a stale, edited or half-copied set stops the stage
with one sentence naming the fix instead of training or evaluating on garbage. Nothing written
here holds a wall-clock time, so the same worlds give byte-identical files.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..artifacts import atomic_dir, read_json_object, recover_dir, sha256_file
from ..errors import CraneError
from . import kinematics
from .model import Task, World

SCHEMA_VERSION = 1
WORLDS_FILE = "worlds.parquet"
TASKS_FILE = "tasks.parquet"
MANIFEST_FILE = "manifest.json"
DATA_FILES = (WORLDS_FILE, TASKS_FILE)

_F64 = pa.float64()
_I32 = pa.int32()
WORLDS_SCHEMA = pa.schema(
    [("world_id", _I32), ("obstacle_id", _I32), ("kind", pa.string())]
    + [(name, _F64) for name in ("cx", "cy", "cz", "hx", "hy", "hz",
                                 "dir_x", "dir_y", "length", "speed", "phase")]
)
TASKS_SCHEMA = pa.schema(
    [("world_id", _I32), ("task_id", _I32)]
    + [(f"{end}_{q}", _F64) for end in ("start", "goal") for q in ("theta", "r", "h")]
    + [(f"{end}_{q}", _F64) for end in ("start", "goal") for q in ("x", "y", "z")]
)


@dataclass(eq=False)
class WorldSet:
    """A loaded, validated set of worlds with their tasks."""

    worlds: list[World]
    tasks: list[Task]
    manifest: dict[str, Any]
    path: Path
    _by_world: dict[int, list[Task]] = field(default_factory=dict, repr=False, init=False)

    def __post_init__(self) -> None:
        for t in self.tasks:
            self._by_world.setdefault(t.world_id, []).append(t)

    def tasks_of(self, world_id: int) -> list[Task]:
        """The tasks of one world, in task_id order."""
        return list(self._by_world.get(int(world_id), []))

    def world(self, world_id: int) -> World:
        for w in self.worlds:
            if w.world_id == int(world_id):
                return w
        raise CraneError(f"world {world_id} is not in the world set at {self.path}")

    @property
    def world_ids(self) -> list[int]:
        return [w.world_id for w in self.worlds]

    @property
    def digest(self) -> str:
        return set_digest(self.path)


# --------------------------------------------------------------------------- writing


def worlds_table(worlds: list[World]) -> pa.Table:
    """One row per obstacle; motion columns are zero for static ones."""
    cols: dict[str, list[np.ndarray]] = {name: [] for name in WORLDS_SCHEMA.names}
    for w in worlds:
        n = w.n_obstacles
        cols["world_id"].append(np.full(n, w.world_id, dtype=np.int32))
        cols["obstacle_id"].append(np.arange(n, dtype=np.int32))
        cols["kind"].append(np.where(w.dynamic, "dynamic", "static"))
        for i, name in enumerate(("cx", "cy", "cz")):
            cols[name].append(w.centres[:, i])
        for i, name in enumerate(("hx", "hy", "hz")):
            cols[name].append(w.half_extents[:, i])
        cols["dir_x"].append(w.directions[:, 0])
        cols["dir_y"].append(w.directions[:, 1])
        cols["length"].append(w.lengths)
        cols["speed"].append(w.speeds)
        cols["phase"].append(w.phases)
    return _table(cols, WORLDS_SCHEMA)


def tasks_table(tasks: list[Task]) -> pa.Table:
    """One row per task: joints of start and goal, and the load's bottom-centre positions."""
    start = np.array([t.start for t in tasks], dtype=np.float64).reshape(-1, 3)
    goal = np.array([t.goal for t in tasks], dtype=np.float64).reshape(-1, 3)
    cols: dict[str, Any] = {
        "world_id": np.array([t.world_id for t in tasks], dtype=np.int32),
        "task_id": np.array([t.task_id for t in tasks], dtype=np.int32),
    }
    for end, joints in (("start", start), ("goal", goal)):
        xyz = kinematics.joints_to_cartesian(joints)
        for i, q in enumerate(("theta", "r", "h")):
            cols[f"{end}_{q}"] = joints[:, i]
        for i, q in enumerate(("x", "y", "z")):
            cols[f"{end}_{q}"] = xyz[:, i]
    return _table({k: [v] for k, v in cols.items()}, TASKS_SCHEMA)


def _table(cols: dict[str, list[np.ndarray]], schema: pa.Schema) -> pa.Table:
    arrays = []
    for f in schema:
        parts = cols[f.name]
        arrays.append(pa.array(np.concatenate(parts) if parts else [], type=f.type))
    return pa.Table.from_arrays(arrays, schema=schema)


def _chmod_like_mkdir(path: Path) -> None:
    """mkdtemp makes 0700 folders; a data set is meant to be readable like any folder made by mkdir."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o777 & ~mask)


def write_set(out_dir: str | Path, worlds: list[World], tasks: list[Task],
              manifest_extra: dict[str, Any]) -> dict[str, Any]:
    """Write a whole set into a temp dir and rename it onto out_dir; returns the manifest.

    manifest_extra carries what the writer knows about the set's origin (set name, seed, generator
    and crane config, created_by); this function adds schema version, package version, counts and
    the sha256 of each parquet file.
    """
    out_dir = Path(out_dir)
    with atomic_dir(out_dir) as tmp:
        _chmod_like_mkdir(tmp)
        # No statistics timestamps exist in parquet; fixed options keep the bytes reproducible.
        pq.write_table(worlds_table(worlds), tmp / WORLDS_FILE, compression="zstd")
        pq.write_table(tasks_table(tasks), tmp / TASKS_FILE, compression="zstd")
        manifest = dict(manifest_extra)
        manifest.update({
            "schema_version": SCHEMA_VERSION,
            "package_version": __version__,
            "counts": {
                "worlds": len(worlds),
                "obstacles": int(sum(w.n_obstacles for w in worlds)),
                "dynamic": int(sum(int(w.dynamic.sum()) for w in worlds)),
                "tasks": len(tasks),
            },
            "files": {name: sha256_file(tmp / name) for name in DATA_FILES},
        })
        (tmp / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return manifest


# --------------------------------------------------------------------------- reading


def _corrupt(path: Path, why: str) -> CraneError:
    return CraneError(
        f"world set at {path} is corrupt ({why}): regenerate it with "
        f"`crane gen-worlds --out {path.parent} --force`")


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The manifest of the set at path, checked for presence, JSON and schema version."""
    path = Path(path)
    recover_dir(path)  # a set whose write was killed mid-swap is finished first
    mpath = path / MANIFEST_FILE
    if not path.is_dir() or not mpath.is_file():
        raise CraneError(f"no worlds at {path}: run `crane gen-worlds` first")
    try:
        manifest = read_json_object(mpath)
    except ValueError as e:
        raise _corrupt(path, str(e)) from None
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise CraneError(
            f"world set at {path} has schema version {version}, but crane {__version__} reads "
            f"version {SCHEMA_VERSION}: regenerate it with `crane gen-worlds --out {path.parent} --force`")
    for key, (kind, word) in MANIFEST_FIELDS.items():
        if key in manifest and not isinstance(manifest[key], kind):
            raise _corrupt(path, f"{MANIFEST_FILE}'s {key} is not a JSON {word}")
    files = manifest.get("files") or {}
    if not all(isinstance(v, str) for v in files.values()):
        raise _corrupt(path, f"{MANIFEST_FILE}'s files are not sha256 strings")
    counts = manifest.get("counts") or {}
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in counts.values()):
        raise _corrupt(path, f"{MANIFEST_FILE}'s counts are not non-negative integers")
    return manifest


MANIFEST_FIELDS: dict[str, tuple[type, str]] = {
    "files": (dict, "object"), "counts": (dict, "object"), "generator": (dict, "object"),
    "crane": (dict, "object"), "set": (str, "string")}
MAX_OBSTACLES, MAX_TASKS_PER_WORLD, MAX_WORLDS = 1_000, 10_000, 100_000
TOLERANCE = 1e-6  # metres or radians: what a float round trip may move a value past a bound


def _bad_row(path: Path, name: str, mask: np.ndarray, cols: dict[str, np.ndarray], column: str,
             why: str) -> CraneError:
    i = int(np.flatnonzero(mask)[0])
    key = ", ".join(f"{k} {int(cols[k][i])}" for k in ("world_id", "obstacle_id", "task_id") if k in cols)
    return _corrupt(path, f"{name} row {i} ({key}): {column} is {cols[column][i]!r}, {why}")


def _check_worlds(path: Path, d: dict[str, np.ndarray], manifest: dict[str, Any]) -> None:
    """Values a site can have: finite numbers, positive sizes, obstacles on the site, sane counts."""
    gen = manifest.get("generator") or {}
    crane = manifest.get("crane") or {}
    site = float(gen.get("site_radius", 45.0)) if isinstance(gen.get("site_radius"), (int, float)) else 45.0
    jib = float(crane.get("jib_height", 50.0)) if isinstance(crane.get("jib_height"), (int, float)) else 50.0
    numeric = ("cx", "cy", "cz", "hx", "hy", "hz", "dir_x", "dir_y", "length", "speed", "phase")
    for col in numeric:
        bad = ~np.isfinite(d[col])
        if bad.any():
            raise _bad_row(path, WORLDS_FILE, bad, d, col, "not a finite number")
    rules = [("hx", d["hx"] <= 0, "a half size must be positive"),
             ("hy", d["hy"] <= 0, "a half size must be positive"),
             ("hz", d["hz"] <= 0, "a half size must be positive"),
             ("length", d["length"] < 0, "a path length must be >= 0"),
             ("speed", d["speed"] < 0, "a speed must be >= 0"),
             ("phase", (d["phase"] < 0) | (d["phase"] > 1), "a phase must lie in [0, 1]"),
             ("dir_x", np.hypot(d["dir_x"], d["dir_y"]) > 1 + TOLERANCE, "the direction must be a unit vector"),
             ("cx", np.hypot(d["cx"], d["cy"]) > site + TOLERANCE,
              f"the obstacle lies outside the site (radius {site:g} m)"),
             ("cz", d["cz"] - d["hz"] < -TOLERANCE, "the obstacle must stand on the ground (cz >= hz)"),
             ("cz", d["cz"] + d["hz"] > jib + TOLERANCE, f"the obstacle reaches above the jib ({jib:g} m)"),
             ("world_id", d["world_id"] < 0, "world ids must be >= 0"),
             ("obstacle_id", d["obstacle_id"] < 0, "obstacle ids must be >= 0")]
    for col, bad, why in rules:
        if bad.any():
            raise _bad_row(path, WORLDS_FILE, bad, d, col, why)
    keys = d["world_id"].astype(np.int64) * (1 << 32) + d["obstacle_id"]
    _, first, counts = np.unique(keys, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = np.zeros(len(keys), bool)
        dup[first[counts > 1][0]] = True
        raise _bad_row(path, WORLDS_FILE, dup, d, "obstacle_id", "it appears twice in its world")
    ids, per_world = np.unique(d["world_id"], return_counts=True)
    if len(ids) > MAX_WORLDS or (per_world > MAX_OBSTACLES).any():
        raise _corrupt(path, f"{WORLDS_FILE} holds {len(ids)} worlds with up to {per_world.max()} obstacles, "
                             f"more than the {MAX_WORLDS} worlds of {MAX_OBSTACLES} obstacles a set may hold")


def _check_tasks(path: Path, d: dict[str, np.ndarray], manifest: dict[str, Any]) -> None:
    """Values a lift can have: finite joints inside the crane's limits, one id per lift."""
    from .config import CraneConfig

    limits = CraneConfig()
    crane = manifest.get("crane") or {}
    bounds = {}
    for q, key, default in (("theta", "slew_range", limits.slew_range), ("r", "trolley_range", limits.trolley_range),
                            ("h", "hoist_range", limits.hoist_range)):
        rec = crane.get(key)
        ok = isinstance(rec, list) and len(rec) == 2 and all(isinstance(v, (int, float)) for v in rec)
        bounds[q] = tuple(rec) if ok else default
    for end in ("start", "goal"):
        for q in ("theta", "r", "h", "x", "y", "z"):
            col = f"{end}_{q}"
            bad = ~np.isfinite(d[col])
            if bad.any():
                raise _bad_row(path, TASKS_FILE, bad, d, col, "not a finite number")
        for q, (lo, hi) in bounds.items():
            col = f"{end}_{q}"
            bad = (d[col] < lo - TOLERANCE) | (d[col] > hi + TOLERANCE)
            if bad.any():
                raise _bad_row(path, TASKS_FILE, bad, d, col, f"outside the crane's reach [{lo:g}, {hi:g}]")
    keys = d["world_id"].astype(np.int64) * (1 << 32) + d["task_id"]
    _, first, counts = np.unique(keys, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup = np.zeros(len(keys), bool)
        dup[first[counts > 1][0]] = True
        raise _bad_row(path, TASKS_FILE, dup, d, "task_id", "it appears twice in its world")
    bad = d["task_id"] < 0
    if bad.any():
        raise _bad_row(path, TASKS_FILE, bad, d, "task_id", "task ids must be >= 0")
    _, per_world = np.unique(d["world_id"], return_counts=True)
    if len(per_world) and per_world.max() > MAX_TASKS_PER_WORLD:
        raise _corrupt(path, f"{TASKS_FILE} holds {per_world.max()} lifts in one world, more than "
                             f"the {MAX_TASKS_PER_WORLD} a set may hold")


def _read_table(path: Path, name: str, manifest: dict[str, Any], schema: pa.Schema) -> pa.Table:
    """Check the recorded sha256, read the parquet file and cast it to the expected columns."""
    fpath = path / name
    if not fpath.is_file():
        raise _corrupt(path, f"{name} is missing")
    recorded = (manifest.get("files") or {}).get(name)
    if recorded != sha256_file(fpath):
        raise _corrupt(path, f"{name} does not match the sha256 in {MANIFEST_FILE}")
    try:
        table = pq.read_table(fpath)
    except Exception as e:  # pyarrow raises several types for unreadable files
        raise _corrupt(path, f"{name} is not readable parquet: {e}") from None
    missing = [n for n in schema.names if n not in table.column_names]
    if missing:
        raise _corrupt(path, f"{name} lacks columns {', '.join(missing)}")
    try:
        return table.select(schema.names).cast(schema)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, TypeError) as e:
        raise _corrupt(path, f"{name} has columns of the wrong type: {e}") from None


def _worlds_from_table(path: Path, table: pa.Table, manifest: dict[str, Any] | None = None) -> list[World]:
    """Rebuild World objects; rows are grouped by world_id and ordered by obstacle_id."""
    d = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    kinds = d["kind"]
    if not np.isin(kinds, ["static", "dynamic"]).all():
        raise _corrupt(path, f"{WORLDS_FILE} has obstacle kinds other than static and dynamic")
    _check_worlds(path, d, manifest or {})
    order = np.lexsort((d["obstacle_id"], d["world_id"]))
    d = {k: v[order] for k, v in d.items()}
    worlds = []
    for wid in np.unique(d["world_id"]):
        m = d["world_id"] == wid
        worlds.append(World(
            world_id=int(wid),
            centres=np.column_stack([d["cx"][m], d["cy"][m], d["cz"][m]]).astype(np.float64),
            half_extents=np.column_stack([d["hx"][m], d["hy"][m], d["hz"][m]]).astype(np.float64),
            dynamic=(d["kind"][m] == "dynamic"),
            directions=np.column_stack([d["dir_x"][m], d["dir_y"][m]]).astype(np.float64),
            lengths=d["length"][m].astype(np.float64),
            speeds=d["speed"][m].astype(np.float64),
            phases=d["phase"][m].astype(np.float64),
        ))
    return worlds


def _tasks_from_table(table: pa.Table, path: Path | None = None,
                      manifest: dict[str, Any] | None = None) -> list[Task]:
    d = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    if path is not None:
        _check_tasks(path, d, manifest or {})
    order = np.lexsort((d["task_id"], d["world_id"]))
    start = np.column_stack([d["start_theta"], d["start_r"], d["start_h"]])[order]
    goal = np.column_stack([d["goal_theta"], d["goal_r"], d["goal_h"]])[order]
    return [Task(int(w), int(t), s.copy(), g.copy())
            for w, t, s, g in zip(d["world_id"][order], d["task_id"][order], start, goal)]


def load_set(path: str | Path) -> WorldSet:
    """Read and validate a world set; every problem becomes one CraneError sentence."""
    path = Path(path)
    manifest = read_manifest(path)
    worlds = _worlds_from_table(path, _read_table(path, WORLDS_FILE, manifest, WORLDS_SCHEMA), manifest)
    tasks = _tasks_from_table(_read_table(path, TASKS_FILE, manifest, TASKS_SCHEMA), path, manifest)
    counts = manifest.get("counts") or {}
    if counts.get("worlds") != len(worlds) or counts.get("tasks") != len(tasks):
        raise _corrupt(path, f"its files hold {len(worlds)} worlds and {len(tasks)} tasks, "
                             f"not the {counts.get('worlds')} and {counts.get('tasks')} of {MANIFEST_FILE}")
    known = {w.world_id for w in worlds}
    stray = sorted({t.world_id for t in tasks} - known)
    if stray:
        raise _corrupt(path, f"{TASKS_FILE} names worlds {stray} that {WORLDS_FILE} lacks")
    return WorldSet(worlds=worlds, tasks=tasks, manifest=manifest, path=path)


def set_digest(path: str | Path) -> str:
    """A short combined sha256 of the set's files, for later stages to record what they read."""
    path = Path(path)
    h = hashlib.sha256()
    for name in (MANIFEST_FILE, *DATA_FILES):
        fpath = path / name
        if not fpath.is_file():
            raise CraneError(f"no worlds at {path}: run `crane gen-worlds` first")
        h.update(name.encode() + b"\0" + sha256_file(fpath).encode() + b"\n")
    return h.hexdigest()[:16]

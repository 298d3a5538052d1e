"""`crane gen-worlds`: draw the training and held-out test sites with their lifting tasks.

Writes OUT/train (world ids 0..train-1), OUT/test (ids after the training ones) and OUT/val (ids
after the test ones), each as worlds.parquet, tasks.parquet and manifest.json. The same options give
byte-identical files. Each split draws from a random stream of its own keyed by (seed, split,
world id), so adding the validation split left train/ and test/ of every seed as they were: val/ is
for choosing (epochs, options) during training, test/ is read only by `crane eval`.
An existing set is only replaced when it was made with the same settings (regenerating it is
then a no-op in content) or with --force, so a trained run never silently loses its worlds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from ..artifacts import ensure_writable_dir, folder_lock
from ..errors import CraneError
from ..world.config import CraneConfig, WorldGenConfig, to_dict
from ..world.generate import GENERATOR_CONSTANTS, generate_set
from ..world.model import Task, World
from ..world.storage import MANIFEST_FILE, load_set, write_set
from .console import console, note, user_errors

# Which random stream each set draws from: the test set never shares draws with training.
SET_STREAMS = {"train": 0, "test": 1, "val": 2}
SPLITS = ("train", "test", "val")
# Manifest keys that say whether an existing set is the one these options would write.
# (The schema version is checked by load_set itself.)
IDENTITY_KEYS = ("set", "seed", "stream", "first_world_id", "n_worlds", "tasks_per_world",
                 "generator", "crane", "generator_constants")


# What one set may hold: drawing a site takes about 0.1 s, so 10000 sites are some 20 minutes.
MAX_WORLDS, MAX_TASKS = 10_000, 1_000
SECONDS_PER_WORLD = 0.1


def _check_counts(seed: int, train: int, test: int, val: int, tasks: int) -> None:
    for name, value in (("--train", train), ("--test", test), ("--val", val), ("--tasks", tasks)):
        if value < 1:
            raise CraneError(f"{name} must be at least 1 (got {value})")
        limit = MAX_TASKS if name == "--tasks" else MAX_WORLDS
        if value > limit:
            hours = value * SECONDS_PER_WORLD / 3600 if name != "--tasks" else None
            raise CraneError(f"{name} {value} is more than the {limit} a set may hold"
                             + (f" (drawing them would take about {hours:.0f} hours)" if hours else "")
                             + f": pass {name} {limit} or fewer")
    if seed < 0:
        raise CraneError(f"--seed must be a non-negative integer (got {seed})")


def _parse_splits(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in SPLITS]
    if not names or bad:
        raise CraneError(f"--splits takes a comma-separated subset of {', '.join(SPLITS)} "
                         f"(got {text!r})")
    return names


def _set_manifest(name: str, seed: int, first_id: int, n_worlds: int, n_tasks: int,
                  cfg: WorldGenConfig, crane: CraneConfig, command: str) -> dict[str, Any]:
    """What the writer records about a set's origin (write_set adds versions, counts, sha256)."""
    return {
        "set": name,
        "seed": seed,
        "stream": SET_STREAMS[name],
        "first_world_id": first_id,
        "tasks_per_world": n_tasks,
        "generator": to_dict(cfg),
        "crane": to_dict(crane),
        "generator_constants": dict(GENERATOR_CONSTANTS),
        "created_by": command,
        "n_worlds": n_worlds,
    }


def _check_existing(target: Path, wanted: dict[str, Any], force: bool) -> None:
    """Refuse to overwrite a corrupt, foreign or differently made set unless --force says so."""
    if force or not target.exists():
        return
    if target.is_dir() and not any(target.iterdir()):
        return
    if not (target / MANIFEST_FILE).is_file():
        raise CraneError(f"{target} exists but holds no world set: choose another --out or pass "
                         "--force to replace it")
    existing = load_set(target).manifest  # a corrupt set raises its own one-sentence error
    if any(existing.get(k) != wanted.get(k) for k in IDENTITY_KEYS):
        raise CraneError(
            f"{target} already holds a different world set (seed {existing.get('seed')}, "
            f"{(existing.get('counts') or {}).get('worlds')} worlds): pass --force to replace it "
            "or choose another --out")


def _summary(rows: list[tuple[str, list[World], list[Task], Path]]) -> Table:
    table = Table(title="world sets written")
    for col in ("set", "worlds", "obstacles", "dynamic", "tasks", "path"):
        table.add_column(col, justify="right" if col not in ("set", "path") else "left")
    for name, worlds, tasks, path in rows:
        table.add_row(name, str(len(worlds)), str(sum(w.n_obstacles for w in worlds)),
                      str(sum(int(w.dynamic.sum()) for w in worlds)), str(len(tasks)), str(path))
    return table


@user_errors
def gen_worlds(
    out: Annotated[Path, typer.Option(
        help="Folder for the sets: the training sites go to OUT/train, the held-out test sites to OUT/test.")
    ] = Path("data/worlds"),
    seed: Annotated[int, typer.Option(
        help="Seed of the site generator; the same seed and counts give byte-identical files.")] = 0,
    train: Annotated[int, typer.Option(
        help="Number of training sites (paper: 20), each with 12 static and 6 moving obstacles.")] = 20,
    test: Annotated[int, typer.Option(
        help="Number of held-out test sites (paper: 6); their world ids follow the training ones. "
             "Read only by `crane eval`.")] = 6,
    val: Annotated[int, typer.Option(
        help="Number of validation sites; their world ids follow the test ones. `crane train` "
             "evaluates each epoch and picks best/ on them, never on the test sites.")] = 6,
    tasks: Annotated[int, typer.Option(
        help="Lifting tasks (start and goal load positions) drawn per site (paper: 10).")] = 10,
    splits: Annotated[str, typer.Option(
        help="Which splits to write, comma-separated (e.g. `test` for a generalisation-suite set: "
             "the same test sites `--seed` gives with every split).")] = "train,test,val",
    force: Annotated[bool, typer.Option(
        "--force", help="Replace existing sets at OUT even if they are corrupt or were made with other settings.")
    ] = False,
) -> None:
    """Draw random construction sites (static buildings, moving trucks) and lifting tasks in them."""
    _check_counts(seed, train, test, val, tasks)
    wanted = _parse_splits(splits)
    cfg, crane = WorldGenConfig(), CraneConfig()
    # train/ and test/ do not depend on --val: their manifests (and so their digests) name only
    # the options that made them, as they did before the validation split existed.
    base = f"crane gen-worlds --seed {seed} --train {train} --test {test} --tasks {tasks}"
    commands = {"train": base, "test": base, "val": f"{base} --val {val}"}
    plan = [p for p in (("train", 0, train), ("test", train, test), ("val", train + test, val))
            if p[0] in wanted]
    manifests = {name: _set_manifest(name, seed, first, n, tasks, cfg, crane, commands[name])
                 for name, first, n in plan}
    for name, _, _ in plan:
        _check_existing(out / name, manifests[name], force)
    ensure_writable_dir(out)
    with folder_lock(out, "crane gen-worlds") as lock:
        if lock.stale:
            note(f"took over a stale lock: {lock.stale}")
        _generate(out, plan, manifests, seed, tasks, cfg, crane)


def _generate(out: Path, plan: list, manifests: dict, seed: int, tasks: int, cfg: WorldGenConfig,
              crane: CraneConfig) -> None:
    generated: dict[str, tuple[list[World], list[Task]]] = {}
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())
    with Progress(*columns, console=console) as progress:
        bar = progress.add_task("drawing sites", total=sum(n for _, _, n in plan))
        for name, first, n in plan:
            progress.update(bar, description=f"drawing {name} sites")
            generated[name] = generate_set(n, tasks, seed, cfg, crane, first_world_id=first,
                                           stream=SET_STREAMS[name],
                                           on_world=lambda _w: progress.advance(bar))
    # Written only after every world was drawn, each set atomically: no half set on any failure.
    rows = []
    for name, _, _ in plan:
        worlds, set_tasks = generated[name]
        write_set(out / name, worlds, set_tasks, manifests[name])
        rows.append((name, worlds, set_tasks, out / name))
    console.print(_summary(rows))

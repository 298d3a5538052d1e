"""`crane bench`: throughput of the simulator (and, once trained, of the learner)."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from .console import console, user_errors


@user_errors
def bench(
    worlds: Path = typer.Option(None, help="World set to time in (default: a world generated from seed 0)."),
    steps: int = typer.Option(1500, min=10, help="Environment steps per repeat."),
    repeats: int = typer.Option(3, min=1, help="Repeats; medians are reported."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
    learn: bool = typer.Option(True, help="Also time policy decisions and training updates (default profile)."),
) -> None:
    """Time env steps (full 128 x 16 lidar, 18 obstacles), lidar scans and clearance checks on one
    core; policy decision time (batch 1, one thread), training update time (default profile) and
    replay bytes per stored step."""
    from ..throughput import bench_env, bench_learn, pin_one_core, restore_cores

    cores = pin_one_core()  # env and decision figures are per core
    res = bench_env(str(worlds) if worlds else None, steps=steps, repeats=repeats)
    if learn:
        res.update(bench_learn(repeats=repeats, pinned=lambda: restore_cores(cores)))
    if as_json:
        print(json.dumps(res, sort_keys=True))
        return
    table = Table(title="crane bench (medians, one core)")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for k, v in res.items():
        table.add_row(k, f"{v:.3f}")
    console.print(table)

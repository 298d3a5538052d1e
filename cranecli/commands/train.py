"""`crane train` (placeholder until its issue lands)."""

from __future__ import annotations

from ._common import err_console
import typer


def train() -> None:
    """Not built yet."""
    err_console.print("crane train: not built yet")
    raise typer.Exit(2)

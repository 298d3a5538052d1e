"""`crane compare` (placeholder until its issue lands)."""

from __future__ import annotations

from ._common import err_console
import typer


def compare() -> None:
    """Not built yet."""
    err_console.print("crane compare: not built yet")
    raise typer.Exit(2)

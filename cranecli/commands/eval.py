"""`crane eval` (placeholder until its issue lands)."""

from __future__ import annotations

import typer

from ._common import err_console


def eval_() -> None:
    """Not built yet."""
    err_console.print("crane eval: not built yet")
    raise typer.Exit(2)

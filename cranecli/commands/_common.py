"""What every command shares: turning a CraneError into one red sentence and exit code 1."""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

import typer
from rich.console import Console

from ..errors import CraneError

console = Console()
err_console = Console(stderr=True)
F = TypeVar("F", bound=Callable)


def user_errors(fn: F) -> F:
    """Wrap a command so a CraneError prints one sentence on stderr and exits 1, no traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except CraneError as e:
            err_console.print(f"[red]error:[/red] {e}", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None

    return wrapper  # type: ignore[return-value]

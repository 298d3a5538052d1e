"""The commands' console: their output, notes, and a CraneError (or an interrupt) as one red sentence."""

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
    """Wrap a command so a CraneError prints one sentence on stderr and exits 1, no traceback;
    an interrupt (SIGINT, or SIGTERM turned into one by `cli.main`) exits 130 the same way."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except CraneError as e:
            say(str(e))
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            say("interrupted: every artifact written before is intact and no half-written one is "
                "left in its place (a training run continues with --resume)")
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def say(message: str) -> None:
    """One red sentence on stderr; markup=False because messages quote paths and values verbatim."""
    err_console.print("[red]error:[/red] ", end="", highlight=False)
    err_console.print(message, markup=False, highlight=False, soft_wrap=True)


def note(message: str) -> None:
    console.print("[yellow]note:[/yellow] ", end="", highlight=False)
    console.print(message, markup=False, highlight=False, soft_wrap=True)

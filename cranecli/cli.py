"""The `crane` command: one Typer app, one thin module per subcommand in `commands/`."""

from __future__ import annotations

import signal

import typer

from .commands import bench, compare, eval as eval_cmd, gen_worlds, train

app = typer.Typer(
    name="crane",
    help="Deep-RL lifting path planning for tower cranes: gen-worlds -> train -> eval -> compare.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("gen-worlds")(gen_worlds.gen_worlds)
app.command("train")(train.train)
app.command("eval")(eval_cmd.eval_)
app.command("compare")(compare.compare)
app.command("bench")(bench.bench)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main() -> None:
    # SIGTERM (a job scheduler's stop) takes the path of Ctrl-C: one sentence, temp files removed.
    signal.signal(signal.SIGTERM, _interrupt)
    app()


if __name__ == "__main__":
    main()

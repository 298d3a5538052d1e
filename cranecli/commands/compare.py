"""`crane compare`: Table 1 (seeds of one configuration pooled, success with intervals over lifts,
paired tests over lifts, other metrics over the trials every run solved) and the paper's figures,
from evaluated runs. Logic: evaluation/report.py and evaluation/stats.py.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, List, Optional

import typer
from rich import box
from rich.table import Table

from ..artifacts import EVAL_NAMES, folder_lock, recover_dir
from ..errors import CraneError
from .console import console, note, user_errors

WIDTH = 80  # the console table and its note fit a standard terminal; table.md has every column


@user_errors
def compare(
    runs: Annotated[Optional[List[Path]], typer.Argument(
        help="Evaluated run folders (runs/NAME with eval/ from `crane eval`), or evaluation folders "
             "(runs/NAME/eval-shield, runs/NAME/suite). Runs whose configs differ only in the seed "
             "are pooled into one row; the first row is the reference of the paired tests.",
        show_default=False)] = None,
    eval_name: Annotated[str, typer.Option(
        "--eval", help="Which evaluation of each run folder to read: eval (the paper's protocol), "
                       "eval-shield, suite (the generalisation suite) or suite-shield.")] = "eval",
    out: Annotated[Optional[Path], typer.Option(
        help="Report folder for table.md, table.csv and figures/ (default reports/<A>-vs-<B>...). "
             "Only a folder that holds a crane report is replaced.")
    ] = None,
    worlds: Annotated[Optional[Path], typer.Option(
        help="World set to draw obstacles from in the path figure (default: the one the runs "
             "were evaluated on, as recorded in their summary.json).")] = None,
    pool: Annotated[bool, typer.Option(
        help="Pool runs that differ only in the seed into one row (--no-pool: a row per run).")] = True,
) -> None:
    """Compare evaluated methods on the same trials: the paper's Table 1 and Figs. 5, 6 and 8-9."""
    from ..evaluation.report import load_run_eval, write_report

    if not runs:
        raise CraneError("give the evaluated runs to compare: `crane compare runs/A runs/B`")
    if eval_name not in EVAL_NAMES:
        raise CraneError(f"--eval must be one of {', '.join(EVAL_NAMES)} (got {eval_name!r})")
    for r in runs:  # an evaluation whose write was killed mid-swap is finished first
        for folder in (r, r / eval_name):
            recover_dir(folder)
    loaded = [load_run_eval(r, eval_name) for r in runs]
    out = out or Path("reports") / "-vs-".join(r.label.replace("/", "-") for r in loaded)
    # One compare at a time writes beside --out (the lock lives in its parent, which outlives it).
    with folder_lock(out.parent if str(out.parent) else Path("."), "crane compare") as lock:
        if lock.stale:
            note(f"took over a stale lock: {lock.stale}")
        report = write_report(loaded, out, worlds, pool)
    _print_headline(report)
    for why in report.skipped:
        console.print(f"[yellow]skipped[/yellow] {why}")


def _print_headline(report) -> None:
    """The headline columns in at most WIDTH characters, then where every column is."""
    from ..evaluation.report import CONSOLE_HEADINGS, console_rows

    rows = console_rows(report.table)
    width = min(console.width, WIDTH)
    # Each figure column as wide as its widest cell, one space between columns; the run names get
    # the rest, folded if longer.
    cols = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(CONSOLE_HEADINGS)]
    cols[0] = max(8, min(cols[0], width - sum(cols[1:]) - len(cols) + 1))
    table = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, padding=0,
                  title=f"crane compare: {len(rows)} rows")
    for heading, w in zip(CONSOLE_HEADINGS, cols):
        table.add_column(heading, justify="left" if heading == "run" else "right", width=w,
                         no_wrap=heading != "run", overflow="fold")
    for row in rows:
        table.add_row(*row)
    console.print(table, width=width)
    first = report.table["run"].iloc[0]
    console.print(f"95% intervals over lifts (and seeds); vs 1st: paired over lifts against {first}; "
                  f"p: signed-rank; drives: drive events, mean over the {report.n_common} trials every "
                  "run solved.", width=width, markup=False, highlight=False)
    console.print(f"Every column: {report.out_dir / 'table.md'} (and table.csv, "
                  + ", ".join(report.figures) + ")", width=width, markup=False, highlight=False)

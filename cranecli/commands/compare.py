"""`crane compare`: Table 1 (success with Wilson intervals and McNemar tests, other metrics over the
trials every method solved) and the paper's figures, from evaluated runs. Logic: evaluation/report.py.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, List, Optional

import typer
from rich.table import Table

from ..errors import CraneError
from ._common import console, user_errors


@user_errors
def compare(
    runs: Annotated[Optional[List[Path]], typer.Argument(
        help="Evaluated run folders (runs/NAME with eval/ from `crane eval`); the first is the "
             "reference of the paired McNemar tests.", show_default=False)] = None,
    out: Annotated[Optional[Path], typer.Option(
        help="Report folder for table.md, table.csv and figures/ (default reports/<A>-vs-<B>...).")
    ] = None,
    worlds: Annotated[Optional[Path], typer.Option(
        help="World set to draw obstacles from in the path figure (default: the one the runs "
             "were evaluated on, as recorded in their summary.json).")] = None,
) -> None:
    """Compare evaluated methods on the same trials: the paper's Table 1 and Figs. 5, 6 and 8-9."""
    from ..evaluation.report import HEADINGS, format_rows, load_run_eval, write_report

    if not runs:
        raise CraneError("give the evaluated runs to compare: `crane compare runs/A runs/B`")
    loaded = [load_run_eval(r) for r in runs]
    out = out or Path("reports") / "-vs-".join(r.label.replace("/", "-") for r in loaded)
    report = write_report(loaded, out, worlds)
    table = Table(title=f"crane compare: {report.n_common} trials solved by every method")
    for col in HEADINGS:
        table.add_column(col, justify="left" if col in ("run", "method") else "right")
    for row in format_rows(report.table):
        table.add_row(*row)
    console.print(table)
    console.print(f"success over all trials; the other means over the {report.n_common} commonly "
                  f"solved trials (the paper's fairness rule); McNemar against {loaded[0].label}. "
                  f"Written to {report.out_dir}: table.md, table.csv, " + ", ".join(report.figures))
    for why in report.skipped:
        console.print(f"[yellow]skipped[/yellow] {why}")

"""`crane eval`: the paper's Monte Carlo protocol for a trained policy or a reference planner.

Test worlds x 10 tasks x 10 repeats (600 trials on the paper's set); the repeats differ in the
moving obstacles' starting phases and the lidar noise seed, the same for every method. Writes
RUN/eval/trials.parquet, paths.parquet and summary.json. The logic lives in cranecli.evaluation.
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                           TimeRemainingColumn)
from rich.table import Table

from ..errors import CraneError
from ._common import console, user_errors


@user_errors
def eval_(
    policy: Annotated[Optional[Path], typer.Option(
        help="Run folder of a trained policy (runs/NAME, written by `crane train`); results go to "
             "runs/NAME/eval.")] = None,
    planner: Annotated[Optional[str], typer.Option(
        help="Evaluate a built-in planner instead of a policy: `grid`, the full-knowledge "
             "joint-space grid search (an extra reference row that bounds the path length).")] = None,
    run_name: Annotated[Optional[Path], typer.Option(
        help="Run folder for a --planner's results (default runs/<planner>).")] = None,
    worlds: Annotated[Path, typer.Option(
        help="Held-out test sites written by `crane gen-worlds` (paper: 6 worlds x 10 lifts).")
    ] = Path("data/worlds/test"),
    trials: Annotated[Optional[int], typer.Option(
        help="Trials to run: a prefix of the protocol in repeat-major order (the first "
             "worlds x tasks trials are repeat 0 of every lift). Default: the whole protocol, "
             "600 on the paper's set.")] = None,
    workers: Annotated[Optional[int], typer.Option(
        help="Parallel episodes (one simulator per worker). Default: the number of CPU cores.")] = None,
    backend: Annotated[str, typer.Option(
        help="Where the trials run: `local` (a process pool on this machine) or `ray` "
             "(Ray tasks; needs Ray: `pip install ray`, crane's `ray` extra).")] = "local",
    address: Annotated[Optional[str], typer.Option(
        help="Ray cluster address for --backend ray (default: start a local Ray with --workers CPUs).")
    ] = None,
    seed: Annotated[int, typer.Option(
        help="Protocol seed: with it, each trial's obstacle phases and lidar noise depend only on "
             "(world, task, repeat), so every method meets the same situations.")] = 0,
    lidar_noise: Annotated[float, typer.Option(
        help="Standard deviation of the lidar range noise in metres, the same for every method.")] = 0.0,
    shield: Annotated[Optional[float], typer.Option(
        help="Beyond the paper: put the lidar safety shield in front of the --policy, keeping this "
             "many metres beyond the 0.5 m safety distance (0.5 is a good start). Each step takes "
             "the policy's best candidate action that its own scan predicts stays clear. Results go "
             "to runs/NAME/eval-shield (compare that folder like a run).", min=0.0)] = None,
) -> None:
    """Run the Monte Carlo evaluation protocol and record every trial and every step of its path."""
    from ..evaluation.report import wilson_interval
    from ..evaluation.runner import (EvalRequest, PolicyFactory, execute, prepare,
                                     reference_planner_factory)

    if (policy is None) == (planner is None):
        raise CraneError("give either --policy runs/NAME (a trained run) or --planner grid, not "
                         + ("both" if policy is not None else "neither"))
    if policy is not None:
        if run_name is not None:
            raise CraneError("--run-name is for --planner; a policy's results go to its own run folder")
        run_dir, factory = policy, PolicyFactory(str(policy), shield)
    else:
        if shield is not None:
            raise CraneError("--shield is for a learned --policy; the grid planner knows the site")
        factory = reference_planner_factory(planner)
        run_dir = run_name or Path("runs") / planner
    request = EvalRequest(
        factory=factory, worlds=worlds, out_dir=run_dir / ("eval" if shield is None else "eval-shield"),
        run_dir=run_dir, seed=seed,
        trials=trials, workers=workers if workers is not None else (os.cpu_count() or 1),
        backend=backend, address=address, lidar_noise=lidar_noise,
        command="crane " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    plan = prepare(request)
    if len(plan.trials) % plan.per_repeat:
        console.print(f"[yellow]note:[/yellow] {len(plan.trials)} trials is not a whole number of "
                      f"repeats of the {plan.per_repeat} lifts: some lifts get one repeat more")
    successes = [0]

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("success {task.fields[rate]}"), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console) as progress:
        bar = progress.add_task(f"{plan.planner.name} on {worlds}", total=len(plan.trials), rate="-")

        def advance(result) -> None:
            successes[0] += bool(result.row["success"])
            done = progress.tasks[0].completed + 1
            progress.update(bar, advance=1, rate=f"{successes[0] / done:.0%}")

        summary = execute(plan, advance)
    res = summary["results"]
    lo, hi = wilson_interval(res["successes"], res["trials"])
    table = Table(title=f"crane eval: {plan.planner.name} ({res['trials']} trials, seed {seed})")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("success rate (95% CI)", f"{res['success_rate']:.1%} [{lo:.1%}, {hi:.1%}]")
    for outcome, count in res["outcomes"].items():
        table.add_row(f"  {outcome}", str(count))
    for key, label in (("path_length", "path length (m)"), ("switches", "operation switches"),
                       ("steps", "steps"), ("energy", "energy"), ("min_clearance", "min clearance (m)")):
        v = res["mean_over_successes"][key]
        table.add_row(f"{label}, mean of solved", "-" if v is None else f"{v:.2f}")
    table.add_row("decision time (ms, mean / p99)",
                  f"{res['decision_ms_mean']:.3f} / {res['decision_ms_p99']:.3f}")
    table.add_row("planning time per trial (ms)", f"{res['planning_ms_mean']:.1f}")
    table.add_row("wall time (s)", f"{summary['execution']['wall_s']:.1f}")
    table.add_row("written to", str(request.out_dir))
    console.print(table)

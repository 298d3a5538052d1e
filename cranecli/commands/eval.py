"""`crane eval`: the paper's Monte Carlo protocol for a trained policy or a reference planner.

Test worlds x 10 tasks x 10 repeats (600 trials on the paper's set); the repeats differ in the
moving obstacles' starting phases and the lidar noise seed, the same for every method. Writes
RUN/eval/trials.parquet, paths.parquet and summary.json; with --suite, one such folder per world set
under RUN/suite/. The logic lives in cranecli.evaluation.
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path
from typing import Annotated, List, Optional

import typer
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                           TimeRemainingColumn)
from rich.table import Table

from ..artifacts import eval_folder_name, folder_lock
from ..errors import CraneError
from .console import console, note, user_errors


# The generalisation suite spends its trials on distinct lifts: the repeats of a lift nearly always
# end alike: for a fixed budget of trials, one repeat of many lifts gives the tightest interval
# (600 lifts x 1: about 0.06 wide against 0.17 for 60 x 10; docs/experiments.md, "Statistics").
SUITE_REPEATS = 1


@user_errors
def eval_(
    policy: Annotated[Optional[List[Path]], typer.Option(
        help="Run folder of a trained policy (runs/NAME, written by `crane train`); results go to "
             "runs/NAME/eval. Repeat it to evaluate several runs (e.g. the seeds of one "
             "configuration) one after another.")] = None,
    planner: Annotated[Optional[str], typer.Option(
        help="Evaluate another planner instead of a policy: `grid`, the full-knowledge joint-space "
             "grid search (an extra reference row that bounds the path length), or your own as "
             "`module:factory`, a callable returning an object with `name`, `action_mode`, "
             "`reset(env, obs)` and `act(obs)` (examples/sb3_td3.py; the module is imported from "
             "the current folder or sys.path).")] = None,
    run_name: Annotated[Optional[Path], typer.Option(
        help="Run folder for a --planner's results (default runs/<planner>, runs/<factory> for "
             "module:factory).")] = None,
    worlds: Annotated[Path, typer.Option(
        help="Held-out test sites written by `crane gen-worlds` (paper: 6 worlds x 10 lifts).")
    ] = Path("data/worlds/test"),
    suite: Annotated[Optional[Path], typer.Option(
        help="Instead of --worlds: the generalisation suite, a folder of world sets (every folder "
             "under it holding a manifest.json, e.g. data/suite). Each set is evaluated into "
             "runs/NAME/suite/<its path under the suite>, with --repeats 1 by default.")] = None,
    trials: Annotated[Optional[int], typer.Option(
        help="Trials to run: a prefix of the protocol in repeat-major order (the first "
             "worlds x tasks trials are repeat 0 of every lift). Default: the whole protocol, "
             "600 on the paper's set.")] = None,
    repeats: Annotated[Optional[int], typer.Option(
        help="Repeats of each lift in the protocol (paper: 10; the suite's default: 1).", min=1)] = None,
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
             "to runs/NAME/eval-shield (suite-shield with --suite; compare that folder like a run).",
        min=0.0)] = None,
    landing: Annotated[Optional[bool], typer.Option(
        "--landing/--no-landing",
        help="Cut each move of the --policy toward the goal where it reaches the goal's coordinate "
             "(on), or take the actor's speeds as they are (off). Default: as the policy was trained "
             "(hybrid-td3 runs of every profile land; td3 and runs trained before the option do not; discrete "
             "actions are fixed steps). The choice is part of the "
             "evaluation's identity and recorded in summary.json (policy.decision).",
        show_default=False)] = None,
    commit_moves: Annotated[Optional[int], typer.Option(
        help="Commitment of a --policy of several members (policy_members above 1): keep the previous "
             "decision's operation unless every member's critic gains by the switch (and the held move does not "
             "reach the goal's coordinate of its joint), the held move as executed does not bring its joint "
             "closer to that coordinate, or the scan predicts it comes within the safety "
             "distance plus the run's commit_margin (1 m by default) of an obstacle over the next this many "
             "moves; 0 turns it off. Default: as the policy was trained. Part of the "
             "evaluation's identity (summary.json's policy.decision).",
        min=0, max=1000, show_default=False)] = None,
    commit_rule: Annotated[Optional[str], typer.Option(
        help="Which switches the commitment of a --policy of several members holds back: `vote` (the above) or "
             "`finish` (the default profile's since 2026-12-25): a slew or trolley approaching its goal's "
             "coordinate is held whatever the members say (the scan still releases it), a hoist rising at or "
             "above the goal's height is held while the move the members turn to is predicted within the "
             "clearance over six "
             "moves (a move toward the goal looked at only up to the goal's coordinate), and at a position the "
             "load held before, an operation taken there gives way to another toward the goal that is "
             "predicted clear. Default: as the policy was trained. Part of the evaluation's identity.",
        show_default=False)] = None,
    force: Annotated[bool, typer.Option(
        "--force", help="Replace an existing evaluation made from other inputs (another policy, "
                        "world set, trial count, seed or option). The same inputs refresh it without.")
    ] = False,
) -> None:
    """Run the Monte Carlo evaluation protocol and record every trial and every step of its path."""
    from ..evaluation.protocol import REPEATS
    from ..evaluation.runner import PolicyFactory, find_world_sets, reference_planner_factory

    if (not policy) == (planner is None):
        raise CraneError("give either --policy runs/NAME (a trained run) or --planner grid, not "
                         + ("both" if policy else "neither"))
    if policy:
        if run_name is not None:
            raise CraneError("--run-name is for --planner; a policy's results go to its own run folder")
        from ..learn.config import COMMIT_RULES

        if commit_rule is not None and commit_rule not in COMMIT_RULES:
            raise CraneError(f"--commit-rule must be one of {', '.join(COMMIT_RULES)}, got {commit_rule!r}")
        targets = [(p, PolicyFactory(str(p), shield, landing, commit_moves, commit_rule)) for p in policy]
    else:
        if shield is not None:
            raise CraneError("--shield is for a learned --policy; the grid planner knows the site")
        if landing is not None:
            raise CraneError("--landing / --no-landing are for a learned --policy; a --planner decides its own moves")
        if commit_moves is not None or commit_rule is not None:
            raise CraneError("--commit-moves and --commit-rule are for a learned --policy; a --planner decides "
                             "its own moves")
        default = Path("runs") / planner.rpartition(":")[2].replace(".", "-")
        targets = [(run_name or default, reference_planner_factory(planner))]
    kind = eval_folder_name(suite is not None, shield is not None)
    sets = [(worlds, Path())] if suite is None else [(w, w.relative_to(suite)) for w in find_world_sets(suite)]
    n_repeats = repeats or (REPEATS if suite is None else SUITE_REPEATS)
    command = "crane " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    for run_dir, factory in targets:
        rows = []
        for world_path, rel in sets:
            rows.append(_evaluate_one(factory, run_dir, world_path, run_dir / kind / rel, seed, trials,
                                      n_repeats, workers, backend, address, lidar_noise, force, command))
        if suite is not None:
            _print_suite(run_dir / kind, rows)


def _evaluate_one(factory, run_dir: Path, worlds: Path, out_dir: Path, seed: int,
                  trials: Optional[int], repeats: int, workers: Optional[int], backend: str,
                  address: Optional[str], lidar_noise: float, force: bool, command: str):
    from ..evaluation.runner import EvalRequest, check_replace, prepare

    request = EvalRequest(
        factory=factory, worlds=worlds, out_dir=out_dir, run_dir=run_dir, seed=seed, trials=trials,
        repeats=repeats, workers=workers if workers is not None else (os.cpu_count() or 1),
        backend=backend, address=address, lidar_noise=lidar_noise, command=command)
    plan = prepare(request)
    with folder_lock(run_dir, command) as lock:
        if lock.stale:
            note(f"took over a stale lock: {lock.stale}")
        check_replace(plan, force)
        return _execute(plan, run_dir, worlds, out_dir, seed)


def _execute(plan, run_dir: Path, worlds: Path, out_dir: Path, seed: int):
    from ..evaluation.runner import execute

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
    _print_summary(run_dir, plan.planner.name, summary, seed, out_dir)
    return worlds, summary


def _print_summary(run_dir: Path, name: str, summary: dict, seed: int, out_dir: Path) -> None:
    from ..evaluation.metrics import BY_NAME, SUMMARISED, show
    from ..evaluation.report import wilson_interval

    res = summary["results"]
    lo, hi = res["lift_ci95"]
    tlo, thi = wilson_interval(res["successes"], res["trials"])
    table = Table(title=f"crane eval: {run_dir} ({name}, {res['trials']} trials, seed {seed})")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row(f"success rate (95% CI over {res['lifts']} lifts)",
                  f"{res['success_rate']:.1%} [{lo:.1%}, {hi:.1%}]")
    table.add_row("  trial-level Wilson CI (repeats are not independent)", f"[{tlo:.1%}, {thi:.1%}]")
    for outcome, count in res["outcomes"].items():
        table.add_row(f"  {outcome}", str(count))
    for metric in SUMMARISED:
        table.add_row(f"{metric.titled}, mean of solved", show(res["mean_over_successes"][metric.name]))
    table.add_row(f"{BY_NAME['decision_ms_mean'].titled}, mean / p99 of all decisions",
                  f"{res['decision_ms_mean']:.3f} / {res['decision_ms_p99']:.3f}")
    table.add_row(f"{BY_NAME['planning_ms'].titled}, mean", f"{res['planning_ms_mean']:.1f}")
    table.add_row("wall time (s)", f"{summary['execution']['wall_s']:.1f}")
    table.add_row("written to", str(out_dir))
    console.print(table)


def _print_suite(root: Path, rows: list) -> None:
    """Per set and pooled (lifts resampled within each set) success of one run on the suite."""
    from ..evaluation.report import load_run_eval
    from ..evaluation.stats import bootstrap_interval, lift_matrix

    pooled = load_run_eval(root)
    m = lift_matrix([pooled.trials])
    lo, hi = bootstrap_interval(m)
    table = Table(title=f"crane eval: {root} (generalisation suite)")
    for col in ("world set", "lifts", "trials", "success [95% CI over lifts]"):
        table.add_column(col, justify="left" if col == "world set" else "right")
    for worlds, summary in rows:
        res = summary["results"]
        a, b = res["lift_ci95"]
        table.add_row(str(worlds), str(res["lifts"]), str(res["trials"]),
                      f"{res['success_rate']:.1%} [{a:.1%}, {b:.1%}]")
    table.add_row("pooled", str(m.rates.shape[1]), str(m.trials),
                  f"{m.success_rate:.1%} [{lo:.1%}, {hi:.1%}]")
    console.print(table)

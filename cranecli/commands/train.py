"""`crane train`: train a planner (hybrid TD3 by default) on a world set, with checkpoints and resume."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from ._common import console, user_errors
from ..errors import CraneError


@user_errors
def train(
    worlds: Path = typer.Option(Path("data/worlds/train"), help="Training world set (from `crane gen-worlds`)."),
    eval_worlds: Optional[Path] = typer.Option(
        Path("data/worlds/test"), help="Held-out world set evaluated at each epoch end ('none' to skip)."),
    algo: str = typer.Option("hybrid-td3", help="hybrid-td3 (the paper), td3 (continuous) or dueling-dqn (Guo et al.)."),
    her: str = typer.Option("near", help="Hindsight relabelling: near (goals within 15 steps; trained the best "
                            "policy here), priority (the paper's schedule), future or none."),
    profile: str = typer.Option("default", help="smoke (seconds, CI), default (this CPU, < 1 h) or paper (GPU)."),
    epochs: Optional[int] = typer.Option(None, min=1, help="Epochs (default: the profile's)."),
    episodes_per_epoch: Optional[int] = typer.Option(None, min=1, help="Episodes per epoch (default: the profile's)."),
    seed: int = typer.Option(0, min=0, help="Seed of everything random in the run."),
    device: Optional[str] = typer.Option(None, help="cpu or cuda (default: the profile's; paper = cuda)."),
    threads: Optional[int] = typer.Option(None, min=1, help="Torch threads for updates (default: the profile's)."),
    run: Optional[Path] = typer.Option(None, help="Run folder (default runs/<algo>-<her>-s<seed>)."),
    resume: bool = typer.Option(False, help="Continue the run in --run from its last checkpoint."),
    force: bool = typer.Option(False, help="Start over in a --run folder that already holds a run."),
    set_: Optional[list[str]] = typer.Option(
        None, "--set", help="Any config setting as KEY=VALUE, dotted, repeatable (e.g. "
        "--set env.reward.proximity_penalty=0.3 --set net.history=4); see a run's config.json for the keys."),
) -> None:
    """Train a lifting path planner; writes config.json, metrics, checkpoints and policy.safetensors."""
    import torch

    from ..learn.config import apply_overrides, profile_config, validate
    from ..learn.run import prepare_run, run_training

    try:
        cfg = profile_config(profile, algo=algo, her_strategy=her, epochs=epochs,
                             episodes_per_epoch=episodes_per_epoch, seed=seed, device=device,
                             torch_threads=threads)
        if set_ and resume:
            raise CraneError("--set cannot change a run on --resume: the saved config rules (only --epochs may grow)")
        cfg = validate(apply_overrides(cfg, set_ or []))
    except ValueError as e:
        raise CraneError(str(e)) from None
    if cfg.device == "cuda" and not torch.cuda.is_available():
        if device == "cuda":
            raise CraneError("--device cuda asked for, but torch sees no CUDA device: use --device cpu")
        cfg = replace(cfg, device="cpu")
        console.print("[yellow]no CUDA device: the paper profile runs on the CPU (slowly)[/yellow]")
    run_dir = run or Path("runs") / f"{cfg.algo}-{cfg.her.strategy}-s{cfg.seed}"
    ev = None if eval_worlds is None or str(eval_worlds).lower() == "none" else eval_worlds

    progress = Progress(TextColumn("[bold]epoch {task.fields[epoch]}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("success {task.fields[success]}"), TextColumn("eval {task.fields[eval]}"),
                        TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False)
    state = {"task": None, "trainer": None}

    def on_episode(row: dict) -> None:
        t = state["trainer"]
        recent = t.state.metrics[-t.cfg.episodes_per_epoch:]
        succ = sum(m["success"] for m in recent) / max(len(recent), 1)
        last_eval = t.state.evals[-1].get("eval_success") if t.state.evals else None
        progress.update(state["task"], completed=t.state.episode, epoch=row["epoch"], success=f"{succ:.2f}",
                        eval="-" if last_eval is None else f"{last_eval:.2f}")

    trainer = prepare_run(cfg, run_dir, worlds, ev, resume, force, " ".join(["crane", *sys.argv[1:]]),
                          on_episode=on_episode)
    state["trainer"] = trainer
    with progress:
        state["task"] = progress.add_task("train", total=trainer.cfg.total_episodes,
                                          completed=trainer.state.episode, epoch=trainer.state.epoch,
                                          success="-", eval="-")
        run_training(trainer)
    table = Table(title=f"crane train: {run_dir}")
    for col in ("epoch", "train success", "eval success", "eval collision", "wall s"):
        table.add_column(col, justify="right")
    for e in trainer.state.evals[-10:]:
        table.add_row(str(e["epoch"]), f"{e['train_success']:.2f}", f"{e.get('eval_success', float('nan')):.2f}",
                      f"{e.get('eval_collision', float('nan')):.2f}", f"{e['wall_s']:.0f}")
    console.print(table)
    console.print(f"policy: {run_dir / 'policy.safetensors'}")

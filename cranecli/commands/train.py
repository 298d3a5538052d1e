"""`crane train`: train a planner (hybrid TD3 by default) on a world set, with checkpoints and resume."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from .console import console, note, user_errors
from ..artifacts import folder_lock, read_json_object
from ..errors import CraneError


def recorded_eval_worlds(run_dir: Path) -> Optional[Path]:
    try:
        rec = read_json_object(run_dir / "config.json").get("eval_worlds")
    except ValueError:
        raise CraneError(f"nothing to resume at {run_dir}: its config.json is missing or unreadable "
                         "(run without --resume to start)") from None
    return Path(rec["path"]) if isinstance(rec, dict) and rec.get("path") else None


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0 or len(set(seeds)) < len(seeds):
        raise CraneError(f"--seeds takes distinct non-negative integers, comma-separated (got {text!r})")
    return seeds


def train_seeds(argv: list[str], run: Path, seeds: list[int], parallel: int, resume: bool) -> None:
    """One ordinary `crane train` per seed in its own process, `parallel` at a time.

    A child process per run (rather than a loop in this one) keeps every run exactly what a plain
    `crane train --seed S --run NAME-sS` makes, torch threads and RNG state included. With
    --resume, a seed whose run has a checkpoint resumes, one stopped before its first checkpoint
    starts again, and the others start."""
    run.parent.mkdir(parents=True, exist_ok=True)
    children = SeedProcesses(list(argv), run, parallel, resume)
    try:
        children.run(seeds)
    finally:  # an interrupt (Ctrl-C, or SIGTERM to this process alone) stops the seeds it started
        children.stop()
    if children.failed:
        raise CraneError(f"the runs of seeds {', '.join(map(str, children.failed))} failed: see their output "
                         f"above or in {run.name}-s<seed>.log, then rerun with --resume")


class SeedProcesses:
    """The child `crane train` processes of a several-seed run: started `parallel` at a time,
    waited for, and stopped together (each child keeps its last checkpoint, as on its own Ctrl-C)."""

    def __init__(self, base: list[str], run: Path, parallel: int, resume: bool) -> None:
        self.base, self.run_path, self.parallel, self.resume = base, run, parallel, resume
        self.running: list[tuple[int, object, object]] = []  # (seed, Popen, log file or None)
        self.failed: list[int] = []

    def run(self, seeds: list[int]) -> None:
        import time

        pending = list(seeds)
        while pending or self.running:
            while pending and len(self.running) < self.parallel:
                self._start(pending.pop(0))
            self._reap()
            if self.running:
                time.sleep(0.5)

    def _start(self, s: int) -> None:
        import subprocess

        from ..learn.run_folder import never_checkpointed

        run = self.run_path
        target = run.with_name(f"{run.name}-s{s}")
        again = self.resume and ((target / "checkpoints" / "last" / "state.json").is_file()
                                 or never_checkpointed(target))
        cmd = [sys.executable, "-m", "cranecli.cli", "train", *self.base, "--seed", str(s),
               "--run", str(target), *(["--resume"] if again else [])]
        log = open(run.with_name(f"{run.name}-s{s}.log"), "a") if self.parallel > 1 else None
        console.print(f"seed {s}: {'resuming' if again else 'training'} {target}"
                      + (f" (output in {log.name})" if log else ""))
        self.running.append((s, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT if log else None), log))

    def _reap(self) -> None:
        for item in list(self.running):
            s, proc, log = item
            if proc.poll() is None:
                continue
            self.running.remove(item)
            if log:
                log.close()
            if proc.returncode:
                self.failed.append(s)
            console.print(f"seed {s}: {'failed' if proc.returncode else 'done'} (exit {proc.returncode})")

    def stop(self) -> None:
        """SIGTERM to every seed still running; SIGKILL to one that has not exited after 60 s."""
        import subprocess

        for _, proc, _ in self.running:
            if proc.poll() is None:
                proc.terminate()
        for _, proc, log in self.running:
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if log:
                log.close()
        self.running.clear()


def validation_worlds(worlds: Path, eval_worlds: Optional[Path]) -> Optional[Path]:
    """The per-epoch evaluation set: --eval-worlds, or the val/ beside --worlds; never a test set."""
    from ..world.storage import read_manifest

    if eval_worlds is not None and str(eval_worlds).lower() == "none":
        return None
    if eval_worlds is None:
        eval_worlds = worlds.parent / "val"
        if not (eval_worlds / "manifest.json").is_file():
            raise CraneError(f"no validation set at {eval_worlds} (the val/ beside --worlds): write it "
                             f"with `crane gen-worlds --out {worlds.parent}` (same --seed), or pass "
                             "--eval-worlds PATH or --eval-worlds none")
    if read_manifest(eval_worlds).get("set") == "test":
        raise CraneError(f"{eval_worlds} is a test set, which only `crane eval` reads: evaluate each "
                         "epoch on a validation set (--eval-worlds data/worlds/val)")
    return eval_worlds


@user_errors
def train(
    ctx: typer.Context,
    worlds: Path = typer.Option(Path("data/worlds/train"), help="Training world set (from `crane gen-worlds`)."),
    eval_worlds: Optional[Path] = typer.Option(
        None, help="Validation world set evaluated at each epoch end, which also picks best/ "
        "(default: the val/ beside --worlds, e.g. data/worlds/val; 'none' to skip). Test sets are "
        "refused: they are read only by `crane eval`."),
    algo: str = typer.Option("hybrid-td3", help="hybrid-td3 (the paper), td3 (continuous) or dueling-dqn (Guo et al.)."),
    her: str = typer.Option("priority", help="Hindsight relabelling: priority (the paper's schedule: near goals "
                            "first, farther after 10 epochs; trained the best policy here), near (goals within 15 "
                            "steps), future or none."),
    profile: str = typer.Option("default", help="smoke (seconds, CI), default (a 2-core CPU: 44 epochs, 17 min alone for hybrid-td3 with the bfloat16 updates it takes where the CPU has bfloat16 arithmetic, float32 updates about twice as slow; its policy is the ensemble of the last 9 epochs, which keeps an operation whose move brings its joint closer to the goal unless every member gains by a switch (a move reaching the goal's coordinate is kept even then) or the scan shows an obstacle ahead; a run whose validation success averages below 0.5 over epochs 10-15 starts over once as a new seed, the first attempt kept in RUN/attempts/) or paper (GPU)."),
    epochs: Optional[int] = typer.Option(None, min=1, help="Epochs (default: the profile's)."),
    episodes_per_epoch: Optional[int] = typer.Option(None, min=1, help="Episodes per epoch (default: the profile's)."),
    seed: int = typer.Option(0, min=0, help="Seed of everything random in the run."),
    seeds: Optional[str] = typer.Option(
        None, help="Several seeds, comma-separated (e.g. 0,1,2): one ordinary, resumable run per seed "
        "in --run with -s<seed> appended (runs/NAME-s0, runs/NAME-s1, ...), which `crane compare` pools."),
    parallel: int = typer.Option(
        1, min=1, help="With --seeds: how many seeds train at once, each in its own process (give each "
        "--threads 1 on a small machine); their output goes to runs/NAME-s<seed>.log."),
    device: Optional[str] = typer.Option(None, help="cpu or cuda (default: the profile's; paper = cuda)."),
    threads: Optional[int] = typer.Option(None, min=1, help="Torch threads for updates (default: the profile's)."),
    run: Optional[Path] = typer.Option(None, help="Run folder (default runs/<algo>-<her>-s<seed>)."),
    resume: bool = typer.Option(False, help="Continue the run in --run from its last checkpoint. Options and --set values named must equal the run's saved config (only --epochs may grow, and only when named), so the command that started a run resumes it."),
    force: bool = typer.Option(False, help="Start over in a --run folder that already holds a run."),
    set_: Optional[list[str]] = typer.Option(
        None, "--set", help="Any config setting as KEY=VALUE, dotted, repeatable (e.g. "
        "--set env.reward.stall_penalty=0.2 --set net.history=4); see a run's config.json for the keys."),
) -> None:
    """Train a lifting path planner; writes config.json, metrics, checkpoints and policy.safetensors."""
    import torch

    from ..learn.config import apply_overrides, profile_config, validate
    from ..learn.run_folder import check_run_dir

    if seeds is not None:
        if run is None:
            raise CraneError("--seeds needs --run runs/NAME: each seed trains into runs/NAME-s<seed>")
        shared = [("--worlds", worlds), ("--eval-worlds", eval_worlds), ("--algo", algo), ("--her", her),
                  ("--profile", profile), ("--epochs", epochs), ("--episodes-per-epoch", episodes_per_epoch),
                  ("--device", device), ("--threads", threads)]
        argv = [str(v) for name, value in shared if value is not None for v in (name, value)]
        argv += [a for kv in (set_ or []) for a in ("--set", kv)] + (["--force"] if force else [])
        train_seeds(argv, run, parse_seeds(seeds), parallel, resume)
        return
    if parallel != 1:
        raise CraneError("--parallel is for --seeds: one run trains in one process")

    try:
        cfg = profile_config(profile, algo=algo, her_strategy=her, epochs=epochs,
                             episodes_per_epoch=episodes_per_epoch, seed=seed, device=device,
                             torch_threads=threads)
        cfg = validate(apply_overrides(cfg, set_ or []))
    except ValueError as e:
        raise CraneError(str(e)) from None
    if cfg.device == "cuda" and not torch.cuda.is_available():
        if device == "cuda":
            raise CraneError("--device cuda asked for, but torch sees no CUDA device: use --device cpu")
        cfg = replace(cfg, device="cpu")
        console.print("[yellow]no CUDA device: the paper profile runs on the CPU (slowly)[/yellow]")
    run_dir = run or Path("runs") / f"{cfg.algo}-{cfg.her.strategy}-s{cfg.seed}"
    check_run_dir(run_dir)
    if resume and not run_dir.is_dir():
        raise CraneError(f"nothing to resume at {run_dir}: no such run folder (run without --resume to start)")
    if resume and eval_worlds is None:  # a resumed run keeps the set it was evaluated on
        ev = recorded_eval_worlds(run_dir)
    else:
        ev = validation_worlds(worlds, eval_worlds)
    with folder_lock(run_dir, " ".join(["crane", *sys.argv[1:]])) as lock:
        if lock.stale:
            note(f"took over a stale lock: {lock.stale}")
        budget_named = epochs is not None  # a --set epochs= must equal the saved budget (explicit_settings)
        _train_locked(cfg, run_dir, worlds, ev, resume, force, explicit_settings(ctx, cfg, set_ or []), budget_named)


def explicit_settings(ctx: typer.Context, cfg, set_items: list[str]) -> dict:
    """The settings named on the command line (an option or a --set), which a resumed run must share.

    So the command that started a run also resumes it (`--seeds ... --resume` repeats it per seed);
    a value that differs from the saved config is refused, never applied."""
    names = {"algo": "algo", "her": "her.strategy", "profile": "profile", "seed": "seed",
             "episodes_per_epoch": "episodes_per_epoch", "device": "device", "threads": "torch_threads"}
    named = [setting for param, setting in names.items()
             if (source := ctx.get_parameter_source(param)) is not None and source.name == "COMMANDLINE"]
    named += [item.partition("=")[0].strip() for item in set_items]
    out = {}
    for setting in named:
        value = cfg
        for part in setting.split("."):
            value = getattr(value, part)
        out[setting] = value
    return out


def _train_locked(cfg, run_dir: Path, worlds: Path, ev: Optional[Path], resume: bool, force: bool,
                  expect: dict, grow_epochs: bool) -> None:
    from ..learn.run_folder import prepare_run, run_training
    from ..learn.trainer import attempt_dir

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

    def on_restart(record: dict) -> None:
        first, last = record["window"]
        note(f"validation success {record['validation_mean']:.2f} over epochs {first}-{last}, below "
             f"restart_below={record['restart_below']}: the run starts over as seed {record['next_seed']} "
             f"(the abandoned attempt is kept in {attempt_dir(run_dir, record['seed'])})")

    trainer = prepare_run(cfg, run_dir, worlds, ev, resume, force, " ".join(["crane", *sys.argv[1:]]),
                          on_episode=on_episode, expect=expect, grow_epochs=grow_epochs, on_restart=on_restart)
    state["trainer"] = trainer
    if trainer.cfg.update_precision != "float32":  # the default profile picks it by the CPU: say so
        note(f"training updates in {trainer.cfg.update_precision} autocast (update_precision; "
             "--set update_precision=float32 on a new run for float32)")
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

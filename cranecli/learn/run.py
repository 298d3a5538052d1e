"""Start or resume a training run: validate inputs, build the Trainer, hand it a progress callback.

Kept apart from the Typer command so that tests and scripts can train without the CLI.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

from ..errors import CraneError
from ..world.storage import load_set
from .config import TrainConfig
from .trainer import Trainer, TrainingDiverged, clear_run


def prepare_run(cfg: TrainConfig, run_dir: Path, train_worlds: Path, eval_worlds: Path | None,
                resume: bool, force: bool, command: str,
                on_episode: Callable[[dict[str, Any]], None] | None = None) -> Trainer:
    """A Trainer ready to `run()`: fresh (config written) or restored from the last checkpoint."""
    train_set = load_set(train_worlds)
    eval_set = load_set(eval_worlds) if eval_worlds is not None else None
    ckpt = run_dir / "checkpoints" / "last" / "state.json"
    if resume:
        if not ckpt.exists():
            raise CraneError(f"nothing to resume at {run_dir}: no checkpoint (run without --resume to start)")
        saved = TrainConfig.from_dict(json.loads(ckpt.read_text())["config"])
        # The saved config rules; only the budget may grow (more epochs) on resume.
        if cfg.epochs > saved.epochs:
            saved = replace(saved, epochs=cfg.epochs)
        cfg = saved
    elif run_dir.exists() and any(run_dir.iterdir()):
        if not force:
            raise CraneError(f"run folder {run_dir} already holds a run: pass --resume to continue it "
                             f"or --force to start over")
        clear_run(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CraneError(f"cannot write to {run_dir}: {e.strerror or e}") from None
    meta = {"train_worlds": {"path": str(train_worlds), "digest": train_set.digest},
            "eval_worlds": ({"path": str(eval_worlds), "digest": eval_set.digest} if eval_set else None)}
    trainer = Trainer(cfg, run_dir, train_set, eval_set, device=cfg.device, extra_meta=meta,
                      on_episode=on_episode)
    if resume:
        try:
            trainer.load_checkpoint()
        except Exception as e:
            raise CraneError(f"checkpoint at {run_dir / 'checkpoints' / 'last'} is unreadable ({e}): "
                             f"start over with --force") from None
        _note_resume(run_dir, cfg, command)
    else:
        trainer.write_config(command)
    return trainer


def run_training(trainer: Trainer) -> None:
    try:
        trainer.run()
    except TrainingDiverged as e:
        raise CraneError(str(e)) from None
    finally:
        trainer.close()


def _note_resume(run_dir: Path, cfg: TrainConfig, command: str) -> None:
    """Keep config.json describing the run: the (possibly extended) config and each resume command."""
    from ..artifacts import write_json

    path = run_dir / "config.json"
    meta = json.loads(path.read_text()) if path.exists() else {}
    meta["config"] = cfg.to_dict()
    meta.setdefault("resumed_by", []).append(command)
    write_json(path, meta)

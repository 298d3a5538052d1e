"""Start or resume a training run: validate inputs, build the Trainer, hand it a progress callback.

Kept apart from the Typer command so that tests and scripts can train without the CLI.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

from ..artifacts import LOCK_FILE, read_json_object, recover_dir
from ..errors import CraneError
from ..world.storage import load_set
from .config import TrainConfig, load_config
from .trainer import Trainer, TrainingDiverged, clear_run, is_training_folder, read_checkpoint_state


def never_checkpointed(run_dir: Path) -> bool:
    """A run folder that holds its config.json and nothing else crane writes later (no checkpoint,
    table or policy): a run stopped before its first checkpoint, which --resume starts again."""
    if not (run_dir / "config.json").is_file():
        return False
    return all(p.name in ("config.json", LOCK_FILE) or p.name.startswith(".config.json.")
               for p in run_dir.iterdir())


def prepare_run(cfg: TrainConfig, run_dir: Path, train_worlds: Path, eval_worlds: Path | None,
                resume: bool, force: bool, command: str,
                on_episode: Callable[[dict[str, Any]], None] | None = None,
                expect: dict[str, Any] | None = None, grow_epochs: bool = True,
                on_restart: Callable[[dict[str, Any]], None] | None = None) -> Trainer:
    """A Trainer ready to `run()`: fresh (config written) or restored from the last checkpoint.

    `expect`: settings the user named explicitly (dotted names); a resume refuses a run whose saved
    config differs in any of them. `grow_epochs`: a resume extends the run to `cfg.epochs` where that is
    more than it has (the CLI passes False unless the budget was named: a profile's budget that grew
    since a run started does not extend it). The caller holds the run folder's lock (artifacts.folder_lock)."""
    check_run_dir(run_dir)
    train_set = load_set(train_worlds)
    eval_set = load_set(eval_worlds) if eval_worlds is not None else None
    if resume and never_checkpointed(run_dir):
        clear_run(run_dir)  # killed before its first checkpoint: nothing to keep, it starts again
        resume = False
    if resume:
        cfg = _resume_config(cfg, run_dir, train_set, eval_set, expect or {}, grow_epochs)
    elif run_dir.exists() and any(p.name != LOCK_FILE for p in run_dir.iterdir()):
        if not force:
            raise CraneError(f"run folder {run_dir} already holds a run: pass --resume to continue it "
                             f"or --force to start over")
        if not is_training_folder(run_dir):
            raise CraneError(f"{run_dir} is not a crane run folder (no config.json or checkpoints/), so "
                             "--force will not clear it: choose another --run")
        clear_run(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CraneError(f"cannot write to {run_dir}: {e.strerror or e}") from None
    meta = {"train_worlds": {"path": str(train_worlds), "digest": train_set.digest},
            "eval_worlds": ({"path": str(eval_worlds), "digest": eval_set.digest} if eval_set else None)}
    try:
        trainer = Trainer(cfg, run_dir, train_set, eval_set, device=cfg.device, extra_meta=meta,
                          on_episode=on_episode, on_restart=on_restart)
    except (RuntimeError, ValueError, MemoryError) as e:
        raise CraneError(f"the config cannot build its agent ({type(e).__name__}: {e}): check the --set values") from None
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


def check_run_dir(run_dir: Path) -> None:
    if run_dir.exists() and not run_dir.is_dir():
        raise CraneError(f"--run {run_dir} is a file: give a folder for the run")


def read_run_config(run_dir: Path) -> dict[str, Any]:
    """config.json of a run, checked: an object with a valid config and the world sets it read."""
    path = run_dir / "config.json"
    try:
        meta = read_json_object(path)
    except ValueError as e:
        raise CraneError(f"{path} is missing or unreadable ({e}): the run cannot be resumed; "
                         "start over with --force") from None
    problem = None
    if not isinstance(meta.get("train_worlds"), dict) or not isinstance(meta["train_worlds"].get("digest"), str):
        problem = "it lacks train_worlds.digest"
    else:
        try:
            load_config(meta.get("config"), str(path))
        except ValueError as e:
            problem = str(e)
    if problem:
        raise CraneError(f"{path} is damaged ({problem}): the run cannot be resumed; start over with --force")
    return meta


def _resume_config(cfg: TrainConfig, run_dir: Path, train_set, eval_set, expect: dict[str, Any],
                   grow_epochs: bool) -> TrainConfig:
    """The saved config, after checking the checkpoint, config.json, the world sets and `expect`."""
    last = run_dir / "checkpoints" / "last"
    if run_dir.is_dir():
        recover_dir(last)
    if not (last / "state.json").is_file():
        raise CraneError(f"nothing to resume at {run_dir}: no checkpoint (run without --resume to start)")
    try:
        state = read_checkpoint_state(last / "state.json")
        saved = load_config(state["config"], str(last / "state.json"))
    except ValueError as e:
        raise CraneError(f"checkpoint at {last} is unreadable ({e}): start over with --force") from None
    meta = read_run_config(run_dir)
    recorded = TrainConfig.from_dict(meta["config"])
    differ = _differences(replace(recorded, epochs=saved.epochs), saved)
    if differ:
        raise CraneError(f"{run_dir / 'config.json'} and the checkpoint disagree on {', '.join(differ[:4])}: "
                         "the run folder was edited; start over with --force")
    asked = [f"{k} ({v!r}, the run has {_get(saved, k)!r})" for k, v in expect.items() if _get(saved, k) != v]
    if asked:
        raise CraneError(f"the options differ from the run being resumed: {'; '.join(asked)}; a resumed run "
                         "keeps its config: drop the options, or start over with --force or another --run")
    for name, ws in (("train_worlds", train_set), ("eval_worlds", eval_set)):
        rec = meta.get(name)
        if ws is not None and isinstance(rec, dict) and rec.get("digest") not in (None, ws.digest):
            flag = "--worlds" if name == "train_worlds" else "--eval-worlds"
            raise CraneError(f"{flag} {ws.path} is not the world set this run was trained with (digest "
                             f"{ws.digest}, the run recorded {rec.get('digest')} from {rec.get('path')}): "
                             f"pass {flag} {rec.get('path')}")
    # The saved config rules; only the budget may grow (more epochs) on resume, when asked to.
    return replace(saved, epochs=cfg.epochs) if grow_epochs and cfg.epochs > saved.epochs else saved


def _get(cfg: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        cfg = getattr(cfg, part)
    return cfg


def _differences(a: TrainConfig, b: TrainConfig) -> list[str]:
    da, db = _flat(a.to_dict()), _flat(b.to_dict())
    return sorted(k for k in set(da) | set(db) if da.get(k) != db.get(k))


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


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
    meta = read_run_config(run_dir)
    meta["config"] = cfg.to_dict()
    meta.setdefault("resumed_by", []).append(command)
    write_json(path, meta)

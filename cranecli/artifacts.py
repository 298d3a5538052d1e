"""Atomic writes and checksums: a killed job never leaves a half artifact the next stage reads as whole."""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from .errors import CraneError


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp path beside `path`; rename it onto `path` only if the block succeeds."""
    path = Path(path)
    clean_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)  # mkstemp (and some writers) make 0600; artifacts are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str | os.PathLike, data: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


# A folder is replaced in three renames: the finished temp folder to `.NAME.new`, the old folder
# to `.NAME.old`, `.NAME.new` to NAME. Whatever rename a kill interrupts, `recover_dir` can tell
# the state from the names alone and finish the swap (the new folder is whole once it is `.new`).


def read_json_object(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON object stored at `path`, or ValueError saying why not, naming the file:
    "NAME is not readable JSON (...)" or "NAME is not a JSON object"; callers add where it lies."""
    name = Path(path).name
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"{name} is not readable JSON ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{name} is not a JSON object")
    return data


def json_object_or_none(path: str | os.PathLike) -> dict[str, Any] | None:
    """read_json_object for what is optional to a report: None where it is missing or not an object."""
    try:
        return read_json_object(path)
    except ValueError:
        return None


def _temp_prefix(path: Path) -> str:
    # The writer's PID in the name: a later run can tell a dead writer's half folder from a live one's.
    return f".{path.name}.{os.getpid()}.tmp-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temps(path: Path) -> None:
    """Remove the half-written temp files and folders of `path` whose writer is no longer running."""
    parent = path.parent
    if not parent.is_dir():
        return
    prefix = f".{path.name}."
    for entry in parent.iterdir():
        name = entry.name
        if not name.startswith(prefix) or ".tmp" not in name:
            continue
        pid = name[len(prefix):].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)


def recover_dir(path: str | os.PathLike) -> None:
    """Finish a folder swap that a killed writer left half done, and drop its dead temp folders.

    Safe for readers too: it only moves a whole `.NAME.new` into a missing NAME, puts a lone
    `.NAME.old` back, and removes `.NAME.old` once NAME is in place."""
    path = Path(path)
    new, old = path.with_name(f".{path.name}.new"), path.with_name(f".{path.name}.old")
    try:
        if not path.exists():
            if new.is_dir():
                os.replace(new, path)
            elif old.is_dir():
                os.replace(old, path)
        if path.exists() and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
        clean_stale_temps(path)
    except FileNotFoundError:  # another process finished the same step first
        pass
    except OSError as e:
        raise CraneError(f"cannot recover {path} from an interrupted write: {e.strerror or e}") from None


@contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Build a directory under a temp name and move it into place whole (replacing an old one)."""
    path = Path(path)
    new, old = path.with_name(f".{path.name}.new"), path.with_name(f".{path.name}.old")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        recover_dir(path)
        if new.exists():  # a whole folder from a killed writer that never reached the swap
            shutil.rmtree(new)
        tmp = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), dir=path.parent))
        tmp.chmod(0o755)  # mkdtemp makes 0700; artifacts are meant to be shared
    except OSError as e:
        raise CraneError(f"cannot write to {path.parent}: {e.strerror or e}") from None
    try:
        yield tmp
        os.replace(tmp, new)
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(e, OSError):  # e.g. another writer's .new in the way: callers lock to avoid it
            raise CraneError(f"cannot move the new {path.name} into place: {e.strerror or e}") from None
        raise
    try:
        if path.exists():
            os.replace(path, old)
        os.replace(new, path)
    except OSError as e:
        raise CraneError(f"cannot move the new {path.name} into place ({e.strerror or e}): the next "
                         "command finishes the swap") from None
    shutil.rmtree(old, ignore_errors=True)


# The evaluations `crane eval` writes into a run folder, one subfolder each: the paper's protocol
# (eval) or the generalisation suite (suite), plain or behind the lidar shield. `crane train --force`
# clears them, `crane compare --eval` names one of them.
EVAL_NAMES = ("eval", "eval-shield", "suite", "suite-shield")


def eval_folder_name(suite: bool, shield: bool) -> str:
    """The EVAL_NAMES entry of an evaluation over the suite or the protocol's worlds, shielded or not."""
    return ("suite" if suite else "eval") + ("-shield" if shield else "")


LOCK_FILE = ".crane.lock"


@dataclass
class FolderLock:
    """The writer lock of a folder; `stale` describes a lock its holder left behind when killed."""

    folder: Path
    fd: int
    stale: str | None = None


def _lock_holder(text: str) -> tuple[str, str]:
    try:
        data = json.loads(text)
        return str(int(data["pid"])), str(data.get("command") or "a crane command")
    except (ValueError, TypeError, KeyError):
        return "unknown", "a crane command"


@contextmanager
def folder_lock(folder: str | os.PathLike, command: str = "") -> Iterator[FolderLock]:
    """Hold the one-writer lock of `folder` (created if missing) for the block.

    An flock on `.crane.lock`, which holds the writer's PID and command: the kernel drops the lock
    when the writer dies however it dies, so a lock file nobody holds is a stale one, named in
    `stale`, and taken over."""
    folder = Path(folder)
    path = folder / LOCK_FILE
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid, cmd = _lock_holder(os.pread(fd, 4096, 0).decode(errors="replace"))
                os.close(fd)
                raise CraneError(f"{folder} is being written by another crane command (PID {pid}: "
                                 f"{cmd}): wait for it to end or stop it, then rerun") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the previous holder removed the file between our open and flock
    except OSError as e:
        raise CraneError(f"cannot write to {folder}: {e.strerror or e}") from None
    previous = os.pread(fd, 4096, 0).decode(errors="replace").strip()
    stale = None
    if previous:
        pid, cmd = _lock_holder(previous)
        stale = f"PID {pid} ({cmd}) ended without releasing its lock on {folder}"
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps({"pid": os.getpid(), "command": command}).encode(), 0)
    try:
        yield FolderLock(folder, fd, stale)
    finally:
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
        os.close(fd)
        if created:  # a command that failed before writing leaves no empty folder behind
            try:
                folder.rmdir()
            except OSError:
                pass


def ensure_writable_dir(path: str | os.PathLike) -> Path:
    """Create `path` (and parents) or raise a CraneError that says why it cannot be written."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        check = tempfile.NamedTemporaryFile(dir=path, prefix=".writable.", delete=True)
        check.close()
    except OSError as e:
        raise CraneError(f"cannot write to {path}: {e.strerror or e}") from None
    return path

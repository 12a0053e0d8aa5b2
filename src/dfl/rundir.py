"""One run per run directory: the lock, and the guard against mixing two runs' files.

A run directory (``output.dir``) belongs to one run. A fresh run refuses a
directory that holds another run's state (its config, metrics, checkpoints,
models) unless told ``--overwrite``, which removes that state first; the
alternative, resuming it, is ``--resume RUN_DIR``. Refusing, rather than
picking a new timestamped directory by itself, keeps ``output.dir`` the one
place a user (and ``dfl status``, ``dfl.plot``, scripts) finds a run.

The lock is an ``flock`` on ``RUN_DIR/.lock`` held by rank 0 for as long as it
lives: the kernel releases it when the process ends, however it ends, so a
crashed run never leaves a stale lock and two simultaneous launches cannot
both win. The file keeps the holder's pid for the messages. Across hosts the
lock holds only where the run directory's file system honours ``flock``
between hosts (local disks trivially; NFS via its lock manager); on others
(some FUSE or SMB mounts) two hosts could both take it, so give each
federation its own ``output.dir`` there.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import time
from pathlib import Path

from dfl.errors import DflError

LOCK_FILE = ".lock"
STATE_FILES = ("config.yaml", "metrics.jsonl", "server.jsonl", "summary.json", "model.pt")
STATE_GLOBS = ("checkpoints/silo_*/round_*.pt", "silos/*.jsonl", "models/*.pt")
# What --overwrite removes besides the files above (the launcher's own torchrun.log is kept and appended to)
CLEARED = ("checkpoints", "silos", "models", "plots", "tensorboard", "failure.json")


class RunLock:
    """The held lock on a run directory; released by :meth:`release` or when the process ends."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path, self._fd = path, fd

    def release(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = -1


def _pid_in(path: Path) -> str:
    try:
        return path.read_text().split()[0]
    except (OSError, IndexError):
        return "?"


def claim(run_dir: str | os.PathLike, *, attempts: int = 10) -> RunLock:
    """Take the run directory's lock, or refuse: another live process holds it.

    A few short retries ride over a ``dfl status`` probing the lock at that moment.

    Raises:
        DflError: another process holds the lock.
    """
    path = Path(run_dir) / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    for attempt in range(attempts):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if attempt == attempts - 1:
                os.close(fd)
                raise DflError(f"run directory {run_dir} is in use by another federation (pid {_pid_in(path)}); "
                               "pick another output.dir or stop that run") from None
            time.sleep(0.1)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return RunLock(path, fd)


def holder(run_dir: str | os.PathLike) -> int | None:
    """The pid of the live process holding the run's lock, or ``None`` if no process holds it."""
    path = Path(run_dir) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        pid = _pid_in(path)
        return int(pid) if pid.isdigit() else -1
    finally:
        os.close(fd)  # also drops the probe's shared lock, if it got one
    return None


def previous_state(run_dir: str | os.PathLike) -> list[str]:
    """What of another run is in ``run_dir`` (relative names, for the message); empty if nothing."""
    run_dir = Path(run_dir)
    found = [name for name in STATE_FILES if (run_dir / name).exists()]
    for pattern in STATE_GLOBS:
        if next(run_dir.glob(pattern), None) is not None:
            found.append(pattern.split("/")[0] + "/")
    return found


def refuse_reuse(run_dir: str | os.PathLike) -> None:
    """Raise if a fresh run would mix with another run's files in ``run_dir``.

    Raises:
        DflError: naming what is there and the three ways on.
    """
    found = previous_state(run_dir)
    if found:
        raise DflError(f"{run_dir} holds another run ({', '.join(found)}): continue it with "
                       f"`dfl run --resume {run_dir}`, start over with --overwrite, or pick another output.dir")


def clear(run_dir: str | os.PathLike) -> None:
    """Remove a previous run's state from ``run_dir`` (``--overwrite``); call it holding the lock."""
    run_dir = Path(run_dir)
    for name in (*STATE_FILES, *CLEARED):
        path = run_dir / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)

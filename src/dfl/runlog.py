"""Metrics sinks: one JSON object per line, flushed as it is written.

Plots and tables are made from these files, never from log text.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path


class JsonlSink:
    """Append-only JSONL file; on resume, rows past the resumed round are dropped first."""

    def __init__(self, path: str | os.PathLike, *, keep_through_round: int | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if keep_through_round is not None and self.path.exists():
            rows = [r for r in read_jsonl(self.path) if r.get("round", -1) <= keep_through_round]
            tmp = self.path.with_name(f".{self.path.name}.tmp")
            tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
            os.replace(tmp, self.path)
        elif keep_through_round is None:
            self.path.write_text("")
        self._file = self.path.open("a")

    def write(self, row: dict) -> None:
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """All complete rows of a JSONL file (a torn last line is ignored)."""
    rows = []
    for line in Path(path).read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def setup_logging(rank: int | None = None, level: int = logging.INFO) -> None:
    """Log lines prefixed with the silo rank, to stderr."""
    prefix = f"[silo {rank:02d}] " if rank is not None else ""
    logging.basicConfig(level=level, stream=sys.stderr, force=True,
                        format=f"%(asctime)s {prefix}%(levelname)s %(message)s", datefmt="%H:%M:%S")


def claim_run_dir(run_dir: Path) -> Path:
    """Mark ``run_dir`` as in use by this process; refuse one a live federation holds.

    Two federations writing one run directory would interleave metrics and
    overwrite each other's checkpoints. A lock left by a dead process (a
    crash, or the attempt before a ``torchrun`` restart) is taken over.
    """
    import psutil

    from dfl.errors import DflError

    lock = Path(run_dir) / ".lock"
    if lock.exists():
        try:
            pid = int(lock.read_text().split()[0])
        except (ValueError, IndexError, OSError):
            pid = -1
        if pid != os.getpid() and pid > 0 and psutil.pid_exists(pid):
            raise DflError(f"run directory {run_dir} is in use by another federation (pid {pid}); "
                           "pick another output.dir or stop that run")
    tmp = lock.with_name(f".lock.{os.getpid()}")
    tmp.write_text(f"{os.getpid()}\n")
    os.replace(tmp, lock)
    return lock

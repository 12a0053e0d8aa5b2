"""Metrics sinks (one JSON object per line, flushed as it is written) and exit records.

Plots and tables are made from these files, never from log text. A process
that fails in a way it can see (a user error, a silent neighbour, a crash)
leaves ``silos/<name>.exit.json`` saying how, for the launcher's failure
summary and ``dfl status``; a process killed by a signal leaves nothing, and
torchrun's report says which signal.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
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


def exit_record_path(run_dir: str | os.PathLike, name: str) -> Path:
    """Where process ``name`` (``silo_03``, ``server``) records how it failed."""
    return Path(run_dir) / "silos" / f"{name}.exit.json"


def write_exit_record(path: Path, *, rank: int, kind: str, message: str) -> None:
    """Record a failure: ``kind`` is ``error`` (bad input), ``peer`` (a neighbour failed or went silent),
    ``group`` (a collective lost the group) or ``crash`` (anything else); never raises."""
    record = {"rank": rank, "kind": kind, "message": message.splitlines()[0] if message else "", "time": time.time(),
              "attempt": int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0"))}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(record))
        os.replace(tmp, path)
    except OSError:
        pass  # the failure itself is what matters; the record is a courtesy


def read_exit_records(run_dir: str | os.PathLike) -> dict[str, dict]:
    """Every ``silos/*.exit.json`` of a run, by process name; unreadable ones are skipped."""
    records = {}
    for path in sorted((Path(run_dir) / "silos").glob("*.exit.json")):
        try:
            records[path.name[: -len(".exit.json")]] = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
    return records


def name_process(name: str) -> None:
    """Set this process's name as ``ps``, ``top`` and psutil show it (``silo_03``, ``server``; Linux only).

    Processes forked by :mod:`dfl.torchrun` share their fork server's command line, so this name is what
    tells them apart; the threads the process starts afterwards (gloo's) take it too.
    """
    if sys.platform != "linux":
        return
    import ctypes

    try:
        ctypes.CDLL(None).prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def setup_logging(rank: int | None = None, level: int = logging.INFO) -> None:
    """Log lines prefixed with the silo rank, to stderr."""
    prefix = f"[silo {rank:02d}] " if rank is not None else ""
    logging.basicConfig(level=level, stream=sys.stderr, force=True,
                        format=f"%(asctime)s {prefix}%(levelname)s %(message)s", datefmt="%H:%M:%S")

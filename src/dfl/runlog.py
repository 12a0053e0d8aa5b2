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

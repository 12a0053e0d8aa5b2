"""Per-silo checkpoints and finding the last round every silo completed.

Layout: ``RUN/checkpoints/silo_03/round_000020.pt``, one file per silo and
round, written atomically (temp file, then rename) and read with
``torch.load(weights_only=True)``, so a crafted file cannot run code. Each
records the model, parameter count, topology, overlay and round; a file that
does not match the run is refused. A round counts as complete only when every
silo's file for it loads; a truncated newest file makes resume fall back to the
previous complete round, and say so.

Each file also carries a hash of the resolved config sections that shape the
training (topology, links, model, data, train, sfl) and those sections
themselves, so resuming with another learning rate, seed, data set or round
count is refused naming the key. Evaluation, checkpoint, comm and output
settings may change on resume.

Retention: a silo keeps its ``keep`` newest files and, beyond them, every file
from the newest round it knows every silo has reached (no silo runs more rounds
ahead than the overlay's diameter) onwards, so pruning can never leave resume
without a round that is complete on every silo.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
from pathlib import Path

import torch

from dfl.errors import DflError
from dfl.models import read_checkpoint, write_atomically

log = logging.getLogger(__name__)

IDENTITY_KEYS = ("model", "num_parameters", "topology", "overlay", "num_silos")
HASHED_SECTIONS = ("topology", "links", "model", "data", "train", "sfl")


class CheckpointMismatch(DflError):
    """A checkpoint that belongs to another run (model, topology, overlay or config)."""


def config_identity(cfg) -> dict:
    """``config_hash`` and ``config`` (JSON of the hashed sections) for a run's checkpoint identity."""
    from dfl.config import to_dict

    sections = {k: v for k, v in to_dict(cfg).items() if k in HASHED_SECTIONS}
    sections["data"].pop("validation", None)  # scored, never trained on: may change on resume, as eval may
    if cfg.comm.compression != "none":  # it changes what silos mix; the rest of comm may change on resume
        sections["comm"] = {"compression": cfg.comm.compression}
    text = json.dumps(sections, sort_keys=True)
    return {"config_hash": hashlib.sha256(text.encode()).hexdigest()[:16], "config": text}


def _differences(saved: dict, current: dict, prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(saved) | set(current)):
        a, b = saved.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key} {a!r} there, {b!r} here")
    return out
_ROUND = re.compile(r"round_(\d+)\.pt$")


def silo_dir(run_dir: str | os.PathLike, rank: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"silo_{rank:02d}"


def path_for(run_dir: str | os.PathLike, rank: int, round: int) -> Path:
    return silo_dir(run_dir, rank) / f"round_{round:06d}.pt"


def save(run_dir: str | os.PathLike, rank: int, round: int, identity: dict, state: dict, *, keep: int,
         reached_by_all: int | None = None) -> Path:
    """Write silo ``rank``'s checkpoint after ``round``; prune older ones beyond ``keep``.

    ``reached_by_all``: a round every silo has finished by now. The newest of
    this silo's files at or before it (the anchor) and every newer one are
    kept, so some round stays complete on every silo whatever the others have
    pruned; ``keep`` is then a minimum (about ``max_skew / every + 1`` files).
    """
    path = path_for(run_dir, rank, round)
    write_atomically(path, lambda tmp: torch.save({**identity, "round": round, "rank": rank, **state}, tmp))
    on_disk = rounds_on_disk(run_dir, rank)
    # Newer files than the anchor may become the anchor of a later save, so only older ones may go.
    # (With no anchor yet, nothing older is known to be on every silo, so nothing may go.)
    if reached_by_all is None:
        anchor = on_disk[-1]
    else:
        anchor = max((r for r in on_disk if r <= reached_by_all), default=-1)
    for old in on_disk[:-keep]:
        if old < anchor:
            path_for(run_dir, rank, old).unlink(missing_ok=True)
    return path


def rounds_on_disk(run_dir: str | os.PathLike, rank: int) -> list[int]:
    folder = silo_dir(run_dir, rank)
    if not folder.is_dir():
        return []
    return sorted(int(m.group(1)) for p in folder.iterdir() if (m := _ROUND.search(p.name)))


def load(path: str | os.PathLike, identity: dict) -> dict:
    """Read one silo checkpoint and check it belongs to this run."""
    data = read_checkpoint(path)
    for key in IDENTITY_KEYS:
        if data.get(key) != identity[key]:
            raise CheckpointMismatch(f"checkpoint {path} is for {key} {data.get(key)!r}, this run has {identity[key]!r}")
    if "config_hash" in identity and data.get("config_hash") != identity["config_hash"]:
        if data.get("config") is None:
            raise CheckpointMismatch(f"checkpoint {path} carries no config hash (written by an older dfl); "
                                     "start afresh with --overwrite")
        diff = _differences(json.loads(data["config"]), json.loads(identity["config"]))
        raise CheckpointMismatch(f"checkpoint {path} was written with another config: {'; '.join(diff[:3])}"
                                 + (f" (and {len(diff) - 3} more)" if len(diff) > 3 else ""))
    return data


def newest_loadable(run_dir: str | os.PathLike, num_silos: int,
                    identity: dict | None = None) -> tuple[int | None, int | None, list[str]]:
    """Return ``(newest round every silo's file for loads, newest round on any silo, why newer ones failed)``.

    With ``identity`` every file must match it; without, the files of a round
    only have to load (what ``dfl status`` and the failure summary ask).

    Raises:
        DflError: a checkpoint that belongs to another model, topology or overlay.
    """
    candidates = set(rounds_on_disk(run_dir, 0))
    for rank in range(1, num_silos):
        candidates &= set(rounds_on_disk(run_dir, rank))
    newest_any = max((r for rank in range(num_silos) for r in rounds_on_disk(run_dir, rank)), default=None)
    skipped = []
    for round in sorted(candidates, reverse=True):
        try:
            for rank in range(num_silos):
                path = path_for(run_dir, rank, round)
                load(path, identity) if identity is not None else read_checkpoint(path)
        except CheckpointMismatch:
            raise
        except DflError as exc:
            skipped.append(f"round {round} is not complete on disk ({exc})")
            continue
        return round, newest_any, skipped
    return None, newest_any, skipped


def last_complete_round(run_dir: str | os.PathLike, identity: dict) -> int | None:
    """The newest round for which every silo's checkpoint exists and loads (what resume continues after).

    Raises:
        DflError: if a checkpoint belongs to another model, topology or overlay.
    """
    round, newest_any, skipped = newest_loadable(run_dir, identity["num_silos"], identity)
    for reason in skipped:
        log.warning("%s; trying an earlier one", reason)
    if round is not None and newest_any is not None and newest_any > round:
        log.warning("resuming from round %d; newer checkpoints (up to round %d) are incomplete", round, newest_any)
    return round

"""TensorBoard event files of a run (needs the ``tensorboard`` extra: tensorboardX).

    output.tensorboard: true                      # a run writes RUN_DIR/tensorboard/ as it goes
    python -m dfl.tensorboard RUN_DIR             # the same files, after the fact, from the JSONL
    tensorboard --logdir RUN_DIR/tensorboard

The JSONL files stay the record (``dfl.plot`` and every table read them); the
event files are a view of the same rows for people who watch runs in
TensorBoard. Each writer is one TensorBoard run, one folder:

``silo_NN``
    that silo's rows, step = round: ``loss``; the round's time split as
    ``dfl.plot`` draws it, ``round_time/compute_wall_s``, ``round_time/link_s``
    (emulated transit) and ``round_time/neighbour_wait_s`` (waiting beyond
    it), plus ``round_time/compute_cpu_s`` and ``round_time/slot_wait_s``
    (waiting for a compute slot, :mod:`dfl.slots`); ``traffic/bytes_sent``,
    ``traffic/bytes_received``, ``traffic/rejected``; ``clock/wall_s``,
    ``clock/emulated_s``; ``privacy/epsilon`` under DP-SGD.
``federation`` (rank 0)
    each evaluation, step = round: ``rmse``, ``eva``, ``per_silo_rmse``,
    ``per_silo_eva``, ``local_rmse``, ``consensus``, ``epsilon_max`` (those
    the row has) and ``clock/*``; the same metrics again as
    ``vs_emulated_ms/<name>`` with step = emulated milliseconds, since
    TensorBoard's x-axis is an integer step.

tensorboardX is imported only when event files are asked for, so the core
runs without it; asking without it installed is a one-line error naming the
extra.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from dfl.errors import DflError, run_cli
from dfl.runlog import read_jsonl

INSTALL_HINT = "pip install 'dfl[tensorboard]'"
# Seconds between the writer thread's flushes: how far a live TensorBoard may lag behind the run.
FLUSH_SECS = 5
# Events the writer thread may have pending: a round's row is one event, and a full queue would stall the round
# until the thread catches up (at tensorboardX's default of 10 a row of single-scalar events cost over 1 ms).
MAX_QUEUE = 1000
EVENT_PREFIX = "events.out.tfevents."

# (tag, JSONL key) of a silo row; neighbour_wait_s is derived (wait_s counts the link emulation too)
SILO_TAGS = (("loss", "loss"), ("round_time/compute_wall_s", "compute_wall_s"), ("round_time/link_s", "link_s"),
             ("round_time/compute_cpu_s", "compute_s"), ("round_time/slot_wait_s", "slot_wait_s"),
             ("traffic/bytes_sent", "bytes_sent"),
             ("traffic/bytes_received", "bytes_received"), ("traffic/rejected", "rejected"),
             ("clock/wall_s", "wall_s"), ("clock/emulated_s", "emulated_s"), ("privacy/epsilon", "epsilon"))
# the metrics of an evaluation row, written against rounds and against emulated time
EVAL_KEYS = ("rmse", "eva", "per_silo_rmse", "per_silo_eva", "local_rmse", "consensus", "epsilon_max")
EMULATED_FAMILY = "vs_emulated_ms"


def require() -> tuple[type, type]:
    """tensorboardX's ``FileWriter`` and ``Summary`` classes; a one-line :class:`DflError` naming the extra
    when tensorboardX is missing."""
    try:
        from tensorboardX import FileWriter
        from tensorboardX.proto.summary_pb2 import Summary
    except ImportError as exc:  # not installed, or installed against a protobuf it cannot load
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DflError(f"TensorBoard event files (output.tensorboard, dfl.tensorboard) need tensorboardX, "
                       f"which cannot be imported ({reason}); install the extra: {INSTALL_HINT}") from None
    return FileWriter, Summary


def _number(value) -> bool:
    """A value TensorBoard can plot (bools and lists, such as the per-silo epsilon list, are left out)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def silo_scalars(row: dict) -> dict[str, float]:
    """TensorBoard tag -> value of one ``silos/silo_NN.jsonl`` row (keys the row lacks are skipped)."""
    values = {tag: float(row[key]) for tag, key in SILO_TAGS if _number(row.get(key))}
    if _number(row.get("wait_s")) and _number(row.get("link_s")):
        values["round_time/neighbour_wait_s"] = max(0.0, float(row["wait_s"]) - float(row["link_s"]))
    return values


def evaluation_scalars(result: dict) -> dict[str, float]:
    """TensorBoard tag -> value of one ``metrics.jsonl`` row, against rounds."""
    values = {key: float(result[key]) for key in EVAL_KEYS if _number(result.get(key))}
    values.update({f"clock/{key}": float(result[key]) for key in ("wall_s", "emulated_s") if _number(result.get(key))})
    return values


def emulated_step(result: dict) -> int | None:
    """The row's emulated time in whole milliseconds (TensorBoard steps are integers), or None without one."""
    value = result.get("emulated_s")
    if not _number(value) or not math.isfinite(value):
        return None
    return int(round(value * 1e3))


def clear_events(logdir: Path) -> None:
    """Remove the event files directly in ``logdir``, so a new writer does not show beside a stale one."""
    if logdir.is_dir():
        for path in logdir.glob(EVENT_PREFIX + "*"):
            path.unlink()


class _Writer:
    """One TensorBoard run folder, emptied of older event files when opened.

    Scalars of one step go out as one event whose summary holds one value per tag (TensorBoard reads each
    value as its own series), so a silo row costs one put on the writer thread's queue, not one per tag.
    """

    def __init__(self, logdir: Path, classes: tuple[type, type]) -> None:
        file_writer, self._summary = classes
        logdir.mkdir(parents=True, exist_ok=True)
        clear_events(logdir)
        self.logdir = logdir
        # tensorboardX also closes it at interpreter exit, so a run that never calls close() loses nothing
        self._writer = file_writer(str(logdir), max_queue=MAX_QUEUE, flush_secs=FLUSH_SECS)

    def scalars(self, values: dict[str, float], step: int, walltime: float | None) -> None:
        if values:
            summary = self._summary(value=[self._summary.Value(tag=tag, simple_value=value)
                                           for tag, value in values.items()])
            self._writer.add_summary(summary, global_step=step, walltime=walltime)

    def close(self) -> None:
        self._writer.close()  # drains the writer thread's queue: every event is on disk afterwards


class Sinks:
    """The TensorBoard writers of one silo process: its own, and on rank 0 the federation's.

    Built by :func:`open_sinks`; with neither writer (disabled) every call does nothing.
    """

    def __init__(self, silo: _Writer | None = None, federation: _Writer | None = None) -> None:
        self._silo = silo
        self._federation = federation
        self._last_row: tuple[int, float] | None = None  # (round, time) of the latest silo row
        self._last_emulated_ms: int | None = None

    @property
    def enabled(self) -> bool:
        return self._silo is not None or self._federation is not None

    def silo_row(self, row: dict) -> None:
        """One row of ``silos/silo_NN.jsonl``, as :meth:`dfl.silo.Silo.after_round` writes it."""
        if _number(row.get("round")) and _number(row.get("time")):
            self._last_row = (int(row["round"]), float(row["time"]))
        if self._silo is not None and _number(row.get("round")):
            self._silo.scalars(silo_scalars(row), int(row["round"]), _walltime(row.get("time")))

    def evaluation(self, result: dict, walltime: float | None = None) -> None:
        """One row of ``metrics.jsonl`` (rank 0); ``walltime`` defaults to that of the silo row of its round."""
        if self._federation is None or not _number(result.get("round")):
            return
        step = int(result["round"])
        if walltime is None and self._last_row is not None and self._last_row[0] == step:
            walltime = self._last_row[1]  # the evaluation ends the round that row reported
        self._federation.scalars(evaluation_scalars(result), step, walltime)
        ms = emulated_step(result)
        # Only a step past the last one: emulated time that did not advance (no link emulation, < 1 ms between
        # evaluations, an evaluation repeated on resume) would draw the line back over itself.
        if ms is not None and (self._last_emulated_ms is None or ms > self._last_emulated_ms):
            self._last_emulated_ms = ms
            metrics = {key: v for key, v in evaluation_scalars(result).items() if key in EVAL_KEYS}
            self._federation.scalars({f"{EMULATED_FAMILY}/{key}": v for key, v in metrics.items()}, ms, walltime)

    def close(self) -> None:
        """Write out everything pending and close the files; safe to call twice."""
        for writer in (self._silo, self._federation):
            if writer is not None:
                writer.close()
        self._silo = self._federation = None


def _walltime(value) -> float | None:
    return float(value) if _number(value) else None


def silo_name(rank: int) -> str:
    return f"silo_{rank:02d}"


def replay(sinks: Sinks, silo_rows: list[dict], evaluations: list[dict]) -> None:
    """Write JSONL rows through ``sinks``; evaluations take the wall time of the silo row of their round."""
    times = {row["round"]: float(row["time"]) for row in silo_rows if "round" in row and _number(row.get("time"))}
    for row in silo_rows:
        sinks.silo_row(row)
    for result in evaluations:
        sinks.evaluation(result, walltime=times.get(result.get("round")))


def open_sinks(run_dir: str | os.PathLike, rank: int, enabled: bool, *, resume: bool = False) -> Sinks:
    """The TensorBoard writers of silo ``rank`` under ``RUN_DIR/tensorboard`` (``output.tensorboard``).

    Disabled, it imports nothing and writes nothing. A fresh run replaces the folders' older event files.
    On resume (called after the JSONL sinks have dropped the rows past the resumed round) the event files
    are rewritten from this silo's JSONL, and on rank 0 from ``metrics.jsonl``, so that TensorBoard shows
    exactly the rows the JSONL holds, with no rounds twice.
    """
    if not enabled:
        return Sinks()
    classes = require()
    root = Path(run_dir) / "tensorboard"
    sinks = Sinks(_Writer(root / silo_name(rank), classes),
                  _Writer(root / "federation", classes) if rank == 0 else None)
    if resume:
        run_dir = Path(run_dir)
        rows = _rows(run_dir / "silos" / f"{silo_name(rank)}.jsonl")
        replay(sinks, rows, _rows(run_dir / "metrics.jsonl") if rank == 0 else [])
    return sinks


def _rows(path: Path) -> list[dict]:
    return read_jsonl(path) if path.is_file() else []


def convert(run_dir: str | os.PathLike, out: str | os.PathLike | None = None) -> tuple[Path, int, int]:
    """Event files of a finished run from its JSONL: returns (folder, silos, evaluations).

    The folders written are emptied of older event files first, so converting twice gives one copy.
    """
    run_dir = Path(run_dir)
    metrics_path = run_dir / "metrics.jsonl"
    if not metrics_path.is_file():
        raise DflError(f"{run_dir}: no metrics.jsonl; is this a dfl run directory?")
    classes = require()
    out = Path(out) if out else run_dir / "tensorboard"
    silo_files = sorted((run_dir / "silos").glob("silo_*.jsonl"))
    for path in silo_files:
        sinks = Sinks(silo=_Writer(out / path.stem, classes))
        replay(sinks, read_jsonl(path), [])
        sinks.close()
    evaluations = read_jsonl(metrics_path)
    sinks = Sinks(federation=_Writer(out / "federation", classes))
    replay(sinks, _rows(run_dir / "silos" / f"{silo_name(0)}.jsonl"), evaluations)  # its times only
    sinks.close()
    return out, len(silo_files), len(evaluations)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.tensorboard",
        description="TensorBoard event files from a dfl run directory's JSONL metrics, for runs made without "
                    "output.tensorboard (needs the tensorboard extra: tensorboardX).",
        epilog="example:\n  python -m dfl.tensorboard runs/demo     # writes runs/demo/tensorboard/\n"
               "  tensorboard --logdir runs/demo/tensorboard",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path,
                        help="run directory with metrics.jsonl and silos/ (output.dir of a finished dfl run)")
    parser.add_argument("--out", type=Path,
                        help="folder for the event files, one subfolder per silo plus federation/ "
                             "(default RUN_DIR/tensorboard; older event files there are replaced)")
    args = parser.parse_args(argv)
    out, silos, evaluations = convert(args.run_dir, args.out)
    print(f"wrote {out} ({silos} silos, {evaluations} evaluations); view with: tensorboard --logdir {out}")
    return 0


if __name__ == "__main__":
    run_cli(main)

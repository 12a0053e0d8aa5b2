"""Where a federation stands, read from its run directory, while it runs and after.

    dfl status runs/gaia            # or: python -m dfl.status runs/gaia
    dfl status runs/gaia --json     # the same, for scripts

Per silo: the last round it finished, its wall and emulated clocks, the
messages it rejected and its newest checkpoint; for the run: whether it is
running, finished or failed (and how), the latest evaluation of the federated
model, the last round every silo has a complete checkpoint for, and while it
runs an estimate of the time left from the recent round rate. It only reads
the files a run writes (``config.yaml``, ``silos/*.jsonl``, ``metrics.jsonl``,
``summary.json``, ``checkpoints/``, ``silos/*.exit.json``, ``failure.json``,
``.lock``) and never changes them, so it is safe beside a live run ("running"
means a live process holds the run's lock, see :mod:`dfl.rundir`).

The same description of a failure is what ``dfl run`` prints when a
federation fails (:func:`describe_record`, :func:`process_label`).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import yaml

from dfl import rundir
from dfl.errors import DflError, run_cli
from dfl.runlog import read_exit_records, read_jsonl

FAILURE_FILE = "failure.json"  # written by the launcher when torchrun reports a failure
RATE_WINDOW = 50  # recent rounds the time-left estimate is taken over


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def silo_labels(cfg: dict, num_silos: int) -> list[str]:
    """The topology's silo names, or ``silo N`` where the topology cannot be read from here."""
    from dfl import topology

    try:
        labels = list(topology.load(cfg["topology"]["name"]).labels)
    except (DflError, KeyError, OSError, TypeError):
        labels = []
    return labels if len(labels) == num_silos else [f"silo {i}" for i in range(num_silos)]


def process_label(name: str, labels: list[str]) -> str:
    """``silo_03`` -> ``silo 3 (Tokyo)``; ``server`` stays."""
    if name.startswith("silo_"):
        rank = int(name[len("silo_"):])
        label = labels[rank] if rank < len(labels) else ""
        return f"silo {rank} ({label})" if label and label != f"silo {rank}" else f"silo {rank}"
    return name


def describe_record(record: dict) -> str:
    """How a process failed, in words, from its exit record."""
    message = record.get("message", "")
    how = {"error": "exited with an error", "peer": "stopped on a neighbour", "group": "lost the group",
           "crash": "crashed"}.get(record.get("kind"), "failed")
    if record.get("kind") == "peer" and "(the peer is silent)" in message:
        how = "timed out on a neighbour"
    return f"{how}: {message}" if message else how


def _rate(rows: list[dict]) -> float | None:
    """Rounds per second over the last rows that carry a timestamp."""
    timed = [r for r in rows[-RATE_WINDOW:] if "time" in r]
    if len(timed) < 2 or timed[-1]["time"] <= timed[0]["time"]:
        return None
    return (timed[-1]["round"] - timed[0]["round"]) / (timed[-1]["time"] - timed[0]["time"])


def read_status(run_dir: str | os.PathLike, *, now: float | None = None) -> dict:
    """Everything ``dfl status`` shows, as a dict (what ``--json`` prints).

    Raises:
        DflError: ``run_dir`` is not a run directory (no ``config.yaml``).
    """
    from dfl import checkpoint

    run_dir = Path(run_dir)
    now = time.time() if now is None else now
    try:
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise DflError(f"{run_dir}: not a run directory (cannot read config.yaml: {exc})") from None
    rounds = int(cfg["train"]["rounds"])
    method = "sfl" if (run_dir / "server.jsonl").exists() else "dfl"
    files = sorted((run_dir / "silos").glob("silo_*.jsonl"))
    labels = silo_labels(cfg, len(files))

    silos = []
    for rank, path in enumerate(files):
        rows = read_jsonl(path)
        last = rows[-1] if rows else {}
        on_disk = checkpoint.rounds_on_disk(run_dir, rank)
        silos.append({"rank": rank, "name": labels[rank], "round": last.get("round"),
                      "wall_s": last.get("wall_s"), "emulated_s": last.get("emulated_s"),
                      "rejected": sum(r.get("rejected", 0) for r in rows),
                      "checkpoint": on_disk[-1] if on_disk else None,
                      "updated_s_ago": now - last["time"] if "time" in last else None, "_rate": _rate(rows)})

    complete = None
    if method == "dfl" and silos:
        try:
            complete = checkpoint.newest_loadable(run_dir, len(silos))[0]
        except DflError:
            complete = None
    evals = read_jsonl(run_dir / "metrics.jsonl") if (run_dir / "metrics.jsonl").exists() else []
    summary = _read_json(run_dir / "summary.json")
    failure = _read_json(run_dir / FAILURE_FILE)
    records = read_exit_records(run_dir)
    pid = rundir.holder(run_dir)

    done = [s["round"] for s in silos if s["round"] is not None]
    slowest = min(done) if len(done) == len(silos) and done else None
    if pid is not None:
        state, detail = "running", f"pid {pid}"
    elif failure is not None:
        state, detail = "failed", failure.get("first_failure", "")
    elif summary is not None and summary.get("final", summary).get("round") == rounds - 1:  # the last evaluation's
        state, detail = "finished", ""
    elif records:
        name, record = min(records.items(), key=lambda item: item[1].get("time", 0.0))
        state, detail = "failed", f"{process_label(name, labels)} {describe_record(record)}"
    else:
        state, detail = "stopped", "no process holds the run and it has no final summary (killed?)"

    eta = None
    if state == "running" and slowest is not None:
        rates = [s["_rate"] for s in silos if s["round"] == slowest and s["_rate"]]
        if rates:
            eta = (rounds - 1 - slowest) / min(rates)
    for s in silos:
        del s["_rate"]
    return {"run_dir": str(run_dir), "state": state, "detail": detail, "method": method, "rounds": rounds,
            "topology": cfg["topology"]["name"], "overlay": cfg["topology"].get("overlay"),
            "model": cfg["model"]["name"], "slowest_round": slowest, "complete_checkpoint": complete,
            "latest_eval": evals[-1] if evals else None, "eta_s": eta,
            "resume": f"dfl run --resume {run_dir}" if method == "dfl" and state in ("failed", "stopped") else None,
            "silos": silos}


def _num(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def format_status(st: dict) -> str:
    """The human-readable report of :func:`read_status`."""
    head = f"{st['run_dir']}: {st['state']}" + (f" ({st['detail']})" if st["detail"] else "")
    lines = [head, f"  {st['method']} on {st['topology']}/{st['overlay']}, {st['model']}, {st['rounds']} rounds"]
    slowest = st["slowest_round"]
    progress = ("no round finished yet" if slowest is None
                else f"every silo finished round {slowest} ({slowest + 1} of {st['rounds']} rounds)")
    if st["eta_s"] is not None:
        progress += f"; about {st['eta_s'] / 60:.1f} min left at the recent round rate"
    lines.append(f"  progress: {progress}")
    ev = st["latest_eval"]
    if ev is not None:
        per_silo = f"  per-silo {ev['per_silo_rmse']:.4f}" if ev.get("per_silo_rmse") is not None else ""
        lines.append(f"  latest evaluation: round {ev['round']}  RMSE {ev['rmse']:.4f}  EVA {ev['eva']:.3f}"
                     f"{per_silo}  (wall {ev['wall_s']:.1f} s, emulated {ev['emulated_s']:.2f} s)")
    if st["method"] == "dfl":
        ck = st["complete_checkpoint"]
        lines.append("  complete checkpoint: " + ("none yet" if ck is None else f"round {ck} on every silo"))
    if st["resume"]:
        lines.append(f"  resume with: {st['resume']}")
    lines.append(f"  {'silo':>4}  {'name':<16} {'round':>6} {'wall s':>9} {'emulated s':>11} {'rejected':>8} "
                 f"{'checkpoint':>10} {'updated':>9}")
    for s in st["silos"]:
        ago = "-" if s["updated_s_ago"] is None else f"{s['updated_s_ago']:.0f} s ago"
        rnd = "-" if s["round"] is None else s["round"]
        ck = "-" if s["checkpoint"] is None else s["checkpoint"]
        lines.append(f"  {s['rank']:>4}  {s['name'][:16]:<16} {rnd:>6} {_num(s['wall_s'], '.1f'):>9} "
                     f"{_num(s['emulated_s'], '.2f'):>11} {s['rejected']:>8} {ck:>10} {ago:>9}")
    lines.append("  (round numbers from 0, as in the metrics files and checkpoint names)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="dfl status", description="Show where a federation stands: per silo, its checkpoints, time left.",
        epilog="example: dfl status runs/demo")
    parser.add_argument("run_dir", type=Path, help="the run directory (output.dir of the run's config)")
    parser.add_argument("--json", action="store_true", help="print the status as one JSON object instead")
    args = parser.parse_args(argv)
    st = read_status(args.run_dir)
    print(json.dumps(st, indent=2) if args.json else format_status(st))
    return 0


if __name__ == "__main__":
    run_cli(main)

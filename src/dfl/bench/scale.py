"""Scale: start-up time, its phases, and what each silo really holds in memory, at growing silo counts.

    python -m dfl.bench.scale --topologies gaia,nws,geant [--launch fork,exec] [--rounds 5] [--out bench/scale.json]

Runs one short federation per topology and launch (DroNet on tiny synthetic
frames, one process per silo, all on this machine) and reads each silo's
process report (``silos/silo_NN.process.json``, see ``dfl.silo.write_process_report``).
Launches: ``fork``, the silos forked by :mod:`dfl.torchrun` from a launcher that
imported torch and dfl once (what ``dfl run`` does), and ``exec``, plain torchrun
starting a fresh interpreter per silo. Reported:

- start-up, launch to the first round, broken into phases (torchrun's own
  start, interpreter, imports, config, rendezvous, model and overlay, the
  second gloo group, data, the rest of set-up, waiting for the slowest silo):
  the median over silos and the slowest silo, in wall and CPU seconds. On few
  cores the silos start together and share them, so wall time per phase is
  mostly waiting; CPU seconds say what a phase costs.
- memory per silo at the first round and at the end: USS (pages the silo alone
  holds: what one more silo costs), PSS (shared pages split among sharers;
  their sum over silos is what the machine holds) and RSS (shared pages whole
  in each silo: the torch libraries once per silo, which overstates the total).
  The sum of PSS less the sum of USS is the shared part, held once; the
  projection of how many silos fit is ``(memory - reserve - shared) / USS``.
  The machine's available memory is also watched during the run: its drop is a
  measure that needs no accounting, and a run that would leave less than
  ``--min-free-gb`` is stopped.

Prints markdown tables with the number of cores.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from dfl import topology
from dfl.bench.common import federation, report, synth_sets
from dfl.errors import DflError, run_cli

#: Start-up phases, ``(label, from, to)`` between the process report's phase marks (``launch`` is the benchmark's).
PHASES = (
    ("launcher (torchrun; fork: and its imports)", "launch", "process_start"),
    ("interpreter", "process_start", "module_start"),
    ("imports", "module_start", "imports_done"),
    ("config", "imports_done", "config"),
    ("rendezvous", "config", "rendezvous"),
    ("model + overlay", "rendezvous", "model_overlay"),
    ("second gloo group", "model_overlay", "second_group"),
    ("data prepared (rank 0)", "second_group", "data_prepared"),
    ("data read", "data_prepared", "data_read"),
    ("rest of set-up", "data_read", "setup_done"),
    ("wait for the slowest", "setup_done", "first_round"),
)
#: Packages whose import the silos time (``dfl.silo._ImportClock``): torch is needed; the others should not be.
WATCHED = ("torch", "cv2", "matplotlib", "torch._dynamo")
MB = 2**20


class MemoryWatch:
    """Samples the machine's available memory while a federation runs; stops it below ``min_free_mb``.

    Stopping kills this process's own children (torchrun and its silos), by pid.
    """

    def __init__(self, min_free_mb: float, every_s: float = 0.5) -> None:
        self.min_free_mb, self.every_s = min_free_mb, every_s
        self.before_mb = psutil.virtual_memory().available / MB
        self.lowest_mb = self.before_mb
        self.tripped = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)

    def __enter__(self) -> MemoryWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _watch(self) -> None:
        while not self._stop.wait(self.every_s):
            available = psutil.virtual_memory().available / MB
            self.lowest_mb = min(self.lowest_mb, available)
            if available < self.min_free_mb and not self.tripped:
                self.tripped = True
                for child in psutil.Process().children(recursive=True):
                    try:
                        child.kill()
                    except psutil.NoSuchProcess:
                        pass


def read_reports(run_dir: Path, n: int) -> list[dict]:
    return [json.loads((run_dir / "silos" / f"silo_{r:02d}.process.json").read_text()) for r in range(n)]


def breakdown(reports: list[dict], launched: float) -> dict:
    """Per phase: wall seconds (median over silos, slowest silo) and CPU seconds (median)."""
    out = {}
    for label, start, end in PHASES:
        wall = np.array([r["phases"][end] - (launched if start == "launch" else r["phases"][start]) for r in reports])
        cpu = np.array([0.0 if start == "launch" else r["cpu_s"][end] - r["cpu_s"][start] for r in reports])
        out[label] = {"median_s": float(np.median(wall)), "max_s": float(wall.max()),
                      "cpu_median_s": float(np.median(cpu))}
    return out


def import_summary(reports: list[dict]) -> dict:
    """Per watched package: median import seconds (wall, CPU), and how many silos imported it before / after round 0."""
    out = {}
    for name in WATCHED:
        times = [r["imports_s"][name] for r in reports if name in r["imports_s"]]
        cpu = [r["imports_cpu_s"][name] for r in reports if name in r["imports_s"]]
        before = sum(1 for r in reports if r["imports_at"].get(name, np.inf) <= r["phases"]["first_round"])
        out[name] = {"median_s": float(np.median(times)) if times else None,
                     "cpu_median_s": float(np.median(cpu)) if cpu else None, "before_first_round": before,
                     "after_first_round": len(times) - before}
    return out


def memory_summary(reports: list[dict], total_mb: float, reserve_mb: float) -> dict:
    """USS / PSS / RSS per silo (mean, max) at the first round and the end; the shared part; how many silos fit."""
    out: dict = {}
    for when in ("first_round", "end"):
        for kind in ("uss", "pss", "rss"):
            values = np.array([r["memory_mb"][when][kind] for r in reports])
            out[f"{kind}_{when}_mean_mb"], out[f"{kind}_{when}_max_mb"] = float(values.mean()), float(values.max())
            out[f"{kind}_{when}_total_mb"] = float(values.sum())
    # each silo's larger USS (first round or end): what one more silo costs at its peak of the two
    uss = float(np.mean([max(r["memory_mb"]["first_round"]["uss"], r["memory_mb"]["end"]["uss"]) for r in reports]))
    shared = max(out[f"pss_{w}_total_mb"] - out[f"uss_{w}_total_mb"] for w in ("first_round", "end"))
    out.update(uss_per_silo_mb=uss, shared_mb=shared, machine_mb=total_mb, reserve_mb=reserve_mb,
               silos_fit=int((total_mb - reserve_mb - shared) // uss))
    return out


def run_scale(topo_name: str, *, rounds: int, input_size: int, data_dir: Path, run_dir: Path,
              reserve_mb: float = 2048.0, min_free_mb: float = 2048.0, launch: str = "fork") -> dict:
    n = topology.load(topo_name).num_silos
    sets = {"topology.overlay": "ring", "links.mode": "none", "model.name": "dronet",
            **synth_sets(data_dir / f"synth-{input_size}-{n}", input_size=input_size, frames=16, test_frames=32),
            "train.rounds": rounds, "train.batch_size": 8, "eval.every": rounds, "checkpoint.every": 0,
            "comm.timeout_s": 120}
    launched = time.time()
    with MemoryWatch(min_free_mb) as watch:
        try:
            seconds = federation(topo_name, sets, run_dir, fork=launch == "fork")
        except DflError:
            if watch.tripped:
                raise DflError(f"{topo_name}: stopped, the machine's available memory fell below "
                               f"{min_free_mb:.0f} MB (lowest {watch.lowest_mb:.0f} MB)") from None
            raise
    reports = read_reports(run_dir, n)
    startup = np.array([r["startup_s"] for r in reports])
    rss = np.array([r["peak_rss_mb"] for r in reports])
    first = max(r["phases"]["first_round"] for r in reports)
    return {"topology": topo_name, "silos": n, "launch": launch, "preloaded": reports[0].get("preloaded"),
            "total_s": seconds, "startup_max_s": float(startup.max()),
            "startup_mean_s": float(startup.mean()), "startup_per_silo_s": float(startup.max() / n),
            "rss_mean_mb": float(rss.mean()), "rss_max_mb": float(rss.max()), "rss_total_mb": float(rss.sum()),
            "launch_to_first_round_s": first - launched, "phases": breakdown(reports, launched),
            "imports": import_summary(reports),
            "memory": memory_summary(reports, psutil.virtual_memory().total / MB, reserve_mb),
            "available_before_mb": watch.before_mb, "available_lowest_mb": watch.lowest_mb}


def format_table(rows: list[dict]) -> str:
    """Start-up (process start to first round) and peak RSS: the table every result file has."""
    lines = ["| topology | silos | launch | start-up max (s) | start-up / silo (s) | peak RSS per silo (MB, mean / max) "
             "| total RSS (GB) | whole run (s) |", "|---|---:|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['topology']} | {r['silos']} | {launch_of(r)} | {r['startup_max_s']:.1f} | "
                     f"{r['startup_per_silo_s']:.2f} | "
                     f"{r['rss_mean_mb']:.0f} / {r['rss_max_mb']:.0f} | {r['rss_total_mb'] / 1024:.1f} | "
                     f"{r['total_s']:.0f} |")
    return "\n".join(lines)


def launch_of(row: dict) -> str:
    """How a row's silos were started (result files from before the forking launcher: exec)."""
    return row.get("launch", "exec")


def format_breakdown(rows: list[dict]) -> str:
    """Launch to first round, phase by phase: ``median / slowest (CPU median)`` seconds per topology."""
    head = " | ".join(f"{r['topology']} ({r['silos']}, {launch_of(r)})" for r in rows)
    lines = [f"| phase: wall s median / slowest (CPU s median) | {head} |", "|---" + "|---:" * len(rows) + "|"]
    for label, _, _ in PHASES:
        cells = [r["phases"][label] for r in rows]
        lines.append(f"| {label} | " + " | ".join(f"{c['median_s']:.2f} / {c['max_s']:.2f} ({c['cpu_median_s']:.2f})"
                                                   for c in cells) + " |")
    lines.append("| **launch to first round** | " + " | ".join(f"**{r['launch_to_first_round_s']:.1f}**"
                                                           for r in rows) + " |")
    lines.append("| imports in the launcher, once (fork) | " + " | ".join(
        f"{r['preloaded']['wall_s']:.2f} s ({r['preloaded']['cpu_s']:.2f} s CPU)" if r.get("preloaded") else "-"
        for r in rows) + " |")
    for name in WATCHED:
        cells = []
        for r in rows:
            i = r["imports"][name]
            took = "not imported" if i["median_s"] is None else f"{i['median_s']:.2f} s ({i['cpu_median_s']:.2f} s CPU)"
            cells.append(f"{took}; silos before / after first round {i['before_first_round']} / "
                         f"{i['after_first_round']}")
        lines.append(f"| import {name} (median) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_memory(rows: list[dict]) -> str:
    """USS / PSS / RSS per silo, the sum of PSS, the shared part and how many silos fit this machine."""
    lines = ["| topology | silos | launch | USS / PSS / RSS per silo at first round (MB, mean) | same at the end | "
             "Σ PSS (GB, end) | shared (MB) | available memory drop (GB) | silos that fit |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        m = r["memory"]
        at = [" / ".join(f"{m[f'{k}_{w}_mean_mb']:.0f}" for k in ("uss", "pss", "rss")) for w in ("first_round", "end")]
        lines.append(f"| {r['topology']} | {r['silos']} | {launch_of(r)} | {at[0]} | {at[1]} | "
                     f"{m['pss_end_total_mb'] / 1024:.2f} | "
                     f"{m['shared_mb']:.0f} | {(r['available_before_mb'] - r['available_lowest_mb']) / 1024:.2f} | "
                     f"{m['silos_fit']} |")
    m = rows[-1]["memory"]
    lines.append(f"\nSilos that fit: ({m['machine_mb'] / 1024:.1f} GB - {m['reserve_mb'] / 1024:.1f} GB reserve - "
                 f"shared) / USS per silo (the larger of first round and end).")
    return "\n".join(lines)


def format_rows(rows: list[dict]) -> str:
    """Every table the rows allow (result files written before the phase breakdown have only the first)."""
    parts = [format_table(rows)]
    full = [r for r in rows if "phases" in r]
    if full:
        parts += [format_breakdown(full), format_memory(full)]
    return "\n\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.scale", description=__doc__.splitlines()[0],
        epilog="example:\n  python -m dfl.bench.scale --topologies gaia,nws,geant --out bench/scale.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--topologies", default="gaia,nws,geant",
                        help="comma-separated topology names or .gml paths, one federation each "
                             "(default %(default)s)")
    parser.add_argument("--rounds", type=int, default=5, help="rounds per federation (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=32,
                        help="synthetic frames and DroNet's input are SIZE x SIZE pixels (default %(default)s)")
    parser.add_argument("--min-free-gb", type=float, default=2.0,
                        help="stop a federation when the machine's available memory falls below this, and keep "
                             "as much in reserve when projecting how many silos fit (default %(default)s)")
    parser.add_argument("--launch", default="fork,exec",
                        help="comma-separated: fork (dfl.torchrun, as dfl run starts silos), exec (plain torchrun, "
                             "a fresh interpreter per silo); one federation per topology and launch "
                             "(default %(default)s)")
    parser.add_argument("--out", type=Path, help="also write the result rows as JSON to this file")
    args = parser.parse_args(argv)
    launches = [w.strip() for w in args.launch.split(",") if w.strip()]
    if not launches or any(w not in ("fork", "exec") for w in launches):
        raise DflError(f"--launch {args.launch!r}: give fork, exec or both (fork,exec)")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.topologies.split(","):
            for launch in launches:
                rows.append(run_scale(name, rounds=args.rounds, input_size=args.input_size, data_dir=Path(tmp),
                                      run_dir=Path(tmp) / f"run-{name}-{launch}", reserve_mb=args.min_free_gb * 1024,
                                      min_free_mb=args.min_free_gb * 1024, launch=launch))
                print(format_table(rows[-1:]).splitlines()[-1], flush=True)
    report(rows, format_rows, f"DroNet {args.input_size}x{args.input_size}, {args.rounds} rounds, links off",
           args.out)
    return 0


if __name__ == "__main__":
    run_cli(main)

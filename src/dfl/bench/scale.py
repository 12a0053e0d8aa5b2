"""Scale: start-up time and resident memory per silo at growing silo counts.

    python -m dfl.bench.scale --topologies gaia,nws,geant [--rounds 5] [--input-size 32] [--out bench/scale.json]

Runs one short federation per topology (DroNet on tiny synthetic frames, one
process per silo, all on this machine) and reads each silo's process report:
start-up (process start to the first round: imports, rendezvous, data
loading) and peak resident memory. Prints a markdown table with the number of
cores; start-up per silo that stays flat as the count grows means start-up
grows no worse than linearly.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from dfl import topology
from dfl.bench.common import federation, report, synth_sets
from dfl.errors import run_cli


def run_scale(topo_name: str, *, rounds: int, input_size: int, data_dir: Path, run_dir: Path) -> dict:
    n = topology.load(topo_name).num_silos
    sets = {"topology.overlay": "ring", "links.mode": "none", "model.name": "dronet",
            **synth_sets(data_dir / f"synth-{input_size}-{n}", input_size=input_size, frames=16, test_frames=32),
            "train.rounds": rounds, "train.batch_size": 8, "eval.every": rounds, "checkpoint.every": 0,
            "comm.timeout_s": 120}
    seconds = federation(topo_name, sets, run_dir)
    reports = [json.loads((run_dir / "silos" / f"silo_{r:02d}.process.json").read_text()) for r in range(n)]
    startup = np.array([r["startup_s"] for r in reports])
    rss = np.array([r["peak_rss_mb"] for r in reports])
    return {"topology": topo_name, "silos": n, "total_s": seconds, "startup_max_s": float(startup.max()),
            "startup_mean_s": float(startup.mean()), "startup_per_silo_s": float(startup.max() / n),
            "rss_mean_mb": float(rss.mean()), "rss_max_mb": float(rss.max()), "rss_total_mb": float(rss.sum())}


def format_rows(rows: list[dict]) -> str:
    lines = ["| topology | silos | start-up max (s) | start-up / silo (s) | peak RSS per silo (MB, mean / max) "
             "| total RSS (GB) | whole run (s) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['topology']} | {r['silos']} | {r['startup_max_s']:.1f} | {r['startup_per_silo_s']:.2f} | "
                     f"{r['rss_mean_mb']:.0f} / {r['rss_max_mb']:.0f} | {r['rss_total_mb'] / 1024:.1f} | "
                     f"{r['total_s']:.0f} |")
    return "\n".join(lines)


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
    parser.add_argument("--out", type=Path, help="also write the result rows as JSON to this file")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.topologies.split(","):
            rows.append(run_scale(name, rounds=args.rounds, input_size=args.input_size, data_dir=Path(tmp),
                                  run_dir=Path(tmp) / f"run-{name}"))
            print(format_rows(rows[-1:]).splitlines()[-1], flush=True)
    report(rows, format_rows, f"DroNet {args.input_size}x{args.input_size}, {args.rounds} rounds, links off",
           args.out)
    return 0


if __name__ == "__main__":
    run_cli(main)

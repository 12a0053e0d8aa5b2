"""Runtime overhead: the cost of exchanging FADNet's flat buffer on loopback, links off.

    python -m dfl.bench.comm [--topologies gaia,nws] [--designs ring,complete] [--rounds 30]

Runs each federation with ``links.mode: none`` (no injected delay) and reads
every silo's per-round rows: the time spent in the exchange (posting sends,
waiting for the neighbours' messages and for its own sends to land), the
bytes that moved, and the share of a round spent communicating against
computing. On a shared machine the exchange time includes waiting for
neighbours that are still computing, so it is an upper bound on gloo's cost.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from dfl import topology
from dfl.bench.common import column, federation, report, silo_rows, synth_sets
from dfl.errors import run_cli


def measure(topo_name: str, design: str, *, rounds: int, input_size: int, data: Path, run_dir: Path) -> dict:
    sets = {"topology.overlay": design, "links.mode": "none", "model.name": "fadnet",
            **synth_sets(data, input_size=input_size, frames=32, test_frames=32),
            "train.rounds": rounds, "train.batch_size": 8, "eval.every": rounds, "checkpoint.every": 0}
    federation(topo_name, sets, run_dir)
    rows = silo_rows(run_dir)
    skip = min(5, rounds // 3)  # connection set-up happens in the first rounds
    exchange = column(rows, "wait_s")[:, skip:]
    compute = column(rows, "compute_wall_s")[:, skip:]
    moved = column(rows, "bytes_sent")[:, skip:] + column(rows, "bytes_received")[:, skip:]
    return {"topology": topo_name, "silos": topology.load(topo_name).num_silos, "design": design,
            "bytes_per_round_per_silo": float(moved.mean()),
            "exchange_ms_median": float(np.median(exchange) * 1e3), "compute_ms_median": float(np.median(compute) * 1e3),
            "mbytes_per_s": float(moved.sum() / exchange.sum() / 1e6),
            "comm_fraction": float(exchange.sum() / (exchange.sum() + compute.sum()))}


def format_rows(rows: list[dict]) -> str:
    lines = ["| topology | silos | design | exchange ms (median) | compute ms (median) | MB/s per silo | comm share |",
             "|---|---:|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['topology']} | {r['silos']} | {r['design']} | {r['exchange_ms_median']:.1f} | "
                     f"{r['compute_ms_median']:.1f} | {r['mbytes_per_s']:.0f} | {r['comm_fraction']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.comm", description=__doc__.splitlines()[0],
        epilog="example:\n"
               "  python -m dfl.bench.comm --topologies gaia,nws --designs ring,complete --rounds 30 "
               "--out bench/comm.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--topologies", default="gaia,nws",
                        help="comma-separated topology names or .gml paths; each runs once per design "
                             "(default %(default)s)")
    parser.add_argument("--designs", default="ring,complete",
                        help="comma-separated overlay designs: ring, mst, mbst, star, complete (default %(default)s)")
    parser.add_argument("--rounds", type=int, default=30,
                        help="rounds per federation; the first min(5, rounds/3) are left out as connection set-up "
                             "(default %(default)s)")
    parser.add_argument("--input-size", type=int, default=32,
                        help="synthetic frames and FADNet's input are SIZE x SIZE pixels (default %(default)s)")
    parser.add_argument("--out", type=Path, help="also write the result rows as JSON to this file")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for topo in args.topologies.split(","):
            n = topology.load(topo).num_silos
            for design in args.designs.split(","):
                rows.append(measure(topo, design, rounds=args.rounds, input_size=args.input_size,
                                    data=Path(tmp) / f"synth-{n}", run_dir=Path(tmp) / f"run-{topo}-{design}"))
                print(format_rows(rows[-1:]).splitlines()[-1], flush=True)
    report(rows, format_rows, f"FADNet at {args.input_size}x{args.input_size}, links off, {args.rounds} rounds",
           args.out)
    return 0


if __name__ == "__main__":
    run_cli(main)

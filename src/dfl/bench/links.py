"""Emulation fidelity: measured time per round against the overlay's Karp cycle time.

For each overlay design this runs a real federation (torchrun, one process per
silo, links emulated, compute measured) and compares, after a warm-up:

* the wall clock's time per round with the cycle time predicted from the
  compute times the silos measured (wall time of their local steps, which on
  a shared machine includes waiting for a core);
* the emulated clock's time per round with the cycle time predicted from the
  silos' measured CPU time per local step (what the emulated clock charges).

    python -m dfl.bench.links --topology gaia --designs ring,mst,star --rounds 40 --out bench/links.json

Writes a JSON report and prints a markdown table; ratios near 1 mean the link
layer delays messages as the ``d_o`` model says.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from dfl import delay, overlay, topology
from dfl.bench.common import column, federation, report, silo_rows, synth_sets
from dfl.errors import run_cli
from dfl.models import message_bits


def run_federation(topo_name: str, design: str, rounds: int, data_root: Path, run_dir: Path, input_size: int,
                   model: str, frames: int) -> None:
    sets = {"topology.overlay": design, "links.mode": "emulate", "links.compute_ms": "null", "model.name": model,
            **synth_sets(data_root, input_size=input_size, frames=frames, test_frames=64),
            "train.rounds": rounds, "eval.every": rounds, "eval.max_frames": 64, "checkpoint.every": 0}
    federation(topo_name, sets, run_dir)


def per_round(values: np.ndarray, warmup: int) -> float:
    """Seconds per round: least-squares slope of a clock over the rounds after the warm-up."""
    x = np.arange(len(values))[warmup:]
    return float(np.polyfit(x, values[warmup:], 1)[0])


def analyse(run_dir: Path, topo_name: str, design: str, warmup: int, model: str, input_size: int) -> dict:
    topo = topology.load(topo_name)
    rows = silo_rows(run_dir)
    wall, emulated = column(rows, "wall_s"), column(rows, "emulated_s")
    compute_wall_ms = np.array([np.mean([x["compute_wall_s"] for x in silo[warmup:]]) for silo in rows]) * 1e3
    compute_cpu_ms = np.array([np.mean([x["compute_s"] for x in silo[warmup:]]) for silo in rows]) * 1e3
    bits = message_bits(model, input_size)

    def predicted(compute_ms: np.ndarray) -> float:
        params = delay.DelayParams(model_bits=bits, compute_ms=tuple(compute_ms.tolist()))
        # DFL on any design, the star included, follows the max-plus recursion: Karp's cycle time
        return overlay.cycle_time(overlay.build(design, topo, params)).ms

    # the overlay is chosen with compute 0, as the silos do when they measure it
    wall_ms = np.mean([per_round(w, warmup) for w in wall]) * 1e3
    emu_ms = np.mean([per_round(e, warmup) for e in emulated]) * 1e3
    pred_wall, pred_emu = predicted(compute_wall_ms), predicted(compute_cpu_ms)
    return {"topology": topo_name, "design": design, "rounds": len(wall[0]), "warmup": warmup,
            "compute_wall_ms": float(compute_wall_ms.mean()), "compute_cpu_ms": float(compute_cpu_ms.mean()),
            "wall_ms_per_round": wall_ms, "predicted_wall_ms": pred_wall, "wall_ratio": wall_ms / pred_wall,
            "emulated_ms_per_round": emu_ms, "predicted_emulated_ms": pred_emu, "emulated_ratio": emu_ms / pred_emu}


def format_rows(rows: list[dict]) -> str:
    lines = ["| topology | design | compute wall / CPU (ms) | wall ms/round | predicted | ratio "
             "| emulated ms/round | predicted | ratio |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['topology']} | {r['design']} | {r['compute_wall_ms']:.1f} / {r['compute_cpu_ms']:.1f} | "
                     f"{r['wall_ms_per_round']:.1f} | {r['predicted_wall_ms']:.1f} | {r['wall_ratio']:.3f} | "
                     f"{r['emulated_ms_per_round']:.1f} | {r['predicted_emulated_ms']:.1f} | "
                     f"{r['emulated_ratio']:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.links", description=__doc__.splitlines()[0],
        epilog="example:\n"
               "  python -m dfl.bench.links --topology gaia --designs ring,mst,mbst,star,complete --rounds 30 "
               "--out bench/links-gaia.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--topology", default="gaia",
                        help="topology name (gaia, nws, geant, exodus, ebone) or a .gml path (default %(default)s)")
    parser.add_argument("--designs", default="ring",
                        help="comma-separated overlay designs, one federation each: ring, mst, mbst, star, complete "
                             "(default %(default)s)")
    parser.add_argument("--rounds", type=int, default=40, help="rounds per federation (default %(default)s)")
    parser.add_argument("--warmup", type=int, default=10,
                        help="first rounds left out of the time-per-round fit (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=32,
                        help="synthetic frames and model input are SIZE x SIZE pixels (default %(default)s)")
    parser.add_argument("--model", default="dronet",
                        help="model trained, dronet or fadnet; sets the message size (default %(default)s)")
    parser.add_argument("--frames", type=int, default=64,
                        help="synthetic training frames per silo (default %(default)s)")
    parser.add_argument("--data", type=Path,
                        help="synthetic data folder, generated if missing (default: "
                             "dfl-bench-synth-SIZE-SILOS-FRAMES in the temporary folder)")
    parser.add_argument("--out", type=Path, help="also write the result rows as JSON to this file")
    args = parser.parse_args(argv)
    n = topology.load(args.topology).num_silos
    data = args.data or Path(tempfile.gettempdir()) / f"dfl-bench-synth-{args.input_size}-{n}-{args.frames}"
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for design in args.designs.split(","):
            run_dir = Path(tmp) / design
            run_federation(args.topology, design, args.rounds, data, run_dir, args.input_size, args.model,
                           args.frames)
            rows.append(analyse(run_dir, args.topology, design, args.warmup, args.model, args.input_size))
            print(format_rows(rows[-1:]).splitlines()[-1], flush=True)
    report(rows, format_rows, f"{args.topology}, {args.model} at {args.input_size}x{args.input_size}, "
           f"{args.rounds} rounds, first {args.warmup} skipped", args.out)
    return 0


if __name__ == "__main__":
    run_cli(main)

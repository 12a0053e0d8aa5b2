"""Training throughput: dfl's one-process-per-silo runtime against a one-process simulation.

    python -m dfl.bench.throughput [--topology gaia] [--rounds 30] [--input-size 64] [--model fadnet]

The reference implementations of this kind of study simulate every silo one
after another in a single process: step silo 0, step silo 1, ..., then mix
all parameters as ``X <- A X``. :func:`simulate` is that loop (with torch's
default thread count, as such a script would run). The same data, model,
input size, batch size, overlay and rounds then run as a real federation with
links off. Both report training samples per second of all silos together
(start-up and evaluation excluded), measured in one run, with the ratio and
the number of cores.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import torch

from dfl import delay, mixing, overlay, topology
from dfl.bench.common import column, federation, silo_rows, synth_sets
from dfl.data import load_frames, partition
from dfl.dpasgd import LocalTrainer
from dfl.errors import run_cli
from dfl.flat import flatten_into
from dfl.models import build


def simulate(topo_name: str, design: str, model_name: str, data: Path, *, input_size: int, rounds: int,
             batch_size: int) -> float:
    """Samples per second of the sequential one-process simulation of DPASGD."""
    topo = topology.load(topo_name)
    n = topo.num_silos
    train = load_frames(data / "training", fmt="dronet", size=(input_size, input_size))
    parts = partition(train, n, method="by_sequence", seed=0)
    shape = (1, input_size, input_size)
    silos = []
    for rank in range(n):
        torch.manual_seed(0)
        model = build(model_name, shape)
        msg = flatten_into(model)
        silos.append((LocalTrainer(model, train.subset(parts[rank]), batch_size=batch_size, lr=1e-3, seed=rank), msg))
    g = overlay.build(design, topo, delay.DelayParams(model_bits=silos[0][1].nbytes * 8))
    a = torch.from_numpy(mixing.consensus_matrix(g)).float()
    t0 = time.perf_counter()
    for _ in range(rounds):
        for trainer, _ in silos:
            trainer.step()
        x = torch.stack([msg.params for _, msg in silos])
        mixed = a @ x
        with torch.no_grad():
            for (_, msg), row in zip(silos, mixed):
                msg.params.copy_(row)
    return n * batch_size * rounds / (time.perf_counter() - t0)


def multiprocess(topo_name: str, design: str, model_name: str, data: Path, *, input_size: int, rounds: int,
                 batch_size: int, frames: int, run_dir: Path) -> float:
    """Samples per second of the real federation (training time only, from the silos' wall clocks)."""
    sets = {"topology.overlay": design, "links.mode": "none", "model.name": model_name,
            **synth_sets(data, input_size=input_size, frames=frames, test_frames=32),
            "train.rounds": rounds, "train.batch_size": batch_size, "eval.every": rounds, "checkpoint.every": 0}
    federation(topo_name, sets, run_dir)
    wall = column(silo_rows(run_dir), "wall_s")
    return wall.shape[0] * batch_size * rounds / float(wall[:, -1].max())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.throughput", description=__doc__.splitlines()[0],
        epilog="example:\n  python -m dfl.bench.throughput --topology gaia --rounds 30 --out bench/throughput.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--topology", default="gaia",
                        help="topology name (gaia, nws, geant, exodus, ebone) or a .gml path (default %(default)s)")
    parser.add_argument("--design", default="ring",
                        help="overlay design: ring, mst, mbst, star or complete (default %(default)s)")
    parser.add_argument("--model", default="fadnet", help="model trained, dronet or fadnet (default %(default)s)")
    parser.add_argument("--rounds", type=int, default=30,
                        help="rounds of one local step, in both runtimes (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=64,
                        help="synthetic frames and model input are SIZE x SIZE pixels (default %(default)s)")
    parser.add_argument("--batch-size", type=int, default=32, help="minibatch size per silo (default %(default)s)")
    parser.add_argument("--frames", type=int, default=64,
                        help="synthetic training frames per silo (default %(default)s)")
    parser.add_argument("--out", type=Path, help="also write the result row as JSON to this file")
    args = parser.parse_args(argv)
    n = topology.load(args.topology).num_silos
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "synth"
        mp = multiprocess(args.topology, args.design, args.model, data, input_size=args.input_size, rounds=args.rounds,
                          batch_size=args.batch_size, frames=args.frames, run_dir=Path(tmp) / "run")
        sim = simulate(args.topology, args.design, args.model, data, input_size=args.input_size, rounds=args.rounds,
                       batch_size=args.batch_size)
    row = {"topology": args.topology, "silos": n, "design": args.design, "model": args.model,
           "input_size": args.input_size, "batch_size": args.batch_size, "rounds": args.rounds,
           "cores": os.cpu_count(), "simulation_threads": torch.get_num_threads(),
           "simulation_samples_per_s": sim, "dfl_samples_per_s": mp, "ratio": mp / sim}
    print(f"{os.cpu_count()} cores; {args.model} {args.input_size}x{args.input_size}, batch {args.batch_size}, "
          f"{n} silos on {args.topology}/{args.design}, {args.rounds} rounds, links off\n")
    print("| runtime | samples/s (all silos) |\n|---|---:|")
    print(f"| one-process simulation ({torch.get_num_threads()} threads) | {sim:.0f} |")
    print(f"| dfl, one process per silo | {mp:.0f} |")
    print(f"\nratio dfl / simulation: {mp / sim:.2f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(row, indent=2))
    return 0


if __name__ == "__main__":
    run_cli(main)

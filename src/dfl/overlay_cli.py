"""``python -m dfl.overlay`` (also ``dfl overlay``): every overlay design on a topology, as a table.

    python -m dfl.overlay --topology gaia [--model fadnet | --model-bits M] [--compute-ms Tc] [--json] [--save DIR]

The graph side (:mod:`dfl.overlay`, :mod:`dfl.multigraph`, :mod:`dfl.delay`,
:mod:`dfl.topology`) imports nothing above it; this module is where the table
reaches up to the models (a message's size) and to plotting (``--save``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import networkx as nx

from dfl import delay as dm
from dfl import multigraph as mg
from dfl.compress import ENCODINGS
from dfl.errors import run_cli
from dfl.overlay import DEFAULT_MODEL_BITS, DESIGNS, DRONET_PARAMETERS, build, round_ms
from dfl.topology import Topology, load


def table(topo: Topology, params: dm.DelayParams, *, t_max: int = mg.DEFAULT_T_MAX,
          rounds: int = mg.DEFAULT_ROUNDS) -> list[dict]:
    """One row per design: edges, max degrees, round time and speed-up over star.

    The multigraph's row also has ``t_max``, ``states`` (S), ``multiplicities`` (per ring
    edge, in ring order), ``isolated_per_round`` and ``reference_round_ms`` (the reference
    code's accounting); its ``cycle_time_ms`` is the mean round time over ``rounds`` rounds.
    """
    overlays = {name: build(name, topo, params, t_max=t_max) for name in DESIGNS}
    star_ms = round_ms(overlays["star"])
    rows = []
    for name, g in overlays.items():
        row = {
            "design": name,
            "edges": g.number_of_edges(),
            "max_in_degree": max(d for _, d in g.in_degree),
            "max_out_degree": max(d for _, d in g.out_degree),
        }
        if name == "multigraph":
            s = mg.summarize(g, rounds)
            row.update(cycle_time_ms=s.mean_round_ms, t_max=s.t_max, states=s.states,
                       multiplicities=list(s.multiplicities), isolated_per_round=s.isolated_per_round,
                       reference_round_ms=s.reference_round_ms, rounds=rounds)
        else:
            row["cycle_time_ms"] = round_ms(g)
        row["speedup_vs_star"] = star_ms / row["cycle_time_ms"]
        rows.append(row)
    return rows


def format_table(topo: Topology, params: dm.DelayParams, rows: list[dict]) -> str:
    tc = params.compute_ms if not isinstance(params.compute_ms, tuple) else "per-silo"
    lines = [
        f"{topo.name} ({topo.num_silos} silos): M = {params.model_bits:,.0f} bits, Tc = {tc} ms, "
        f"s = {params.local_steps}, access {params.access_up_gbps:g} Gbit/s, core {params.core_gbps:g} Gbit/s",
        "",
        "| design | edges | max in/out degree | cycle time (ms) | speed-up vs star |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['design']} | {r['edges']} | {r['max_in_degree']}/{r['max_out_degree']} | "
                     f"{r['cycle_time_ms']:.1f} | {r['speedup_vs_star']:.2f} |")
    for r in rows:
        if r["design"] == "multigraph":
            lines += ["", f"multigraph: t_max {r['t_max']}, {r['states']} states, multiplicities "
                          f"{' '.join(map(str, r['multiplicities']))} (ring order), {r['isolated_per_round']:.2f} "
                          f"isolated silos per round; mean round time over {r['rounds']:,} rounds "
                          f"{r['cycle_time_ms']:.1f} ms as dfl runs it, {r['reference_round_ms']:.1f} ms by the "
                          "reference code's accounting"]
    return "\n".join(lines)


def save(overlays: dict[str, nx.DiGraph], topo: Topology, out: Path) -> list[Path]:
    """Write each overlay as GML and, with matplotlib installed, a PNG drawing."""
    from dfl.topology import write_gml

    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, g in overlays.items():
        path = out / f"{topo.name}-{name}.gml"
        write_gml(g, path)
        written.append(path)
    try:
        from dfl.plot import draw_overlay
    except ImportError:  # matplotlib is an optional extra
        return written
    for name, g in overlays.items():
        path = out / f"{topo.name}-{name}.png"
        draw_overlay(topo, g, path)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.overlay", description="Compare overlay designs on a topology.",
        epilog="examples:\n"
               "  python -m dfl.overlay --topology gaia --model fadnet\n"
               "  python -m dfl.overlay --topology nws --model-bits 44961717 --compute-ms 25.4\n"
               "  python -m dfl.overlay --topology gaia --model fadnet --json --save runs/overlays-gaia\n"
               "  python -m dfl.overlay --topology gaia --model fadnet --compression bf16 --t-max 5",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--topology", default="gaia",
                        help="built-in name (gaia, nws, geant, exodus, ebone) or a .gml path (default %(default)s)")
    parser.add_argument("--model-bits", type=float, default=DEFAULT_MODEL_BITS,
                        help=f"message size M in bits (default: DroNet's {DRONET_PARAMETERS:,} float32 parameters)")
    parser.add_argument("--model", choices=("dronet", "fadnet"),
                        help="take M from this model's real message (parameters plus header) instead")
    parser.add_argument("--compression", choices=ENCODINGS, default="none",
                        help="with --model: M of the message as this encoding puts it on the wire (default %(default)s)")
    parser.add_argument("--t-max", type=int, default=mg.DEFAULT_T_MAX,
                        help="multigraph: the most rounds between two uses of an edge (default %(default)s)")
    parser.add_argument("--rounds", type=int, default=mg.DEFAULT_ROUNDS,
                        help="multigraph: rounds its mean round time is taken over (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=200,
                        help="input size in pixels (SIZE x SIZE, one channel) for --model (default %(default)s)")
    parser.add_argument("--compute-ms", type=float, default=4.9,
                        help="Tc, compute time per local step in ms (default %(default)s)")
    parser.add_argument("--local-steps", type=int, default=1,
                        help="s, local steps per round (default %(default)s)")
    parser.add_argument("--access-gbps", type=float, default=10.0,
                        help="access-link capacity in Gbit/s, up and down (default %(default)s)")
    parser.add_argument("--core-gbps", type=float, default=1.0,
                        help="core-path capacity in Gbit/s before sharing by hops (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON instead of the table")
    parser.add_argument("--save", type=Path,
                        help="write each overlay to this folder as TOPOLOGY-DESIGN.gml, and .png with matplotlib")
    args = parser.parse_args(argv)
    if args.t_max < 1:
        parser.error(f"--t-max must be >= 1, got {args.t_max}")
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.compression != "none" and not args.model:
        parser.error("--compression needs --model (the encoded size follows from the parameter count)")
    if args.model:
        from dfl.models import message_bits

        args.model_bits = message_bits(args.model, args.input_size, encoding=args.compression)
    params = dm.DelayParams(model_bits=args.model_bits, compute_ms=args.compute_ms, local_steps=args.local_steps,
                            access_up_gbps=args.access_gbps, access_dn_gbps=args.access_gbps,
                            core_gbps=args.core_gbps)
    topo = load(args.topology)
    rows = table(topo, params, t_max=args.t_max, rounds=args.rounds)
    print(json.dumps(rows, indent=2) if args.json else format_table(topo, params, rows))
    if args.save:
        overlays = {name: build(name, topo, params, t_max=args.t_max) for name in DESIGNS}
        for path in save(overlays, topo, args.save):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    run_cli(main)

"""Time to accuracy: ring against multigraph, float32 against bf16 messages, on real federations.

    python -m dfl.bench.overlays [--data DIR] [--topologies gaia,nws] [--rounds 300] [--out bench/overlays]

For each topology, four federations train the same model on the same data for the
same number of rounds (the budget): ``ring``, ``multigraph``, ``ring+bf16`` and
``multigraph+bf16``, with the base config's training settings (default
``launch/real.yaml``, the settings tuned on real frames). Each is judged the way a
user would: the emulated seconds until the federated model first reaches the
ring's final test RMSE (evaluations every ``--eval-every`` rounds, so the figure
is the first evaluation at or below it), beside the final RMSE, the mean emulated
round time and the bytes each silo sent. Writes ``overlays.json`` and
``overlays.png`` (RMSE against emulated time, one panel per topology).

The data default is the HMB_3 development set beside the checkout when it exists
(``../shared/data/udacity_hmb3_dev``), else a synthetic set is generated.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path


from dfl import assets
from dfl.bench.common import column, federation, silo_rows, synth_sets
from dfl.bench.convergence import time_to
from dfl.errors import DflError, run_cli
from dfl.runlog import read_jsonl

VARIANTS = {"ring": ("ring", "none"), "multigraph": ("multigraph", "none"),
            "ring+bf16": ("ring", "bf16"), "multigraph+bf16": ("multigraph", "bf16")}
DEV_DATA = Path("../shared/data/udacity_hmb3_dev")


def summarise(curves: dict[str, dict[str, list[dict]]], traffic: dict[str, dict[str, float]]) -> dict:
    """Per topology: the ring's final RMSE as the target, and each variant's time to it."""
    out = {}
    for topo, runs in curves.items():
        target = runs["ring"][-1]["rmse"]
        ring_time = time_to(runs["ring"], target, "emulated_s")
        rows = {}
        for name, rows_ in runs.items():
            last = rows_[-1]
            reached = time_to(rows_, target, "emulated_s")
            rows[name] = {"final_rmse": last["rmse"], "final_eva": last.get("eva"), "emulated_s": last["emulated_s"],
                          "wall_s": last["wall_s"], "round_ms": 1e3 * last["emulated_s"] / (last["round"] + 1),
                          "emulated_to_target_s": reached,
                          "over_ring": None if reached is None or not ring_time else reached / ring_time,
                          "mb_sent_per_silo": traffic[topo][name]}
        out[topo] = {"target_rmse": target, "runs": rows}
    return out


def format_summary(s: dict, budget: str) -> str:
    lines = [budget, ""]
    for topo, t in s.items():
        lines += [f"{topo}: target = the ring's final RMSE {t['target_rmse']:.4f}", "",
                  "| variant | final RMSE | emulated s to target | vs ring | ms per round | MB sent per silo |",
                  "|---|---:|---:|---:|---:|---:|"]
        for name, r in t["runs"].items():
            reached = "not reached" if r["emulated_to_target_s"] is None else f"{r['emulated_to_target_s']:.1f}"
            ratio = "" if r["over_ring"] is None else f"{r['over_ring']:.2f}x"
            lines.append(f"| {name} | {r['final_rmse']:.4f} | {reached} | {ratio} | {r['round_ms']:.1f} | "
                         f"{r['mb_sent_per_silo']:.0f} |")
        lines.append("")
    return "\n".join(lines).rstrip()


def plot(curves: dict[str, dict[str, list[dict]]], s: dict, path: Path) -> bool:
    try:
        import matplotlib
    except ImportError:
        return False
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(5.2 * len(curves), 3.8), dpi=100, squeeze=False)
    for ax, (topo, runs) in zip(axes[0], curves.items()):
        for name, rows in runs.items():
            ax.plot([r["emulated_s"] for r in rows], [r["rmse"] for r in rows], marker="o", ms=3, label=name)
        ax.axhline(s[topo]["target_rmse"], color="grey", lw=0.8, ls="--")
        ax.set_title(f"{topo}: FADNet, time to the ring's final RMSE")
        ax.set_xlabel("emulated wall-clock time (s)")
        ax.set_ylabel("test RMSE (federated average)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.overlays", description=__doc__.splitlines()[0],
        epilog="examples:\n  python -m dfl.bench.overlays --topologies gaia,nws --rounds 300 --out bench/overlays\n"
               "  python -m dfl.bench.overlays --data MY_DRIVES --format dronet --variants ring,multigraph",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path,
                        help=f"recordings (default {DEV_DATA} when it exists, else a generated synthetic set)")
    parser.add_argument("--format", default="dronet", help="data.format of --data (default %(default)s)")
    parser.add_argument("--config", type=Path, default=assets.path("launch", "real.yaml"),
                        help="base run config: training settings of every run (default launch/real.yaml)")
    parser.add_argument("--topologies", default="gaia,nws", help="comma-separated topologies (default %(default)s)")
    parser.add_argument("--variants", default=",".join(VARIANTS),
                        help=f"comma-separated variants, ring first: {', '.join(VARIANTS)} (default all)")
    parser.add_argument("--rounds", type=int, default=300, help="rounds of every run, the budget (default %(default)s)")
    parser.add_argument("--eval-every", type=int, default=15, help="evaluate every K rounds (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=64, help="frames are SIZE x SIZE (default %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("bench/overlays"),
                        help="folder for overlays.json, overlays.png and the runs (default %(default)s)")
    args = parser.parse_args(argv)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants or variants[0] != "ring":
        raise DflError(f"--variants must start with ring and name only {', '.join(VARIANTS)}; got {args.variants}")
    sets = {"data.input_size": args.input_size, "train.rounds": args.rounds, "eval.every": args.eval_every,
            "checkpoint.every": 0, "links.mode": "emulate", "links.compute_ms": "null"}
    data = args.data if args.data is not None else (DEV_DATA if DEV_DATA.is_dir() else None)
    if data is None:
        data = Path(tempfile.gettempdir()) / f"dfl-bench-synth-{args.input_size}-22-150"
        sets.update(synth_sets(data, input_size=args.input_size, frames=150, test_frames=400),
                    **{"data.synth_sequences": 22})
    else:
        sets.update({"data.root": str(data), "data.format": args.format})
    args.out.mkdir(parents=True, exist_ok=True)
    curves: dict[str, dict[str, list[dict]]] = {}
    traffic: dict[str, dict[str, float]] = {}
    for topo in [t.strip() for t in args.topologies.split(",") if t.strip()]:
        curves[topo], traffic[topo] = {}, {}
        for name in variants:
            design, encoding = VARIANTS[name]
            run_dir = args.out / "runs" / f"{topo}-{name.replace('+', '-')}"
            print(f"{topo} {name}: training {args.rounds} rounds ...", flush=True)
            federation(topo, {**sets, "topology.overlay": design, "comm.compression": encoding}, run_dir,
                       config=args.config)
            curves[topo][name] = read_jsonl(run_dir / "metrics.jsonl")
            traffic[topo][name] = float(column(silo_rows(run_dir), "bytes_sent").sum(axis=1).mean() / 1e6)
            print(f"  final RMSE {curves[topo][name][-1]['rmse']:.4f} at {curves[topo][name][-1]['emulated_s']:.1f} "
                  "emulated s", flush=True)
    summary = summarise(curves, traffic)
    budget = (f"{os.cpu_count()} cores; FADNet {args.input_size}x{args.input_size}, {args.rounds} rounds each "
              f"(base config {args.config.name}, data {data}), evaluated every {args.eval_every} rounds")
    (args.out / "overlays.json").write_text(json.dumps({"budget": budget, "summary": summary, "curves": curves},
                                                       indent=2))
    plot(curves, summary, args.out / "overlays.png")
    print(f"\n{format_summary(summary, budget)}")
    return 0


if __name__ == "__main__":
    run_cli(main)

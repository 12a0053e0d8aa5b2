"""Wall-clock convergence: FADNet by DFL on gaia and nws, and by SFL on gaia, same data and budget.

    python -m dfl.bench.convergence [--data DIR] [--rounds 120] [--input-size 64] [--out bench/convergence]

All three train the same model on the same synthetic set (22 sequences, so
gaia's 11 silos hold two each and nws's 22 one each), for the same number of
rounds, evaluated every few rounds. For each it reports the emulated and the
wall time to reach a target RMSE (default: what SFL reaches at the end of its
budget), the final RMSE and rounds per emulated second, and the DFL/SFL
time-to-target ratios. Writes ``convergence.json`` and ``convergence.png``
(RMSE against emulated time, and against rounds).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from dfl.bench.common import federation, machine, synth_sets
from dfl.errors import run_cli
from dfl.runlog import read_jsonl

RUNS = (("DFL", "gaia", "dfl"), ("DFL", "nws", "dfl"), ("SFL", "gaia", "sfl"))


def time_to(rows: list[dict], target: float, key: str) -> float | None:
    """The first time (``key``) at which the RMSE is at or below ``target``."""
    for r in rows:
        if r["rmse"] <= target:
            return r[key]
    return None


def summarise(curves: dict[str, list[dict]], target: float | None) -> dict:
    if target is None:
        target = curves["SFL gaia"][-1]["rmse"]
    out = {"target_rmse": target, "runs": {}}
    for name, rows in curves.items():
        last = rows[-1]
        out["runs"][name] = {"final_rmse": last["rmse"], "emulated_s": last["emulated_s"], "wall_s": last["wall_s"],
                             "rounds_per_emulated_s": (last["round"] + 1) / last["emulated_s"],
                             "emulated_to_target_s": time_to(rows, target, "emulated_s"),
                             "wall_to_target_s": time_to(rows, target, "wall_s")}
    sfl = out["runs"]["SFL gaia"]
    for name, r in out["runs"].items():
        if name.startswith("DFL") and r["emulated_to_target_s"] and sfl["emulated_to_target_s"]:
            r["dfl_over_sfl_emulated"] = r["emulated_to_target_s"] / sfl["emulated_to_target_s"]
            r["dfl_over_sfl_wall"] = r["wall_to_target_s"] / sfl["wall_to_target_s"]
    return out


def plot(curves: dict[str, list[dict]], target: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), dpi=100)
    for name, rows in curves.items():
        axes[0].plot([r["emulated_s"] for r in rows], [r["rmse"] for r in rows], marker="o", ms=3, label=name)
        axes[1].plot([r["round"] + 1 for r in rows], [r["rmse"] for r in rows], marker="o", ms=3, label=name)
    for ax, label in zip(axes, ("emulated wall-clock time (s)", "communication round")):
        ax.axhline(target, color="grey", lw=0.8, ls="--")
        ax.set_xlabel(label)
        ax.set_ylabel("test RMSE (federated average)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("FADNet convergence: DFL (ring) on gaia and nws vs SFL on gaia")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def format_summary(s: dict) -> str:
    lines = [f"Target RMSE {s['target_rmse']:.4f} (SFL's final value unless given).", "",
             "| run | final RMSE | emulated s to target | wall s to target | rounds / emulated s | DFL/SFL (emulated) |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, r in s["runs"].items():
        fmt = lambda v: "not reached" if v is None else f"{v:.1f}"  # noqa: E731
        ratio = f"{r['dfl_over_sfl_emulated']:.2f}" if "dfl_over_sfl_emulated" in r else ""
        lines.append(f"| {name} | {r['final_rmse']:.4f} | {fmt(r['emulated_to_target_s'])} | "
                     f"{fmt(r['wall_to_target_s'])} | {r['rounds_per_emulated_s']:.2f} | {ratio} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.bench.convergence", description=__doc__.splitlines()[0],
        epilog="example:\n  python -m dfl.bench.convergence --rounds 120 --out bench/convergence",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path,
                        help="synthetic set with 22 sequences, generated if missing (default: "
                             "dfl-bench-synth-SIZE-22-FRAMES in the temporary folder)")
    parser.add_argument("--rounds", type=int, default=120,
                        help="communication rounds of each of the three runs (default %(default)s)")
    parser.add_argument("--eval-every", type=int, default=10,
                        help="evaluate the test RMSE every K rounds (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=64,
                        help="frames are SIZE x SIZE pixels (default %(default)s)")
    parser.add_argument("--frames", type=int, default=150,
                        help="training frames per sequence when the set is generated (default %(default)s)")
    parser.add_argument("--target", type=float, help="target test RMSE (default: SFL's final RMSE)")
    parser.add_argument("--out", type=Path, default=Path("bench/convergence"),
                        help="folder for convergence.json, convergence.png and the runs in OUT/runs/ "
                             "(default %(default)s)")
    args = parser.parse_args(argv)
    data = args.data or Path(tempfile.gettempdir()) / f"dfl-bench-synth-{args.input_size}-22-{args.frames}"
    args.out.mkdir(parents=True, exist_ok=True)
    sets = {"model.name": "fadnet", "topology.overlay": "ring", "links.mode": "emulate", "links.compute_ms": "null",
            **synth_sets(data, input_size=args.input_size, frames=args.frames, test_frames=400),
            "data.synth_sequences": 22,
            "train.rounds": args.rounds, "eval.every": args.eval_every, "checkpoint.every": 0}
    curves = {}
    for method, topo, kind in RUNS:
        name = f"{method} {topo}"
        run_dir = args.out / "runs" / f"{kind}-{topo}"
        print(f"{name}: training {args.rounds} rounds ...", flush=True)
        federation(topo, sets, run_dir, method=kind)
        curves[name] = read_jsonl(run_dir / "metrics.jsonl")
    summary = summarise(curves, args.target)
    summary.update(cores=os.cpu_count(), rounds=args.rounds, input_size=args.input_size, model="fadnet")
    (args.out / "convergence.json").write_text(json.dumps({"summary": summary, "curves": curves}, indent=2))
    plot(curves, summary["target_rmse"], args.out / "convergence.png")
    print(f"\n{machine()}; FADNet {args.input_size}x{args.input_size}, {args.rounds} rounds\n")
    print(format_summary(summary))
    return 0


if __name__ == "__main__":
    run_cli(main)

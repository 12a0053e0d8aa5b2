"""Time to accuracy: ring against multigraph, float32 against bf16 messages, on real federations.

    python -m dfl.bench.overlays [--data DIR] [--topologies gaia,nws] [--rounds 200] [--budget emulated|rounds]
                                 [--out bench/overlays]

For each topology, four federations train the same model on the same data:
``ring``, ``multigraph``, ``ring+bf16`` and ``multigraph+bf16``, with the base
config's training settings (default ``launch/real.yaml``, the settings tuned on
real frames). The budget is either the same number of rounds for all
(``--budget rounds``) or the same emulated time (``--budget emulated``, the
default): the ring trains ``--rounds`` rounds, and every other variant as many
rounds as fit in the ring's emulated time, from its predicted round time (the
max-plus clock of its overlay with the ring run's compute per round). The
emulated clock counts a configured compute time (``--compute-ms``, default 10 ms
a step, about a GPU's for this model), so the figures do not move with this
machine's load; ``--compute-ms null`` counts each silo's CPU time instead.
Each is judged the way a user would: the emulated seconds until the federated
model reaches the ring's final test RMSE (evaluations every ``--eval-every``
rounds): the first evaluation at or below it, and the first from which every
later one stays there (the headline, as one evaluation can dip by luck), beside
the final RMSE, the mean emulated round time and the bytes each silo sent. Writes
``overlays.json`` and ``overlays.png`` (RMSE against emulated time, one panel per
topology).

The data default is the HMB_3 development set beside the checkout when it exists
(``../shared/data/udacity_hmb3_dev``), else a synthetic set is generated.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path


import numpy as np

from dfl import assets
from dfl.bench.common import column, federation, machine, silo_rows, synth_sets
from dfl.bench.convergence import time_to
from dfl.errors import DflError, run_cli
from dfl.runlog import read_jsonl

VARIANTS = {"ring": ("ring", "none"), "multigraph": ("multigraph", "none"),
            "ring+bf16": ("ring", "bf16"), "multigraph+bf16": ("multigraph", "bf16")}
DEV_DATA = Path("../shared/data/udacity_hmb3_dev")


def rounds_in_ring_time(ring_dir: Path, topo: str, sets: dict, base: Path) -> int:
    """How many rounds of the variant ``sets`` fit in the ring run's emulated time.

    The variant's round time is predicted by the max-plus clock of its overlay (built as its
    silos will build it) with each silo's compute per round as the ring run measured it.
    """
    from dfl import config, multigraph, topology
    from dfl.comm import build_overlay
    from dfl.models import build, count_parameters

    rows = silo_rows(ring_dir)
    if not rows:
        raise DflError(f"{ring_dir}: no ring run to take the emulated budget from (run the ring first)")
    ring_s = max(silo[-1]["emulated_s"] for silo in rows)
    cfg = config.load_config(base, [f"{k}={v}" for k, v in sets.items()] + [f"topology.name={topo}"])
    if cfg.links.compute_ms is not None:  # the emulated clock counts the configured Tc
        compute_ms = np.full(len(rows), cfg.train.local_steps * cfg.links.compute_ms)
    else:  # each silo's CPU time per round, as the ring run measured it
        compute_ms = 1e3 * column(rows, "compute_s").mean(axis=1)
    numel = count_parameters(build(cfg.model.name, (cfg.data.channels, cfg.data.input_size, cfg.data.input_size)))
    g = build_overlay(cfg, topology.load(topo), numel)
    per_round_ms = multigraph.mean_round_ms(g, len(rows[0]), compute_ms)
    return max(1, round(1e3 * ring_s / per_round_ms))


def same_run(run_dir: Path, sets: dict) -> bool:
    """Whether ``run_dir`` holds a finished run with these overlay, compression and round settings."""
    import yaml

    try:
        saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    except (OSError, yaml.YAMLError):
        return False
    return ((run_dir / "summary.json").is_file() and saved["topology"]["overlay"] == sets["topology.overlay"]
            and saved["comm"]["compression"] == sets["comm.compression"]
            and saved["train"]["rounds"] == sets["train.rounds"])


def held_from(rows: list[dict], target: float, key: str) -> float | None:
    """The first time (``key``) from which every later evaluation is at or below ``target``.

    Test RMSE between evaluations moves by a few thousandths either way, so the first
    evaluation that dips to a target can be luck; this one is where the model stays.
    """
    held = None
    for r in rows:
        if r["rmse"] <= target:
            held = r[key] if held is None else held
        else:
            held = None
    return held


def summarise(curves: dict[str, dict[str, list[dict]]], traffic: dict[str, dict[str, float]]) -> dict:
    """Per topology: the ring's final RMSE as the target, and each variant's time to it.

    ``emulated_to_target_s`` is the first evaluation at or below the target, ``held_s`` the
    first from which it stays there, and ``over_ring`` the ratio of ``held_s`` to the ring's.
    """
    out = {}
    for topo, runs in curves.items():
        target = runs["ring"][-1]["rmse"]
        ring_held = held_from(runs["ring"], target, "emulated_s")
        rows = {}
        for name, rows_ in runs.items():
            last = rows_[-1]
            held = held_from(rows_, target, "emulated_s")
            rows[name] = {"final_rmse": last["rmse"], "final_eva": last.get("eva"), "emulated_s": last["emulated_s"],
                          "wall_s": last["wall_s"], "round_ms": 1e3 * last["emulated_s"] / (last["round"] + 1),
                          "emulated_to_target_s": time_to(rows_, target, "emulated_s"), "held_s": held,
                          "over_ring": None if held is None or not ring_held else held / ring_held,
                          "mb_sent_per_silo": traffic[topo][name]}
        out[topo] = {"target_rmse": target, "runs": rows}
    return out


def format_summary(s: dict, budget: str) -> str:
    lines = [budget, ""]
    for topo, t in s.items():
        lines += [f"{topo}: target = the ring's final RMSE {t['target_rmse']:.4f}", "",
                  "| variant | rounds | final RMSE | emulated s | first at target (s) | held at target from (s) "
                  "| vs ring | ms per round | MB sent per silo |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for name, r in t["runs"].items():
            def when(v):
                return "not reached" if v is None else f"{v:.1f}"
            ratio = "" if r["over_ring"] is None else f"{r['over_ring']:.2f}x"
            lines.append(f"| {name} | {r.get('rounds', '')} | {r['final_rmse']:.4f} | {r['emulated_s']:.1f} | "
                         f"{when(r['emulated_to_target_s'])} | {when(r['held_s'])} | {ratio} | {r['round_ms']:.1f} | "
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
        epilog="examples:\n  python -m dfl.bench.overlays --topologies gaia,nws --rounds 200 --out bench/overlays\n"
               "  python -m dfl.bench.overlays --budget rounds --rounds 200 --out bench/overlays-rounds\n"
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
    parser.add_argument("--rounds", type=int, default=200, help="rounds of the ring run (default %(default)s)")
    parser.add_argument("--budget", choices=("emulated", "rounds"), default="emulated",
                        help="emulated: every variant gets the ring's emulated time; rounds: every variant "
                             "--rounds rounds (default %(default)s)")
    parser.add_argument("--reuse", action="store_true",
                        help="keep a run already in OUT/runs with the same overlay, compression and rounds")
    parser.add_argument("--eval-every", type=int, default=15, help="evaluate every K rounds (default %(default)s)")
    parser.add_argument("--input-size", type=int, default=64, help="frames are SIZE x SIZE (default %(default)s)")
    parser.add_argument("--compute-ms", default="10",
                        help="links.compute_ms, Tc per local step in the emulated clock; 'null' counts each silo's "
                             "CPU time, which on a loaded machine moves with the load (default %(default)s ms)")
    parser.add_argument("--out", type=Path, default=Path("bench/overlays"),
                        help="folder for overlays.json, overlays.png and the runs (default %(default)s)")
    args = parser.parse_args(argv)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants or variants[0] != "ring":
        raise DflError(f"--variants must start with ring and name only {', '.join(VARIANTS)}; got {args.variants}")
    sets = {"data.input_size": args.input_size, "train.rounds": args.rounds, "eval.every": args.eval_every,
            "checkpoint.every": 0, "links.mode": "emulate", "links.compute_ms": args.compute_ms}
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
    budgets: dict[str, dict[str, int]] = {}
    for topo in [t.strip() for t in args.topologies.split(",") if t.strip()]:
        curves[topo], traffic[topo], budgets[topo] = {}, {}, {}
        for name in variants:
            design, encoding = VARIANTS[name]
            run_dir = args.out / "runs" / f"{topo}-{name.replace('+', '-')}"
            rounds = args.rounds
            if args.budget == "emulated" and name != "ring":
                ring_dir = args.out / "runs" / f"{topo}-ring"
                rounds = rounds_in_ring_time(ring_dir, topo, {**sets, "topology.overlay": design,
                                                              "comm.compression": encoding}, args.config)
            budgets[topo][name] = rounds
            run_sets = {**sets, "topology.overlay": design, "comm.compression": encoding, "train.rounds": rounds}
            if args.reuse and same_run(run_dir, run_sets):
                print(f"{topo} {name}: kept the {rounds}-round run in {run_dir}", flush=True)
            else:
                print(f"{topo} {name}: training {rounds} rounds ...", flush=True)
                federation(topo, run_sets, run_dir, config=args.config)
            curves[topo][name] = read_jsonl(run_dir / "metrics.jsonl")
            traffic[topo][name] = float(column(silo_rows(run_dir), "bytes_sent").sum(axis=1).mean() / 1e6)
            print(f"  final RMSE {curves[topo][name][-1]['rmse']:.4f} at {curves[topo][name][-1]['emulated_s']:.1f} "
                  "emulated s", flush=True)
    summary = summarise(curves, traffic)
    for topo, rounds in budgets.items():
        for name, r in rounds.items():
            summary[topo]["runs"][name]["rounds"] = r
    what = (f"the ring's emulated time (the ring {args.rounds} rounds, the others as many as fit)"
            if args.budget == "emulated" else f"{args.rounds} rounds each")
    tc = "measured CPU time" if args.compute_ms == "null" else f"Tc = {args.compute_ms} ms a step"
    budget = (f"{machine()}; FADNet {args.input_size}x{args.input_size}, {tc}, budget {what} "
              f"(base config {args.config.name}, data {data}), evaluated every {args.eval_every} rounds")
    (args.out / "overlays.json").write_text(json.dumps({"budget": budget, "summary": summary, "curves": curves},
                                                       indent=2))
    plot(curves, summary, args.out / "overlays.png")
    print(f"\n{format_summary(summary, budget)}")
    return 0


if __name__ == "__main__":
    run_cli(main)

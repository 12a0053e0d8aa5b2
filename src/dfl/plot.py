"""Pictures of topologies, overlays and runs (needs the ``plot`` extra: matplotlib).

    python -m dfl.plot RUN_DIR [--out DIR]          # PNGs of one run
    python -m dfl.overlay --topology gaia --save docs/overlays

From a run directory's JSONL files (never from log text) it draws the test
RMSE against emulated time, wall time and rounds; each silo's training loss;
the consensus distance; the per-round time split into compute, waiting on
neighbours and emulated link delay; and the topology with the run's overlay.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import networkx as nx  # noqa: E402
import numpy as np  # noqa: E402

from dfl.errors import DflError, run_cli  # noqa: E402
from dfl.runlog import read_jsonl  # noqa: E402
from dfl.topology import Topology  # noqa: E402


def node_positions(topo: Topology) -> dict[int, tuple[float, float]]:
    """(x, y) per silo: longitude/latitude when the file has them, else a spring layout."""
    if topo.positions is not None:
        return {i: (lon, lat) for i, (lat, lon) in enumerate(topo.positions)}
    return nx.spring_layout(topo.links, seed=0, weight=None)


def draw_overlay(topo: Topology, overlay: nx.DiGraph, path: str | os.PathLike) -> Path:
    """Draw the overlay's edges over the topology's silos and write a PNG."""
    pos = node_positions(topo)
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    nx.draw_networkx_edges(topo.links, pos, ax=ax, edge_color="#dddddd", width=0.5)
    nx.draw_networkx_edges(overlay, pos, ax=ax, edge_color="#1f77b4", width=1.5, arrows=True,
                           arrowsize=10, connectionstyle="arc3,rad=0.08")
    nx.draw_networkx_nodes(overlay, pos, ax=ax, node_size=60, node_color="#d62728")
    if topo.num_silos <= 25:
        nx.draw_networkx_labels(overlay, pos, labels=dict(enumerate(topo.labels)), ax=ax, font_size=7,
                                verticalalignment="bottom")
    ax.set_title(f"{topo.name}: {overlay.graph.get('design', 'overlay')} overlay ({overlay.number_of_edges()} edges)")
    ax.set_axis_off()
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _save(fig, path: Path) -> Path:
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.tight_layout()
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def read_run(run_dir: Path) -> tuple[list[dict], dict[int, list[dict]]]:
    """The global metrics rows and each silo's rows of a run directory."""
    metrics_path = run_dir / "metrics.jsonl"
    if not metrics_path.is_file():
        raise DflError(f"{run_dir}: no metrics.jsonl; is this a dfl run directory?")
    silos = {}
    for path in sorted((run_dir / "silos").glob("silo_*.jsonl")):
        silos[int(path.stem.split("_")[1])] = read_jsonl(path)
    return read_jsonl(metrics_path), silos


def time_breakdown(silos: dict[int, list[dict]]) -> dict[str, float]:
    """Mean seconds per round, over silos and rounds: compute, link emulation, other waiting."""
    rows = [r for silo_rows in silos.values() for r in silo_rows]
    compute = float(np.mean([r["compute_wall_s"] for r in rows]))
    link = float(np.mean([r["link_s"] for r in rows]))
    wait = float(np.mean([r["wait_s"] for r in rows])) - link
    return {"compute_s": compute, "link_s": link, "wait_s": max(0.0, wait)}


def plot_run(run_dir: str | os.PathLike, out: str | os.PathLike | None = None) -> list[Path]:
    """Write the PNGs of one run; returns their paths."""
    run_dir = Path(run_dir)
    out = Path(out) if out else run_dir / "plots"
    out.mkdir(parents=True, exist_ok=True)
    glob, silos = read_run(run_dir)
    written = []

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5), dpi=100)
    protocols = (("rmse", "global model"), ("per_silo_rmse", "per-silo models, own domain"),
                 ("local_rmse", "silos' own models (mean)"))
    for ax, key, label in zip(axes, ("emulated_s", "wall_s", "round"), ("emulated time (s)", "wall time (s)", "round")):
        for metric, name in protocols:
            rows = [r for r in glob if r.get(metric) is not None]
            if rows:
                ax.plot([r[key] for r in rows], [r[metric] for r in rows], marker="o", ms=3, label=name)
        ax.set_xlabel(label)
        ax.set_ylabel("test RMSE")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{run_dir.name}: test RMSE by evaluation protocol")
    written.append(_save(fig, out / "rmse.png"))

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    for rank, rows in silos.items():
        ax.plot([r["round"] for r in rows], [r["loss"] for r in rows], lw=0.8, label=f"silo {rank}")
    ax.set_yscale("log")
    ax.set_xlabel("round")
    ax.set_ylabel("training loss (MSE)")
    if len(silos) <= 12:
        ax.legend(fontsize=6, ncol=2)
    written.append(_save(fig, out / "loss.png"))

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot([r["round"] for r in glob], [max(r["consensus"], 1e-12) for r in glob], marker="o", ms=3)
    ax.set_yscale("log")
    ax.set_xlabel("round")
    ax.set_ylabel("consensus distance")
    written.append(_save(fig, out / "consensus.png"))

    parts = time_breakdown(silos)
    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=100)
    ax.bar(["compute", "link delay", "waiting"], [parts["compute_s"] * 1e3, parts["link_s"] * 1e3,
                                                  parts["wait_s"] * 1e3], color=["#2ca02c", "#1f77b4", "#ff7f0e"])
    ax.set_ylabel("ms per round (mean over silos)")
    written.append(_save(fig, out / "time_breakdown.png"))

    if (run_dir / "config.yaml").is_file():
        topo, g = run_overlay(run_dir)
        written.append(draw_overlay(topo, g, out / "overlay.png"))
    return written


def run_overlay(run_dir: Path) -> tuple[Topology, nx.DiGraph]:
    """The topology and overlay of the run in ``run_dir``, rebuilt from its ``config.yaml`` as its silos built
    them: on the delays of their message as it was (model, normalisation, gradient tracker, compression)."""
    from dfl import config, topology
    from dfl.comm import build_overlay, starting_model

    cfg = config.load_config(run_dir / "config.yaml")
    topo = topology.load(cfg.topology.name)
    return topo, build_overlay(cfg, topo, starting_model(cfg)[1].payload.numel())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.plot", description="PNGs of a dfl run directory.",
        epilog="example:\n  python -m dfl.plot runs/demo          # writes runs/demo/plots/*.png",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path,
                        help="run directory with metrics.jsonl and silos/ (output.dir of a dfl run)")
    parser.add_argument("--out", type=Path, help="folder for the PNGs (default RUN_DIR/plots)")
    args = parser.parse_args(argv)
    for path in plot_run(args.run_dir, args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    run_cli(main)

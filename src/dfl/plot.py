"""Pictures of topologies, overlays and runs (needs the ``plot`` extra: matplotlib).

    python -m dfl.overlay --topology gaia --save docs/overlays
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import networkx as nx  # noqa: E402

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

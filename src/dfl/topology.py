"""Connectivity graphs: which silos exist and how far apart they are.

A topology file is GML (the format networkx reads and writes) with

* one ``node`` per silo: an integer ``id`` (0..N-1, the silo's rank), a unique
  ``label`` (its name) and optionally ``lat`` / ``lon`` in degrees for drawing;
* one ``edge`` per physical link: ``source``, ``target`` and a non-negative
  ``distance`` (km for gaia, nws and geant; a latency-like weight for the
  exodus and ebone ISP graphs);
* graph attributes ``name`` and ``distance_unit``.

:func:`load` validates the file and completes it by all-pairs shortest paths:
pairs without a direct link talk over the shortest path by distance, and the
:class:`Topology` keeps both its total distance and its hop count.

Convert a raw graph (what ``topologies/`` was built from)::

    python -m dfl.topology convert RAW.gml topologies/NAME.gml --name NAME
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np

from dfl.errors import DflError, run_cli

TOPOLOGY_DIR = Path(__file__).resolve().parents[2] / "topologies"
NAMES = ("gaia", "nws", "geant", "exodus", "ebone")


@dataclass(frozen=True, eq=False)
class Topology:
    """A validated connectivity graph completed by all-pairs shortest paths.

    Attributes:
        name: The topology's name (``gaia``) or the file stem.
        labels: Silo names; silo ``i`` (rank ``i``) is ``labels[i]``.
        links: The physical links as read, an undirected graph on 0..N-1.
        distance: ``distance[i, j]``, the shortest-path distance from i to j.
        hops: ``hops[i, j]``, the number of links on that path (0 on the diagonal).
        positions: ``(lat, lon)`` per silo, or ``None`` when the file has none.
        source: The file it was read from.
    """

    name: str
    labels: tuple[str, ...]
    links: nx.Graph
    distance: np.ndarray
    hops: np.ndarray
    positions: tuple[tuple[float, float], ...] | None
    source: str

    @property
    def num_silos(self) -> int:
        return len(self.labels)

    def completed(self) -> nx.Graph:
        """The complete graph on all silos with ``distance`` and ``hops`` per pair."""
        g = nx.Graph()
        for i, label in enumerate(self.labels):
            g.add_node(i, label=label)
        n = self.num_silos
        for i in range(n):
            for j in range(i + 1, n):
                g.add_edge(i, j, distance=float(self.distance[i, j]), hops=int(self.hops[i, j]))
        return g


def resolve_path(name_or_path: str | os.PathLike) -> Path:
    """Map a built-in name (``gaia``) or a path to the topology file."""
    text = str(name_or_path)
    if text in NAMES:
        return TOPOLOGY_DIR / f"{text}.gml"
    path = Path(text)
    if path.suffix == "" and not path.exists():
        raise DflError(f"unknown topology '{text}'; choose from {', '.join(NAMES)} or give a .gml path")
    if not path.is_file():
        raise DflError(f"{path}: topology file not found")
    return path


def load(name_or_path: str | os.PathLike) -> Topology:
    """Read and validate a topology; see the module docstring for the format.

    Raises:
        DflError: naming the file and the node or edge at fault, for an unknown
            name, a missing or negative distance, a duplicate node label, a
            self-loop, or a disconnected graph.
    """
    path = resolve_path(name_or_path)
    try:
        raw = nx.read_gml(path, label="id")
    except (nx.NetworkXError, OSError, ValueError) as exc:
        raise DflError(f"{path}: not a readable GML graph ({str(exc).splitlines()[0]})") from None
    if raw.is_directed():
        raise DflError(f"{path}: the connectivity graph must be undirected")
    if raw.number_of_nodes() < 2:
        raise DflError(f"{path}: needs at least 2 nodes, has {raw.number_of_nodes()}")

    ids = sorted(raw.nodes)
    if ids != list(range(len(ids))):
        raise DflError(f"{path}: node ids must be 0..{len(ids) - 1}, got {ids[:5]}...")
    labels = tuple(str(raw.nodes[i].get("label", i)) for i in ids)
    seen: dict[str, int] = {}
    for i, label in enumerate(labels):
        if label in seen:
            raise DflError(f"{path}: duplicate node label '{label}' (nodes {seen[label]} and {i})")
        seen[label] = i

    links = nx.Graph()
    links.add_nodes_from(ids)
    for u, v, data in raw.edges(data=True):
        edge = f"edge {labels[u]} - {labels[v]}"
        if u == v:
            raise DflError(f"{path}: {edge} is a self-loop")
        d = data.get("distance")
        if d is None:
            raise DflError(f"{path}: {edge} has no distance")
        if not isinstance(d, (int, float)) or not math.isfinite(d) or d < 0:
            raise DflError(f"{path}: {edge} has distance {d!r}; it must be a finite number >= 0")
        if links.has_edge(u, v):
            raise DflError(f"{path}: {edge} appears twice")
        links.add_edge(u, v, distance=float(d))
    if not nx.is_connected(links):
        parts = sorted(nx.connected_components(links), key=len)
        lonely = labels[min(parts[0])]
        raise DflError(f"{path}: graph is disconnected ({len(parts)} parts; node '{lonely}' cannot reach the rest)")

    distance, hops = _all_pairs(links, len(ids))
    positions = _positions(raw, ids)
    name = str(raw.graph.get("name", path.stem))
    return Topology(name, labels, links, distance, hops, positions, str(path))


def _all_pairs(links: nx.Graph, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Floyd-Warshall on (distance, hops), lexicographically: among equally
    short paths (the ISP graphs have zero-length links) keep the fewest hops."""
    dist = np.full((n, n), np.inf)
    hops = np.full((n, n), np.inf)
    np.fill_diagonal(dist, 0.0)
    np.fill_diagonal(hops, 0.0)
    for u, v, d in links.edges(data="distance"):
        dist[u, v] = dist[v, u] = d
        hops[u, v] = hops[v, u] = 1
    for k in range(n):
        cand_d = dist[:, k : k + 1] + dist[k : k + 1, :]
        cand_h = hops[:, k : k + 1] + hops[k : k + 1, :]
        better = (cand_d < dist) | ((cand_d == dist) & (cand_h < hops))
        dist = np.where(better, cand_d, dist)
        hops = np.where(better, cand_h, hops)
    return dist, hops.astype(np.int64)


def _positions(raw: nx.Graph, ids: list[int]) -> tuple[tuple[float, float], ...] | None:
    coords = []
    for i in ids:
        data = raw.nodes[i]
        lat = data.get("lat", data.get("Latitude"))
        lon = data.get("lon", data.get("Longitude"))
        if lat is None or lon is None:
            return None
        coords.append((float(lat), float(lon)))
    return tuple(coords)


def write_gml(graph: nx.Graph, path: str | os.PathLike) -> None:
    """Write ``graph`` as GML atomically (temp file in the same folder, then rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    os.chmod(tmp, 0o644)
    try:
        nx.write_gml(graph, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def convert(src: str | os.PathLike, dst: str | os.PathLike, *, name: str, distance_unit: str = "km",
            positions: dict[str, tuple[float, float]] | None = None) -> Topology:
    """Reduce a raw GML graph to the committed format and check it loads.

    Keeps node labels (HTML entities decoded by networkx), edge distances and,
    where the raw file or ``positions`` has them, node coordinates.
    """
    raw = nx.read_gml(src, label="id")
    # write_gml numbers nodes in insertion order and writes each node's key as its
    # label, so nodes are keyed by label and inserted in rank order.
    out = nx.Graph(name=name, distance_unit=distance_unit)
    order = sorted(raw.nodes)
    key = {i: str(raw.nodes[i].get("label", i)) for i in order}
    for i in order:
        data = raw.nodes[i]
        label = key[i]
        attrs: dict[str, object] = {}
        lat = data.get("Latitude")
        lon = data.get("Longitude")
        if positions and label in positions:
            lat, lon = positions[label]
        if lat is not None and lon is not None:
            attrs.update(lat=float(lat), lon=float(lon))
        out.add_node(label, **attrs)
    for u, v, data in raw.edges(data=True):
        if "distance" in data:
            out.add_edge(key[u], key[v], distance=float(data["distance"]))
        else:
            out.add_edge(key[u], key[v])
    write_gml(out, dst)
    return load(dst)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dfl.topology", description=__doc__.splitlines()[0],
        epilog="examples:\n"
               "  python -m dfl.topology show gaia\n"
               "  python -m dfl.topology convert topologies/geant.gml /tmp/geant.gml --name geant",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True, help="what to run; COMMAND --help lists its arguments")
    conv = sub.add_parser(
        "convert", help="convert a raw GML graph into the committed format",
        description="Reduce a raw GML graph to the committed format (labels, distances, coordinates) and check "
                    "that it loads.",
        epilog="example:\n  python -m dfl.topology convert topologies/geant.gml /tmp/geant.gml --name geant",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    conv.add_argument("src", help="raw GML graph to read (node labels, edge distances, Latitude/Longitude if present)")
    conv.add_argument("dst", help="where to write the converted topology (.gml)")
    conv.add_argument("--name", required=True, help="graph name written into the file")
    conv.add_argument("--distance-unit", default="km",
                      help="unit of the edge distances, written into the file (default %(default)s)")
    show = sub.add_parser(
        "show", help="print a topology's silos and link count",
        description="Print a topology's silo, link and hop counts, its largest distance, and each silo's rank "
                    "and label.",
        epilog="example:\n  python -m dfl.topology show nws",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    show.add_argument("topology", help="built-in name (gaia, nws, geant, exodus, ebone) or a .gml path")
    args = parser.parse_args(argv)
    if args.cmd == "convert":
        topo = convert(args.src, args.dst, name=args.name, distance_unit=args.distance_unit)
    else:
        topo = load(args.topology)
    print(f"{topo.name}: {topo.num_silos} silos, {topo.links.number_of_edges()} links, "
          f"max hops {int(topo.hops.max())}, max distance {topo.distance.max():.1f}")
    if args.cmd == "show":
        for i, label in enumerate(topo.labels):
            print(f"  {i:3d}  {label}")
    return 0


if __name__ == "__main__":
    run_cli(main)

"""Connectivity graphs: which silos exist and how far apart they are.

A topology file is GML (the format networkx reads and writes) with

* one ``node`` per silo: an integer ``id`` (0..N-1, the silo's rank), a unique
  ``label`` (its name) and optionally ``lat`` / ``lon`` in degrees for drawing
  (``Latitude`` / ``Longitude`` are read too; every node has both or no node
  has any; a number, or a string with a hemisphere such as ``"38.9 N"``);
* one ``edge`` per physical link: ``source``, ``target`` and a non-negative
  ``distance`` (km for gaia, nws and geant; a latency-like weight for the
  exodus and ebone ISP graphs);
* graph attributes ``name`` and ``distance_unit``.

:func:`load` validates the file and completes it by all-pairs shortest paths:
pairs without a direct link talk over the shortest path by distance, and the
:class:`Topology` keeps both its total distance and its hop count.

Every malformed file is refused with one line naming the file, the line and
the node, edge or key at fault (:mod:`dfl.gml` reads the GML). The built-in
files ship inside the package (:mod:`dfl.assets`).

Convert a raw graph (what ``topologies/`` was built from)::

    python -m dfl.topology convert RAW.gml topologies/NAME.gml --name NAME
"""

from __future__ import annotations

import argparse
import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np

from dfl import assets, gml
from dfl.errors import DflError, run_cli

NAMES = ("gaia", "nws", "geant", "exodus", "ebone")
#: Keys read from a topology file, each allowed once per block.
_ONCE = {"graph": ("name", "distance_unit"), "node": ("label", "lat", "lon", "Latitude", "Longitude"),
         "edge": ("distance",)}
#: The coordinate keys, in order of preference: (latitude, longitude) spellings.
_COORD_KEYS = (("lat", "lon"), ("Latitude", "Longitude"))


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
        return assets.path("topologies", f"{text}.gml")
    path = Path(text)
    if path.suffix == "" and not path.exists():
        raise DflError(f"unknown topology '{text}'; choose from {', '.join(NAMES)} or give a .gml path")
    if not path.is_file():
        raise DflError(f"{path}: topology file not found")
    return path


def load(name_or_path: str | os.PathLike) -> Topology:
    """Read and validate a topology; see the module docstring for the format.

    Raises:
        DflError: naming the file, the line and the node or edge at fault, for an unknown
            name, malformed GML, node ids that are not 0..N-1, a duplicate node label,
            bad coordinates, a missing or negative distance, a self-loop, or a
            disconnected graph.
    """
    path = resolve_path(name_or_path)
    read = gml.read(path, once=_ONCE)
    raw = read.graph
    if raw.is_directed():
        raise DflError(f"{path}: the connectivity graph must be undirected")
    n = len(read.nodes)
    if n < 2:
        raise DflError(f"{path}: needs at least 2 nodes, has {n}")
    for block in read.nodes:
        if not 0 <= block.value("id") < n:
            raise gml.fail(path, block.line_of("id"), f"{block.who()}: id {block.value('id')} is not a silo rank; "
                                                      f"node ids must be 0..{n - 1}")
    labels = _labels(path, read)
    links = nx.Graph()
    links.add_nodes_from(range(n))
    for block in read.edges:
        u, v, d = _edge(path, block, labels)
        if links.has_edge(u, v):
            raise gml.fail(path, block.line, f"edge {labels[u]} - {labels[v]} appears twice")
        links.add_edge(u, v, distance=d)
    if not nx.is_connected(links):
        parts = sorted(nx.connected_components(links), key=len)
        lonely = labels[min(parts[0])]
        raise DflError(f"{path}: graph is disconnected ({len(parts)} parts; node '{lonely}' cannot reach the rest)")

    distance, hops = _all_pairs(links, n)
    positions = _positions(path, read)
    name = str(raw.graph.get("name", path.stem))
    return Topology(name, labels, links, distance, hops, positions, str(path))


def _edge(path: Path, block: gml.Block, labels) -> tuple[int, int, float]:
    """An edge block's (source, target, distance), refusing a self-loop and a missing or bad distance."""
    u, v = block.value("source"), block.value("target")
    edge = f"edge {labels[u]} - {labels[v]}"
    if u == v:
        raise gml.fail(path, block.line, f"{edge} is a self-loop")
    d = block.value("distance")
    if d is None:
        raise gml.fail(path, block.line, f"{edge} has no distance")
    if not isinstance(d, (int, float)) or not math.isfinite(d) or d < 0:
        raise gml.fail(path, block.line_of("distance"), f"{edge} has distance {d!r}; it must be a finite number >= 0")
    return u, v, float(d)


def _labels(path: Path, read: gml.Gml) -> tuple[str, ...]:
    """The node labels (the id where a node has none) in id order, refusing duplicates."""
    labels = {b.value("id"): str(read.graph.nodes[b.value("id")].get("label", b.value("id"))) for b in read.nodes}
    seen: dict[str, gml.Block] = {}
    for block in read.nodes:
        label = labels[block.value("id")]
        if label in seen:
            raise gml.fail(path, block.line_of("label"), f"duplicate node label '{label}' (nodes "
                                                         f"{seen[label].value('id')} and {block.value('id')})")
        seen[label] = block
    return tuple(labels[i] for i in sorted(labels))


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


# Coordinates with a hemisphere ("38.9 N", "77.0 W") are accepted on purpose: sources write them that way and
# they are unambiguous (S and W negate). A sign together with a hemisphere ("-38.9 S"), the other axis's letter
# (a latitude "38.9 E") and degrees-minutes-seconds are refused, naming the node and the value.
_DEGREES = re.compile(r"\s*(?P<number>[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+))\s*(?P<hemisphere>[NSEWnsew]?)\s*")
_AXES = {"latitude": (90.0, "NS"), "longitude": (180.0, "EW")}


def coordinate(value: object, axis: str) -> float:
    """``value`` (a number, or a string like ``"-77.45"`` or ``"77.45 W"``) as degrees of ``axis``
    (``latitude`` or ``longitude``), checked to lie in [-90, 90] or [-180, 180].

    Raises:
        ValueError: saying what is wrong with the value (the caller names the file and node).
    """
    limit, letters = _AXES[axis]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        degrees = float(value)
    else:
        match = _DEGREES.fullmatch(value) if isinstance(value, str) else None
        if match is None:
            raise ValueError(f"{value!r} is not a number of degrees (write e.g. -77.45 or \"77.45 W\")")
        degrees = float(match["number"])
        hemisphere = match["hemisphere"].upper()
        if hemisphere and hemisphere not in letters:
            raise ValueError(f"{value!r} names hemisphere {hemisphere}; a {axis} takes {letters[0]} or {letters[1]}")
        if hemisphere and match["number"][0] in "+-":
            raise ValueError(f"{value!r} has both a sign and a hemisphere")
        if hemisphere in ("S", "W"):
            degrees = -degrees
    if not math.isfinite(degrees):
        raise ValueError(f"{value!r} is not a finite number")
    if not -limit <= degrees <= limit:
        raise ValueError(f"{value!r} is outside [-{limit:g}, {limit:g}]")
    return degrees


def _node_position(path: Path, block: gml.Block) -> tuple[float, float] | None:
    """A node's checked (lat, lon), from ``lat``/``lon`` or ``Latitude``/``Longitude``; None when it has neither."""
    found = [(lat, lon) for lat, lon in _COORD_KEYS if block.first(lat) or block.first(lon)]
    if not found:
        return None
    if len(found) > 1:
        (a, b), (c, d) = found
        raise gml.fail(path, block.line_of(c), f"{block.who()}: both {a}/{b} and {c}/{d} given; keep one pair")
    lat_key, lon_key = found[0]
    for key, other in ((lat_key, lon_key), (lon_key, lat_key)):
        if block.first(key) is None:
            raise gml.fail(path, block.line_of(other), f"{block.who()} has {other} but no {key}")
    pair = []
    for key, axis in ((lat_key, "latitude"), (lon_key, "longitude")):
        line, value = block.first(key)
        try:
            pair.append(coordinate(value, axis))
        except ValueError as exc:
            raise gml.fail(path, line, f"{block.who()}: {key} {exc}") from None
    return pair[0], pair[1]


def _all_or_none(path: Path, blocks: list[gml.Block], coords: list[tuple[float, float] | None]) -> bool:
    """Whether every node has coordinates (False: none has); a mix is refused, since drawing would drop them all."""
    have = [c is not None for c in coords]
    if all(have) or not any(have):
        return all(have)
    with_, without = blocks[have.index(True)], blocks[have.index(False)]
    raise gml.fail(path, without.line, f"{without.who()} has no lat/lon, but {with_.who()} (line {with_.line}) has; "
                                       "give every node coordinates or none")


def _positions(path: Path, read: gml.Gml) -> tuple[tuple[float, float], ...] | None:
    """(lat, lon) per silo in rank order, or None when the file has no coordinates."""
    blocks = sorted(read.nodes, key=lambda b: b.value("id"))
    coords = [_node_position(path, b) for b in blocks]
    return tuple(coords) if _all_or_none(path, blocks, coords) else None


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
    where the raw file (``lat``/``lon`` or ``Latitude``/``Longitude``) or
    ``positions`` has them, node coordinates, written as signed degrees. A node
    with half a pair or a bad value, or coordinates on some nodes only, is
    refused rather than dropped. Parallel links (a multigraph) keep the shortest
    distance, the one every shortest path uses anyway.
    """
    src = Path(src)
    read = gml.read(src, once=_ONCE)
    raw = read.graph
    # write_gml numbers nodes in insertion order and writes each node's key as its
    # label, so nodes are keyed by label and inserted in rank order.
    out = nx.Graph(name=name, distance_unit=distance_unit)
    blocks = sorted(read.nodes, key=lambda b: b.value("id"))
    key = {b.value("id"): str(raw.nodes[b.value("id")].get("label", b.value("id"))) for b in blocks}
    coords = []
    for block in blocks:
        label = key[block.value("id")]
        if label in out:
            raise gml.fail(src, block.line_of("label"), f"duplicate node label '{label}'")
        coords.append(_given_position(src, block, positions.get(label)) if positions and label in positions
                      else _node_position(src, block))
        out.add_node(label)
    if _all_or_none(src, blocks, coords):
        for label, (lat, lon) in zip(key.values(), coords):
            out.nodes[label].update(lat=lat, lon=lon)
    for block in read.edges:
        u, v, d = _edge(src, block, key)
        if out.has_edge(key[u], key[v]):
            d = min(d, out.edges[key[u], key[v]]["distance"])
        out.add_edge(key[u], key[v], distance=d)
    write_gml(out, dst)
    return load(dst)


def _given_position(src: Path, block: gml.Block, given: tuple[float, float]) -> tuple[float, float]:
    """A ``positions`` entry for a node, checked like the file's own."""
    try:
        return coordinate(given[0], "latitude"), coordinate(given[1], "longitude")
    except ValueError as exc:
        raise DflError(f"{src}: positions for {block.who()}: {exc}") from None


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
    conv.add_argument("src", help="raw GML graph to read (node labels, edge distances, lat/lon or "
                                  "Latitude/Longitude if present)")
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

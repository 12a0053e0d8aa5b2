"""Overlay designs and their cycle times.

An overlay is the directed graph of who sends parameters to whom each round.
Every builder here is a pure function of a :class:`~dfl.topology.Topology` and
:class:`~dfl.delay.DelayParams` and returns an ``nx.DiGraph`` on silo ranks with

* graph attributes ``design`` and ``topology``;
* node attributes ``label`` and ``compute_ms`` (``s * Tc``, the self-loop of the
  max-plus recursion);
* edge attribute ``delay``: ``d_o(i, j)`` in ms under the overlay's own degrees.

The cycle time of a synchronous overlay is its maximum cycle mean (the max-plus
eigenvalue), computed exactly by Karp's algorithm; for ``star`` a round is the
server's download, a client's compute and its upload.

The multigraph (:mod:`dfl.multigraph`) is the ring with per-edge multiplicities;
its round time changes with its state, so its figure is a mean over rounds.

This module is the graph side's core and imports nothing above it (no torch,
no models, no plotting). The table of every design is :mod:`dfl.overlay_cli`::

    python -m dfl.overlay --topology gaia [--model-bits M] [--compute-ms Tc] [--json] [--save DIR]
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import networkx as nx
import numpy as np

from dfl import delay as dm
from dfl.errors import DflError
from dfl.topology import Topology

DRONET_PARAMETERS = 314_657
DEFAULT_MODEL_BITS = DRONET_PARAMETERS * 32


@dataclass(frozen=True)
class CycleTime:
    """The maximum cycle mean of an overlay and one cycle that attains it."""

    ms: float
    cycle: tuple[int, ...]


# --------------------------------------------------------------------------- graphs


def _digraph(design: str, topo: Topology, params: dm.DelayParams, edges: list[tuple[int, int]]) -> nx.DiGraph:
    """Build the overlay digraph and put ``d_o`` under its own degrees on each edge."""
    n = topo.num_silos
    g = nx.DiGraph(design=design, topology=topo.name)
    compute = params.compute_vector(n)
    for i in range(n):
        g.add_node(i, label=topo.labels[i], compute_ms=float(compute[i]))
    g.add_edges_from(edges)
    outdeg = np.array([g.out_degree(i) for i in range(n)])
    indeg = np.array([g.in_degree(i) for i in range(n)])
    d = dm.delay_matrix(topo, params, outdeg, indeg)
    for u, v in g.edges:
        g.edges[u, v]["delay"] = float(d[u, v])
    return g


def _both_ways(tree_edges) -> list[tuple[int, int]]:
    return [e for u, v in tree_edges for e in ((u, v), (v, u))]


def ring(topo: Topology, params: dm.DelayParams) -> nx.DiGraph:
    """A directed Hamiltonian cycle: Christofides on the symmetrised link delays,
    oriented the cheaper way round, then 2-opt and Or-opt on the real
    (asymmetric) delays while the cycle time drops."""
    d = dm.link_delay_matrix(topo, params)
    n = topo.num_silos
    if n <= 3:
        order = list(range(n))
    else:
        sym = nx.Graph()
        for i in range(n):
            for j in range(i + 1, n):
                sym.add_edge(i, j, weight=(d[i, j] + d[j, i]) / 2)
        order = nx.approximation.christofides(sym, weight="weight")[:-1]
    order = improve_ring(order, d)
    return _digraph("ring", topo, params, list(zip(order, order[1:] + order[:1])))


def ring_length(order: list[int], d: np.ndarray) -> float:
    """Sum of the delays around the directed cycle ``order``."""
    return float(sum(d[a, b] for a, b in zip(order, order[1:] + order[:1])))


def improve_ring(order: list[int], d: np.ndarray) -> list[int]:
    """Local search on a directed ring: never returns a longer cycle than it got.

    A ring's cycle mean is its length over N, so shortening the ring is
    lowering its cycle time. Moves: the better orientation, segment reversal
    (2-opt; on asymmetric delays the reversed edges change cost too) and moving
    a run of 1 to 3 silos elsewhere (Or-opt). Stops when no move helps.
    """
    order = list(order)
    if len(order) <= 3:
        rev = order[::-1]
        return rev if ring_length(rev, d) < ring_length(order, d) else order
    rev = [order[0]] + order[:0:-1]
    if ring_length(rev, d) < ring_length(order, d):
        order = rev
    eps = 1e-9 * max(1.0, ring_length(order, d))
    improved = True
    while improved:
        improved = _two_opt_pass(order, d, eps) or _or_opt_pass(order, d, eps)
    return order


def _two_opt_pass(order: list[int], d: np.ndarray, eps: float) -> bool:
    """Apply the first improving reversal of order[i..j]; True if one was found."""
    n = len(order)
    o = np.asarray(order)
    fwd = np.concatenate([[0.0], np.cumsum(d[o[:-1], o[1:]])])  # prefix sums along the ring
    bwd = np.concatenate([[0.0], np.cumsum(d[o[1:], o[:-1]])])
    for i in range(1, n - 1):
        a = o[i - 1]
        for j in range(i + 1, n):
            b = o[(j + 1) % n]
            old = d[a, o[i]] + d[o[j], b] + (fwd[j] - fwd[i])
            new = d[a, o[j]] + d[o[i], b] + (bwd[j] - bwd[i])
            if new < old - eps:
                order[i : j + 1] = order[i : j + 1][::-1]
                return True
    return False


def _or_opt_pass(order: list[int], d: np.ndarray, eps: float) -> bool:
    """Apply the first improving move of a run of 1-3 silos; True if one was found."""
    n = len(order)
    for length in (1, 2, 3):
        if length > n - 2:
            break
        for i in range(n):
            seg = [order[(i + k) % n] for k in range(length)]
            p, q = order[(i - 1) % n], order[(i + length) % n]
            gain = d[p, seg[0]] + d[seg[-1], q] - d[p, q]
            rest = [x for x in order if x not in seg]
            for k in range(len(rest)):
                a, b = rest[k], rest[(k + 1) % len(rest)]
                if a == p:
                    continue  # that is where the run already sits
                cost = d[a, seg[0]] + d[seg[-1], b] - d[a, b]
                if cost < gain - eps:
                    order[:] = rest[: k + 1] + seg + rest[k + 1 :]
                    return True
    return False


def mst(topo: Topology, params: dm.DelayParams) -> nx.DiGraph:
    """Minimum spanning tree by symmetrised link delay, used in both directions."""
    return _digraph("mst", topo, params, _both_ways(_mst_edges(topo, params)))


def _mst_edges(topo: Topology, params: dm.DelayParams) -> list[tuple[int, int]]:
    d = dm.link_delay_matrix(topo, params)
    g = nx.Graph()
    n = topo.num_silos
    for i in range(n):
        for j in range(i + 1, n):
            g.add_edge(i, j, weight=(d[i, j] + d[j, i]) / 2)
    return list(nx.minimum_spanning_tree(g, weight="weight").edges)


def delta_prim(weights: np.ndarray, delta: int, root: int = 0) -> list[tuple[int, int]]:
    """Prim's algorithm where no silo may take more than ``delta`` tree edges."""
    n = len(weights)
    in_tree = np.zeros(n, dtype=bool)
    in_tree[root] = True
    degree = np.zeros(n, dtype=int)
    edges = []
    for _ in range(n - 1):
        open_ = in_tree & (degree < delta)
        cand = np.where(open_[:, None] & ~in_tree[None, :], weights, np.inf)
        u, v = np.unravel_index(np.argmin(cand), cand.shape)
        assert np.isfinite(cand[u, v]), "delta >= 2 always leaves a tree node open"
        edges.append((int(u), int(v)))
        in_tree[v] = True
        degree[u] += 1
        degree[v] += 1
    return edges


def mbst(topo: Topology, params: dm.DelayParams) -> nx.DiGraph:
    """The degree-bounded spanning tree with the lowest cycle time among
    delta-Prim trees (delta = 2..N-1, from several roots) and the MST."""
    d = dm.link_delay_matrix(topo, params)
    sym = (d + d.T) / 2
    n = topo.num_silos
    # Every root for small graphs; for large ones the most central few, to keep it quick.
    roots = range(n) if n <= 30 else np.argsort(sym.sum(axis=1))[:6]
    candidates = [_mst_edges(topo, params)]
    for delta in range(2, max(n, 3)):
        for root in roots:
            candidates.append(delta_prim(sym, delta, int(root)))
    best, best_time = None, math.inf
    seen = set()
    for edges in candidates:
        key = frozenset(frozenset(e) for e in edges)
        if key in seen:
            continue
        seen.add(key)
        g = _digraph("mbst", topo, params, _both_ways(edges))
        t = cycle_time(g).ms
        if t < best_time - 1e-12:
            best, best_time = g, t
    return best


def star(topo: Topology, params: dm.DelayParams) -> nx.DiGraph:
    """One centre (the SFL server) linked both ways to every other silo; the
    centre is the silo that gives the lowest round time."""
    best, best_time = None, math.inf
    for c in range(topo.num_silos):
        edges = [e for v in range(topo.num_silos) if v != c for e in ((c, v), (v, c))]
        g = _digraph("star", topo, params, edges)
        g.graph["centre"] = c
        t = star_round_ms(g)
        if t < best_time:
            best, best_time = g, t
    return best


def complete(topo: Topology, params: dm.DelayParams) -> nx.DiGraph:
    """Every silo sends to every other."""
    n = topo.num_silos
    return _digraph("complete", topo, params, [(i, j) for i in range(n) for j in range(n) if i != j])


def multigraph(topo: Topology, params: dm.DelayParams, t_max: int | None = None) -> nx.DiGraph:
    """The ring whose slow edges exchange every n-th round (:mod:`dfl.multigraph`)."""
    from dfl import multigraph as mg

    return mg.build(topo, params, mg.DEFAULT_T_MAX if t_max is None else t_max)


DESIGNS: dict[str, Callable[..., nx.DiGraph]] = {
    "ring": ring,
    "mst": mst,
    "mbst": mbst,
    "star": star,
    "complete": complete,
    "multigraph": multigraph,
}


def build(design: str, topo: Topology, params: dm.DelayParams, *, t_max: int | None = None) -> nx.DiGraph:
    """Build the named overlay design (``t_max``: the multigraph's multiplicity cap, default 5)."""
    try:
        builder = DESIGNS[design]
    except KeyError:
        raise DflError(f"unknown overlay design '{design}'; choose from {', '.join(DESIGNS)}") from None
    return builder(topo, params, t_max) if design == "multigraph" else builder(topo, params)


# ----------------------------------------------------------------------- cycle time


def weight_matrix(overlay: nx.DiGraph) -> np.ndarray:
    """Edge delays as a matrix with ``-inf`` where there is no edge and each
    silo's compute time on the diagonal (its own round is a cycle too)."""
    n = overlay.number_of_nodes()
    w = np.full((n, n), -np.inf)
    for u, v, delay in overlay.edges(data="delay"):
        w[u, v] = delay
    for i, c in overlay.nodes(data="compute_ms"):
        w[i, i] = max(w[i, i], c if c is not None else 0.0)
    return w


def check_strongly_connected(overlay: nx.DiGraph) -> None:
    if not nx.is_strongly_connected(overlay):
        parts = sorted(nx.strongly_connected_components(overlay), key=len)
        label = overlay.nodes[min(parts[0])].get("label", min(parts[0]))
        raise DflError(f"overlay '{overlay.graph.get('design', '?')}' is not strongly connected "
                       f"({len(parts)} components; silo '{label}' cannot reach or be reached by all)")


def max_cycle_mean(w: np.ndarray) -> CycleTime:
    """Karp's algorithm for the maximum cycle mean of a weight matrix (``-inf`` = no edge).

    ``D[k, v]`` is the heaviest walk of exactly k edges ending at v (from any
    start), and ``lambda = max_v min_k (D[n,v] - D[k,v]) / (n - k)``. A cycle
    that attains it is read off the edges that are tight under the potentials
    of ``w - lambda`` (which has no positive cycle).
    """
    n = len(w)
    dk = np.full((n + 1, n), -np.inf)
    dk[0] = 0.0
    for k in range(1, n + 1):
        dk[k] = np.max(dk[k - 1][:, None] + w, axis=0)
    with np.errstate(invalid="ignore"):
        ratios = (dk[n][None, :] - dk[:n]) / (n - np.arange(n))[:, None]
    ratios = np.where(np.isfinite(dk[:n]), ratios, np.inf)
    per_node = np.min(ratios, axis=0)
    per_node = np.where(np.isfinite(dk[n]), per_node, -np.inf)
    lam = float(np.max(per_node))
    assert math.isfinite(lam), "graph has no cycle"
    return CycleTime(lam, _critical_cycle(w, lam))


def _critical_cycle(w: np.ndarray, lam: float) -> tuple[int, ...]:
    n = len(w)
    shifted = w - lam
    pot = np.zeros(n)
    for _ in range(n):  # Bellman-Ford for longest walks; converges as no cycle is positive
        pot = np.maximum(pot, np.max(pot[:, None] + shifted, axis=0))
    scale = max(1.0, float(np.max(np.abs(w[np.isfinite(w)]))))
    tight = np.isfinite(w) & (np.abs(pot[:, None] + shifted - pot[None, :]) <= 1e-9 * scale * n)
    g = nx.DiGraph()
    g.add_edges_from(zip(*np.nonzero(tight)))
    for u in range(n):
        if g.has_edge(u, u):
            return (u,)
    cycle = nx.find_cycle(g)
    return tuple(int(u) for u, _ in cycle)


def cycle_time(overlay: nx.DiGraph) -> CycleTime:
    """Maximum cycle mean of a strongly connected overlay (Karp, exact)."""
    check_strongly_connected(overlay)
    return max_cycle_mean(weight_matrix(overlay))


def diameter(overlay: nx.DiGraph) -> int:
    """How many rounds one silo can run ahead of another: the longest shortest path between two silos,
    following edge directions, an edge counting its multiplicity (1, or a multigraph's n).

    A DPASGD round needs every in-neighbour's message of that round (on a multigraph, of the round n
    earlier for an edge used every n-th round), so no silo can run more rounds ahead of another than
    this (checkpoint retention relies on it).
    """
    check_strongly_connected(overlay)
    lengths = nx.shortest_path_length(overlay, weight=lambda u, v, data: data.get("multiplicity", 1))
    return int(max(max(row.values()) for _, row in lengths))


def star_round_ms(overlay: nx.DiGraph) -> float:
    """One server round on a star: download, a client's ``s * Tc``, upload.

    ``max_l d(c,l) - sTc(c) + d(l,c)``: ``d(c,l)`` carries the centre's compute
    term, which a server does not spend. With one ``Tc`` for all silos this is
    the ``2 * (lambda - Tc) + Tc`` of the specification.
    """
    c = overlay.graph["centre"]
    own = overlay.nodes[c]["compute_ms"]
    return max(overlay.edges[c, l]["delay"] - own + overlay.edges[l, c]["delay"] for l in overlay.successors(c))


def dpasgd_round_ms(overlay: nx.DiGraph) -> float:
    """Time per DPASGD round: Karp's cycle time, or for the multigraph (whose round time
    changes with its state) the mean over :data:`dfl.multigraph.DEFAULT_ROUNDS` rounds."""
    if overlay.graph.get("design") == "multigraph":
        from dfl import multigraph as mg

        check_strongly_connected(overlay)
        return mg.mean_round_ms(overlay)
    return cycle_time(overlay).ms


def round_ms(overlay: nx.DiGraph) -> float:
    """Time per communication round: the star formula for ``star`` (a server round), else DPASGD's."""
    if overlay.graph.get("design") == "star":
        return star_round_ms(overlay)
    return dpasgd_round_ms(overlay)


if __name__ == "__main__":  # python -m dfl.overlay: the table lives in its own module, above the graph side
    from dfl.errors import run_cli
    from dfl.overlay_cli import main

    run_cli(main)

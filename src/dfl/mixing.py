"""Consensus matrices: how much of each neighbour a silo mixes in per round.

Index convention (used everywhere in dfl): ``A[i, j]`` is the weight silo i
gives to the parameters it receives from silo j, so ``A[i, j] > 0`` needs the
overlay edge ``j -> i`` (j is an in-neighbour of i) or ``j == i``. With the
silos' parameters as the rows of ``X``, one averaging step is ``X <- A @ X``;
rows of ``A`` sum to 1.

* ``ring`` and ``multigraph`` (a ring whose edges are used every n-th round):
  half self, half predecessor; in a multigraph round where the in-edge is
  weak, the predecessor's half stays with the silo.
* symmetric overlays (``mst``, ``mbst``, ``star``, ``complete``):
  Metropolis-Hastings, ``A[i, j] = 1 / (1 + max(deg i, deg j))``, which is
  symmetric and so doubly stochastic; on the complete graph it is ``1/N``.
* any other digraph: uniform over in-neighbours and self.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np

TOLERANCE = 1e-12


def is_symmetric(overlay: nx.DiGraph) -> bool:
    return all(overlay.has_edge(v, u) for u, v in overlay.edges)


def consensus_matrix(overlay: nx.DiGraph) -> np.ndarray:
    """The consensus matrix of an overlay (see the module docstring)."""
    n = overlay.number_of_nodes()
    a = np.zeros((n, n))
    if overlay.graph.get("design") in ("ring", "multigraph"):
        for j, i in overlay.edges:
            a[i, j] = 0.5
        np.fill_diagonal(a, 0.5)
    elif is_symmetric(overlay):
        deg = np.array([overlay.in_degree(i) for i in range(n)])
        for j, i in overlay.edges:
            a[i, j] = 1.0 / (1 + max(deg[i], deg[j]))
        np.fill_diagonal(a, 1.0 - a.sum(axis=1))
    else:
        for i in range(n):
            preds = list(overlay.predecessors(i))
            a[i, preds + [i]] = 1.0 / (len(preds) + 1)
    validate(a, overlay)
    return a


def average_into_(own, own_weight: float, terms) -> None:
    """``own <- own_weight * own + sum_j w_j * y_j`` in place, for ``terms`` of ``(w_j, y_j)`` tensors.

    The weights sum to 1 (a row of ``A``), so a running average that folds each term in with
    ``own.lerp_(y_j, w_j / W_j)``, ``W_j`` the weight folded in so far, ends at the weighted sum.
    Each term costs one pass (read ``own`` and ``y_j``, write ``own``); scaling ``own`` first would
    cost one more. :class:`dfl.comm.Mixer` and :mod:`dfl.simulate` both mix through this, in the same
    term order, so processes and the one-process simulation agree bit for bit.
    """
    folded = own_weight
    for weight, value in terms:
        folded += weight
        own.lerp_(value, weight / folded)


def validate(a: np.ndarray, overlay: nx.DiGraph) -> None:
    """Check a consensus matrix against its overlay; raise ``ValueError`` if it fails.

    Non-negative; rows sum to 1; support inside in-neighbours plus self;
    columns sum to 1 as well when the overlay is symmetric.
    """
    n = overlay.number_of_nodes()
    if a.shape != (n, n):
        raise ValueError(f"consensus matrix is {a.shape}, overlay has {n} silos")
    if (a < -TOLERANCE).any():
        i, j = np.argwhere(a < -TOLERANCE)[0]
        raise ValueError(f"consensus weight A[{i}, {j}] = {a[i, j]} is negative")
    rows = a.sum(axis=1)
    if not np.allclose(rows, 1.0, atol=1e-9):
        i = int(np.argmax(np.abs(rows - 1)))
        raise ValueError(f"row {i} of the consensus matrix sums to {rows[i]}, not 1")
    for i, j in np.argwhere(a > TOLERANCE):
        if i != j and not overlay.has_edge(j, i):
            raise ValueError(f"A[{i}, {j}] > 0 but silo {j} is not an in-neighbour of silo {i}")
    if is_symmetric(overlay) and not np.allclose(a.sum(axis=0), 1.0, atol=1e-9):
        raise ValueError("overlay is symmetric but its consensus matrix is not doubly stochastic")


@dataclass(frozen=True)
class OverlayView:
    """One silo's share of the overlay: whom it hears, with what weight, whom it tells.

    Attributes:
        rank: The silo.
        labels: Every silo's name, for messages.
        self_weight: ``A[rank, rank]``.
        in_weights: ``{j: A[rank, j]}`` over the in-neighbours j.
        out_neighbours: The silos that receive this silo's parameters.
        transit_ms: ``{j: d_o(j, rank) - s*Tc(j)}``, the latency plus transfer
            time of j's message, the part the link layer must add.
        in_every: ``{j: n}`` for in-edges used only every n-th round (the multigraph,
            :mod:`dfl.multigraph`); an edge not listed is used every round.
        out_every: The same for out-edges.
    """

    rank: int
    labels: tuple[str, ...]
    self_weight: float
    in_weights: dict[int, float]
    out_neighbours: tuple[int, ...]
    transit_ms: dict[int, float]
    in_every: dict[int, int] = field(default_factory=dict)
    out_every: dict[int, int] = field(default_factory=dict)

    @classmethod
    def for_rank(cls, overlay: nx.DiGraph, a: np.ndarray, rank: int) -> OverlayView:
        preds = sorted(overlay.predecessors(rank))
        return cls(
            rank=rank,
            labels=tuple(overlay.nodes[i].get("label", str(i)) for i in range(overlay.number_of_nodes())),
            self_weight=float(a[rank, rank]),
            in_weights={j: float(a[rank, j]) for j in preds},
            out_neighbours=tuple(sorted(overlay.successors(rank))),
            transit_ms={j: overlay.edges[j, rank]["delay"] - overlay.nodes[j]["compute_ms"] for j in preds},
            in_every={j: n for j in preds if (n := overlay.edges[j, rank].get("multiplicity", 1)) > 1},
            out_every={o: n for o in overlay.successors(rank) if (n := overlay.edges[rank, o].get("multiplicity", 1)) > 1},
        )

    def every_in(self, j: int) -> int:
        return self.in_every.get(j, 1)

    def every_out(self, o: int) -> int:
        return self.out_every.get(o, 1)

    def name(self, silo: int) -> str:
        return f"silo {silo} ({self.labels[silo]})"

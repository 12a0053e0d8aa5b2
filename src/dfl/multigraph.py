"""The multigraph overlay: a ring whose slow edges exchange less often.

Built from the ring overlay (:func:`dfl.overlay.ring`) and its edge delays
``d(i, j)`` (the ``d_o`` model). Each edge gets a *multiplicity*

    n(i, j) = min(t_max, round(d(i, j) / d_min)),   d_min the smallest ring edge delay,

and the overlay cycles through ``S = lcm of every n(i, j)`` *states*: round k is in
state ``k mod S``, where an edge is *strong* when ``k mod n(i, j) == 0`` and weak
otherwise. State 0 has every edge strong. A slow edge is thus used once every
n rounds, a fast one (n = 1) every round.

How dfl runs it (:class:`dfl.comm.Mixer`, :func:`dfl.simulate.mix_`):

* an edge with ``n == 1``, and every edge in round 0, carries the sender's
  parameters of this round after its local steps, as on any overlay;
* an edge with ``n > 1`` is *pipelined*: right after the sender mixes in round
  ``k0`` (a strong round of the edge), it sends those parameters; they are in
  flight during the weak rounds and are mixed by the receiver in round
  ``k0 + n``, the edge's next strong round. The model mixed is n rounds old, and
  the link delay overlaps the weak rounds' compute;
* a silo mixes over the in-edges strong this round with the ring's weights
  (half own, half the predecessor's); one with no strong in-edge this round
  keeps its model (a silo whose only strong edge is its self-loop is *isolated*
  and does not communicate at all that round).

Two round times are reported, both in ms:

* :func:`clock`, the max-plus recursion of what dfl runs, is what a run's
  emulated clock follows exactly; its mean over R rounds is the overlay's cycle
  time in ``python -m dfl.overlay`` and in :func:`dfl.overlay.round_ms`;
* :func:`reference_round_ms`, the accounting of the multigraph paper's public
  code: per state, weak edges cost 0, a strong edge that was strong last round
  costs d, one that was weak costs ``max(Tc, d - accumulated)``, and a weak edge
  accumulates the round times that pass; the state's round time is Karp's
  maximum cycle mean of that graph (with each silo's compute as its self-loop).
  It is given for comparison with published figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np

from dfl import delay as dm
from dfl.errors import DflError
from dfl.topology import Topology

#: The multiplicity cap the reference's tables use.
DEFAULT_T_MAX = 5
#: Rounds over which the mean round time is taken (the reference's iNaturalist setting).
DEFAULT_ROUNDS = 1_600


def build(topo: Topology, params: dm.DelayParams, t_max: int = DEFAULT_T_MAX) -> nx.DiGraph:
    """The multigraph overlay on ``topo``: the ring with a ``multiplicity`` on every edge.

    The graph's attributes ``t_max`` and ``states`` (S) are set; edges keep the
    ring's ``delay``. ``t_max = 1`` gives the ring itself (every edge strong every round).
    """
    from dfl.overlay import ring

    if not (isinstance(t_max, int) and t_max >= 1):
        raise DflError(f"topology.t_max must be an integer >= 1, got {t_max!r}")
    g = ring(topo, params)
    g.graph.update(design="multigraph", t_max=t_max)
    delays = [d for _, _, d in g.edges(data="delay")]
    d_min = min(delays)
    for u, v in g.edges:
        ratio = g.edges[u, v]["delay"] / d_min if d_min > 0 else 1.0
        g.edges[u, v]["multiplicity"] = int(min(t_max, max(1, round(ratio))))
    g.graph["states"] = num_states(g)
    return g


def multiplicities(overlay: nx.DiGraph) -> dict[tuple[int, int], int]:
    """``{(sender, receiver): n}``; 1 on every edge of an overlay that is not a multigraph."""
    return {(u, v): int(overlay.edges[u, v].get("multiplicity", 1)) for u, v in overlay.edges}


def num_states(overlay: nx.DiGraph) -> int:
    """S, the lcm of the multiplicities."""
    return int(np.lcm.reduce(list(multiplicities(overlay).values()) or [1]))


def strong(n: int, k: int) -> bool:
    """Whether an edge of multiplicity n is strong in round k."""
    return k % n == 0


def pipelined(n: int, k: int) -> bool:
    """Whether the message an edge of multiplicity n delivers in round k was sent n rounds earlier."""
    return n > 1 and k > 0


def sends_ahead(n: int, k: int, rounds: int | None) -> bool:
    """Whether a silo posts, after mixing in round k, the message an out-edge of multiplicity n delivers in
    round k + n: a pipelined edge's strong rounds, unless k + n is beyond the run's ``rounds`` (None: no end).

    With :func:`strong` and :func:`pipelined` this is the whole schedule; :func:`clock`, the runtime's
    ``Mixer`` and the one-process ``Exchange`` all follow it through these three functions.
    """
    return n > 1 and strong(n, k) and (rounds is None or k + n < rounds)


def isolated(overlay: nx.DiGraph, state: int) -> list[int]:
    """Silos with no strong edge in or out in ``state``: they skip communication that round."""
    n = multiplicities(overlay)
    busy = {x for (u, v), m in n.items() if strong(m, state) for x in (u, v)}
    return [i for i in overlay.nodes if i not in busy]


# ------------------------------------------------------------------ round times


def _compute(overlay: nx.DiGraph, compute_ms: float | np.ndarray | None) -> np.ndarray:
    n = overlay.number_of_nodes()
    if compute_ms is None:
        return np.array([overlay.nodes[i]["compute_ms"] for i in range(n)], dtype=float)
    return np.broadcast_to(np.asarray(compute_ms, dtype=float), (n,)).copy()


def clock(overlay: nx.DiGraph, rounds: int, compute_ms: float | np.ndarray | None = None) -> np.ndarray:
    """Every silo's emulated clock (ms) after each round, as dfl's runtime advances it.

    ``v_i(k) = max(v_i(k-1) + sTc_i, arrivals)`` over the in-edges strong in round k,
    where a message sent this round arrives at ``v_j(k-1) + sTc_j + transit`` and a
    pipelined one (sent after round ``k - n``) at ``v_j(k - n) + transit``, transit
    being ``d(j, i) - sTc_j``. Works for any overlay (without multiplicities it is
    the plain DPASGD recursion, whose mean round time tends to Karp's cycle time).

    Args:
        rounds: Rounds to run.
        compute_ms: ``s * Tc`` per silo (one value or one per silo); None for the overlay's own.

    Returns:
        Array ``(rounds, N)``: row k is every clock after round k.
    """
    c = _compute(overlay, compute_ms)
    n = overlay.number_of_nodes()
    edges = [(j, i, m, overlay.edges[j, i]["delay"] - overlay.nodes[j]["compute_ms"])
             for (j, i), m in multiplicities(overlay).items()]
    out = np.zeros((rounds, n))
    prev = np.zeros(n)
    for k in range(rounds):
        v = prev + c
        for j, i, m, transit in edges:
            if not strong(m, k):
                continue
            sent = out[k - m, j] if pipelined(m, k) else prev[j] + c[j]
            v[i] = max(v[i], sent + transit)
        out[k] = v
        prev = v
    return out


def mean_round_ms(overlay: nx.DiGraph, rounds: int = DEFAULT_ROUNDS,
                  compute_ms: float | np.ndarray | None = None) -> float:
    """The slowest silo's clock after ``rounds`` rounds over ``rounds``: ms per round of what dfl runs."""
    return float(clock(overlay, rounds, compute_ms)[-1].max() / rounds)


def reference_round_ms(overlay: nx.DiGraph, rounds: int = DEFAULT_ROUNDS) -> list[float]:
    """The round time of every round under the reference code's accounting (see the module docstring)."""
    from dfl.overlay import max_cycle_mean

    n = overlay.number_of_nodes()
    mult = multiplicities(overlay)
    compute = np.array([overlay.nodes[i]["compute_ms"] for i in range(n)], dtype=float)
    tc = float(compute.max())
    accumulated = {e: 0.0 for e in mult}
    was_strong = {e: True for e in mult}
    times = []
    for k in range(rounds):
        w = np.full((n, n), -np.inf)
        np.fill_diagonal(w, compute)
        for (u, v), m in mult.items():
            d = overlay.edges[u, v]["delay"]
            if strong(m, k):
                w[u, v] = d if (k == 0 or was_strong[(u, v)]) else max(tc, d - accumulated[(u, v)])
            else:
                w[u, v] = max(w[u, v], 0.0)
        t = max_cycle_mean(w).ms
        for e, m in mult.items():
            if strong(m, k):
                accumulated[e], was_strong[e] = 0.0, True
            else:
                accumulated[e] += t
                was_strong[e] = False
        times.append(t)
    return times


@dataclass(frozen=True)
class Summary:
    """A multigraph overlay's figures for the overlay table."""

    t_max: int
    states: int
    multiplicities: tuple[int, ...]  # per ring edge, in ring order
    isolated_per_round: float  # mean number of isolated silos per round, over one period
    mean_round_ms: float  # dfl's runtime (the max-plus clock)
    reference_round_ms: float  # the reference code's accounting


def summarize(overlay: nx.DiGraph, rounds: int = DEFAULT_ROUNDS) -> Summary:
    s = num_states(overlay)
    order = _ring_order(overlay)
    mult = multiplicities(overlay)
    return Summary(
        t_max=int(overlay.graph.get("t_max", 1)), states=s,
        multiplicities=tuple(mult[(a, b)] for a, b in zip(order, order[1:] + order[:1])),
        isolated_per_round=float(np.mean([len(isolated(overlay, k)) for k in range(s)])),
        mean_round_ms=mean_round_ms(overlay, rounds),
        reference_round_ms=float(np.mean(reference_round_ms(overlay, rounds))),
    )


def _ring_order(overlay: nx.DiGraph) -> list[int]:
    order, node = [0], next(iter(overlay.successors(0)))
    while node != 0 and len(order) <= overlay.number_of_nodes():
        order.append(node)
        node = next(iter(overlay.successors(node)))
    return order

"""The link delay model ``d_o(i, j)``: how long silo i's update takes to reach silo j.

    d_o(i,j) = s*Tc(i) + l(i,j) + max(outdeg(i)*M/C_up(i), indeg(j)*M/C_dn(j), M/A(i,j))

* ``s`` local steps per round, ``Tc(i)`` ms per local step at silo i;
* ``l(i,j) = 0.0085 ms/km * distance(i,j) + 4 ms``, the propagation latency;
* ``A(i,j) = core capacity / hops(i,j)``: the core path's share for this flow;
* ``C_up``, ``C_dn``: access-link capacities, shared by a silo's concurrent sends
  (``outdeg``) or receives (``indeg``);
* ``M``: the message size in bits.

Times are in milliseconds, capacities in Gbit/s (1 Gbit/s = 1e6 bits/ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dfl.errors import DflError
from dfl.topology import Topology

BITS_PER_MS_PER_GBPS = 1e6
LATENCY_MS_PER_KM = 0.0085
LATENCY_BASE_MS = 4.0


@dataclass(frozen=True, kw_only=True)
class DelayParams:
    """Parameters of the delay model.

    Attributes:
        model_bits: M, bits per message (the flattened parameter buffer x 8).
        compute_ms: Tc, ms per local step: one value, or one per silo.
        local_steps: s, local steps per round.
        access_up_gbps: C_up, per silo's uplink (one value for all silos).
        access_dn_gbps: C_dn, per silo's downlink.
        core_gbps: capacity of a core path before it is shared by hops.
        latency_ms_per_km: slope of the propagation latency.
        latency_base_ms: fixed latency per message.
    """

    model_bits: float
    compute_ms: float | tuple[float, ...] = 0.0
    local_steps: int = 1
    access_up_gbps: float = 10.0
    access_dn_gbps: float = 10.0
    core_gbps: float = 1.0
    latency_ms_per_km: float = LATENCY_MS_PER_KM
    latency_base_ms: float = LATENCY_BASE_MS

    def __post_init__(self) -> None:
        if isinstance(self.compute_ms, list):
            object.__setattr__(self, "compute_ms", tuple(self.compute_ms))
        for key in ("model_bits", "access_up_gbps", "access_dn_gbps", "core_gbps"):
            if not getattr(self, key) > 0:
                raise DflError(f"{key} must be > 0, got {getattr(self, key)}")
        for key in ("latency_ms_per_km", "latency_base_ms"):
            if not getattr(self, key) >= 0:
                raise DflError(f"{key} must be >= 0, got {getattr(self, key)}")
        if self.local_steps < 1:
            raise DflError(f"local_steps must be >= 1, got {self.local_steps}")
        tcs = self.compute_ms if isinstance(self.compute_ms, tuple) else (self.compute_ms,)
        for i, tc in enumerate(tcs):
            if not tc >= 0:
                raise DflError(f"compute_ms[{i}] must be >= 0, got {tc}")

    def compute_vector(self, num_silos: int) -> np.ndarray:
        """``s * Tc(i)`` for every silo, in ms."""
        if isinstance(self.compute_ms, tuple):
            if len(self.compute_ms) != num_silos:
                raise DflError(f"compute_ms has {len(self.compute_ms)} values for {num_silos} silos")
            tc = np.asarray(self.compute_ms, dtype=float)
        else:
            tc = np.full(num_silos, float(self.compute_ms))
        return self.local_steps * tc

    def transfer_ms(self, gbps: float | np.ndarray) -> float | np.ndarray:
        """Time to push one message through ``gbps`` of capacity."""
        return self.model_bits / (np.asarray(gbps) * BITS_PER_MS_PER_GBPS)


def latency_ms(topo: Topology, params: DelayParams) -> np.ndarray:
    """``l(i,j)`` for every pair (0 on the diagonal)."""
    lat = params.latency_ms_per_km * topo.distance + params.latency_base_ms
    np.fill_diagonal(lat, 0.0)
    return lat


def delay_matrix(topo: Topology, params: DelayParams, outdeg: np.ndarray, indeg: np.ndarray) -> np.ndarray:
    """``d_o(i,j)`` for every ordered pair, given each silo's overlay degrees.

    Args:
        outdeg: out-degree of each silo in the overlay (concurrent sends).
        indeg: in-degree of each silo (concurrent receives).
    """
    n = topo.num_silos
    outdeg = np.maximum(np.asarray(outdeg, dtype=float), 1.0)
    indeg = np.maximum(np.asarray(indeg, dtype=float), 1.0)
    up = outdeg[:, None] * params.transfer_ms(params.access_up_gbps) * np.ones((1, n))
    dn = indeg[None, :] * params.transfer_ms(params.access_dn_gbps) * np.ones((n, 1))
    hops = np.maximum(topo.hops, 1)
    core = params.transfer_ms(params.core_gbps / hops)
    transfer = np.maximum(np.maximum(up, dn), core)
    d = params.compute_vector(n)[:, None] + latency_ms(topo, params) + transfer
    np.fill_diagonal(d, 0.0)
    return d


def link_delay_matrix(topo: Topology, params: DelayParams) -> np.ndarray:
    """``d_o`` with every degree 1: the cost of a link on its own, used to choose overlays."""
    ones = np.ones(topo.num_silos)
    return delay_matrix(topo, params, ones, ones)

"""The d_o(i,j) delay model against hand-computed values."""

import numpy as np
import pytest

from dfl import delay, topology
from dfl.errors import DflError


def test_delay_matches_formula_by_hand():
    topo = topology.load("gaia")
    p = delay.DelayParams(model_bits=1e7, compute_ms=5.0, local_steps=2, access_up_gbps=10, access_dn_gbps=2,
                          core_gbps=1.0)
    outdeg = np.full(11, 3)
    indeg = np.full(11, 4)
    d = delay.delay_matrix(topo, p, outdeg, indeg)
    i, j = 0, 5  # Virginia -> Tokyo
    lat = 0.0085 * topo.distance[i, j] + 4.0
    up = 3 * 1e7 / (10 * 1e6)  # 3 ms
    dn = 4 * 1e7 / (2 * 1e6)  # 20 ms
    core = 1e7 / (1e6 / topo.hops[i, j])  # 10 ms
    assert d[i, j] == pytest.approx(2 * 5.0 + lat + max(up, dn, core))
    assert d[i, i] == 0.0


def test_core_share_shrinks_with_hops():
    topo = topology.load("geant")
    p = delay.DelayParams(model_bits=1e8, access_up_gbps=100, access_dn_gbps=100)
    d = delay.link_delay_matrix(topo, p)
    i, j = np.unravel_index(np.argmax(topo.hops), topo.hops.shape)
    lat = delay.latency_ms(topo, p)[i, j]
    assert d[i, j] - lat == pytest.approx(1e8 / 1e6 * topo.hops[i, j])


def test_per_silo_compute():
    p = delay.DelayParams(model_bits=8, compute_ms=(1.0, 2.0, 3.0), local_steps=3)
    assert list(p.compute_vector(3)) == [3.0, 6.0, 9.0]
    with pytest.raises(DflError, match="3 values for 4 silos"):
        p.compute_vector(4)


@pytest.mark.parametrize("key", ["model_bits", "access_up_gbps", "access_dn_gbps", "core_gbps"])
def test_non_positive_capacity_refused(key):
    kwargs = {"model_bits": 8.0, key: 0.0}
    with pytest.raises(DflError, match=f"{key} must be > 0"):
        delay.DelayParams(**kwargs)

"""Overlay designs, Karp's cycle time and the consensus matrices built on them."""

import itertools
import json
import subprocess
import sys

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dfl import delay, mixing, overlay, topology
from dfl.errors import DflError

PARAMS = delay.DelayParams(model_bits=overlay.DEFAULT_MODEL_BITS, compute_ms=4.9)
RESNET18 = delay.DelayParams(model_bits=44_961_717, compute_ms=25.4)


@pytest.fixture(scope="module", params=["gaia", "nws"])
def topo(request):
    return topology.load(request.param)


@pytest.mark.parametrize("design", list(overlay.DESIGNS))
def test_design_spans_and_is_strongly_connected(topo, design):
    g = overlay.build(design, topo, PARAMS)
    assert set(g.nodes) == set(range(topo.num_silos))
    assert nx.is_strongly_connected(g)
    assert all("delay" in data and data["delay"] > 0 for *_, data in g.edges(data=True))
    a = mixing.consensus_matrix(g)
    mixing.validate(a, g)
    if mixing.is_symmetric(g):
        assert np.allclose(a, a.T)


def test_ring_is_hamiltonian(topo):
    g = overlay.ring(topo, PARAMS)
    assert all(d == 1 for _, d in g.in_degree) and all(d == 1 for _, d in g.out_degree)
    cycle = nx.find_cycle(g)
    assert len(cycle) == topo.num_silos


def test_trees_are_trees(topo):
    for design in ("mst", "mbst"):
        g = overlay.build(design, topo, PARAMS)
        assert nx.is_tree(g.to_undirected()) and g.number_of_edges() == 2 * (topo.num_silos - 1)


def test_star_and_complete_shapes(topo):
    n = topo.num_silos
    s = overlay.star(topo, PARAMS)
    c = s.graph["centre"]
    assert s.out_degree(c) == n - 1 and all(s.out_degree(v) == 1 for v in s if v != c)
    assert overlay.complete(topo, PARAMS).number_of_edges() == n * (n - 1)


def test_star_round_is_spec_formula(topo):
    s = overlay.star(topo, PARAMS)
    lam = overlay.cycle_time(s).ms
    tc = PARAMS.compute_ms
    assert overlay.star_round_ms(s) == pytest.approx(2 * (lam - tc) + tc)


@pytest.mark.parametrize("params", [PARAMS, RESNET18], ids=["dronet", "resnet18"])
def test_ring_beats_mst_and_star(topo, params):
    t = {d: overlay.round_ms(overlay.build(d, topo, params)) for d in ("ring", "mst", "star")}
    assert t["ring"] < t["mst"] < t["star"]


def test_mbst_no_worse_than_mst(topo):
    assert overlay.round_ms(overlay.mbst(topo, PARAMS)) <= overlay.round_ms(overlay.mst(topo, PARAMS)) + 1e-9


def test_complete_mixing_is_uniform():
    g = overlay.complete(topology.load("gaia"), PARAMS)
    assert np.allclose(mixing.consensus_matrix(g), 1 / 11)


def test_ring_mixing_is_half_predecessor():
    g = overlay.ring(topology.load("gaia"), PARAMS)
    a = mixing.consensus_matrix(g)
    for u, v in g.edges:
        assert a[v, u] == 0.5 and a[v, v] == 0.5


def test_uniform_ring_cycle_time_is_the_edge_delay():
    g = nx.DiGraph(design="ring")
    for i in range(7):
        g.add_node(i, compute_ms=1.0)
        g.add_edge(i, (i + 1) % 7, delay=12.5)
    assert overlay.cycle_time(g).ms == pytest.approx(12.5)


def test_not_strongly_connected_refused():
    g = nx.DiGraph(design="custom")
    g.add_node(0, compute_ms=0, label="a")
    g.add_node(1, compute_ms=0, label="b")
    g.add_edge(0, 1, delay=1.0)
    with pytest.raises(DflError, match="not strongly connected"):
        overlay.cycle_time(g)


def test_unknown_design_refused():
    with pytest.raises(DflError, match="unknown overlay design 'hypercube'"):
        overlay.build("hypercube", topology.load("gaia"), PARAMS)


def _brute_force_max_cycle_mean(w):
    g = nx.DiGraph()
    n = len(w)
    g.add_nodes_from(range(n))
    g.add_edges_from((i, j) for i in range(n) for j in range(n) if np.isfinite(w[i, j]))
    best = -np.inf
    for cyc in nx.simple_cycles(g):
        edges = list(zip(cyc, cyc[1:] + cyc[:1]))
        best = max(best, sum(w[u, v] for u, v in edges) / len(edges))
    return best


@st.composite
def digraphs(draw):
    n = draw(st.integers(2, 6))
    weights = draw(st.lists(st.floats(0, 100, allow_nan=False), min_size=n * n, max_size=n * n))
    present = draw(st.lists(st.booleans(), min_size=n * n, max_size=n * n))
    w = np.where(np.array(present).reshape(n, n), np.array(weights).reshape(n, n), -np.inf)
    for i in range(n):  # a ring guarantees at least one cycle
        w[i, (i + 1) % n] = max(w[i, (i + 1) % n], draw(st.floats(0, 100)))
    return w


@settings(max_examples=150, deadline=None)
@given(digraphs())
def test_karp_equals_brute_force(w):
    result = overlay.max_cycle_mean(w)
    assert result.ms == pytest.approx(_brute_force_max_cycle_mean(w), rel=1e-9, abs=1e-9)
    cyc = result.cycle
    mean = np.mean([w[u, v] for u, v in zip(cyc, cyc[1:] + cyc[:1])])
    assert mean == pytest.approx(result.ms, rel=1e-9, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.integers(4, 10), st.integers(0, 10_000))
def test_local_search_never_worse(n, seed):
    rng = np.random.default_rng(seed)
    d = rng.uniform(1, 100, size=(n, n))
    start = list(rng.permutation(n))
    better = overlay.improve_ring(start, d)
    assert sorted(better) == list(range(n))
    assert overlay.ring_length(better, d) <= overlay.ring_length(start, d) + 1e-9


def test_local_search_finds_optimum_on_small_instance():
    rng = np.random.default_rng(3)
    d = rng.uniform(1, 100, size=(6, 6))
    best = min(overlay.ring_length([0, *p], d) for p in itertools.permutations(range(1, 6)))
    found = overlay.ring_length(overlay.improve_ring(list(range(6)), d), d)
    assert found <= best * 1.10


def test_cli_table_json():
    proc = subprocess.run([sys.executable, "-m", "dfl.overlay", "--topology", "gaia", "--json"],
                          capture_output=True, text=True, check=True)
    rows = {r["design"]: r for r in json.loads(proc.stdout)}
    assert set(rows) == set(overlay.DESIGNS)
    assert rows["star"]["speedup_vs_star"] == pytest.approx(1.0)
    assert rows["ring"]["max_in_degree"] == 1


def test_cli_bad_capacity_one_line():
    proc = subprocess.run([sys.executable, "-m", "dfl.overlay", "--core-gbps", "-1"], capture_output=True, text=True)
    assert proc.returncode == 2 and "core_gbps must be > 0" in proc.stderr and "Traceback" not in proc.stderr


def test_cli_save_writes_graphs(tmp_path):
    subprocess.run([sys.executable, "-m", "dfl.overlay", "--topology", "gaia", "--save", str(tmp_path)],
                   capture_output=True, text=True, check=True)
    g = nx.read_gml(tmp_path / "gaia-ring.gml", label="id")
    assert g.number_of_edges() == 11
    pytest.importorskip("matplotlib")
    assert (tmp_path / "gaia-ring.png").stat().st_size > 1000

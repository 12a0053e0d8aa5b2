"""Topology files: the committed graphs load, and malformed ones are refused by name."""

import subprocess
import sys

import networkx as nx
import numpy as np
import pytest

from dfl import topology
from dfl.errors import DflError

SIZES = {"gaia": 11, "nws": 22, "geant": 40, "exodus": 79, "ebone": 87}


@pytest.mark.parametrize("name", topology.NAMES)
def test_builtin_topologies_load_completed(name):
    topo = topology.load(name)
    assert topo.num_silos == SIZES[name]
    n = topo.num_silos
    assert topo.distance.shape == (n, n) and topo.hops.shape == (n, n)
    assert np.allclose(topo.distance, topo.distance.T)
    assert (np.diag(topo.hops) == 0).all()
    off = ~np.eye(n, dtype=bool)
    assert (topo.hops[off] >= 1).all()
    # the completion never beats Dijkstra and agrees with it
    lengths = dict(nx.all_pairs_dijkstra_path_length(topo.links, weight="distance"))
    for i in range(0, n, 7):
        for j in range(n):
            assert topo.distance[i, j] == pytest.approx(lengths[i][j])
    assert topo.completed().number_of_edges() == n * (n - 1) // 2


def test_gaia_is_complete_and_named():
    topo = topology.load("gaia")
    assert topo.labels[0] == "Virginia" and "Sao Paulo" in topo.labels
    assert (topo.hops[~np.eye(11, dtype=bool)] == 1).all()
    assert topo.positions is not None


def test_hops_follow_the_shortest_path():
    g = nx.Graph()
    g.add_edge(0, 1, distance=1.0)
    g.add_edge(1, 2, distance=1.0)
    g.add_edge(0, 2, distance=5.0)
    g.add_edge(2, 3, distance=0.0)
    dist, hops = topology._all_pairs(g, 4)
    assert dist[0, 2] == 2.0 and hops[0, 2] == 2
    assert dist[0, 3] == 2.0 and hops[0, 3] == 3
    assert dist[2, 3] == 0.0 and hops[2, 3] == 1


def _write(tmp_path, body, name="bad.gml"):
    path = tmp_path / name
    path.write_text("graph [\n" + body + "\n]\n")
    return path


def _nodes(n):
    return "\n".join(f'node [ id {i} label "s{i}" ]' for i in range(n))


@pytest.mark.parametrize("body, fragment", [
    (_nodes(3) + "\nedge [ source 0 target 1 ]\nedge [ source 1 target 2 distance 3 ]", "edge s0 - s1 has no distance"),
    (_nodes(3) + "\nedge [ source 0 target 1 distance -1 ]\nedge [ source 1 target 2 distance 3 ]", "distance -1"),
    (_nodes(3) + "\nedge [ source 0 target 1 distance 2 ]", "disconnected"),
    ('node [ id 0 label "a" ]\nnode [ id 1 label "a" ]\nedge [ source 0 target 1 distance 1 ]', "duplicate node label 'a'"),
    (_nodes(1), "at least 2 nodes"),
])
def test_malformed_topology_refused(tmp_path, body, fragment):
    path = _write(tmp_path, body)
    with pytest.raises(DflError) as err:
        topology.load(path)
    assert fragment in str(err.value)
    assert str(path) in str(err.value)


def test_unknown_name_refused():
    with pytest.raises(DflError, match="unknown topology 'atlantis'"):
        topology.load("atlantis")


def test_convert_roundtrip(tmp_path):
    raw = _write(tmp_path, _nodes(3) + "\nedge [ source 0 target 1 distance 2 ]\nedge [ source 1 target 2 distance 3 ]", "raw.gml")
    topo = topology.convert(raw, tmp_path / "out.gml", name="tri")
    assert topo.name == "tri" and topo.labels == ("s0", "s1", "s2")
    assert topo.distance[0, 2] == 5.0 and topo.hops[0, 2] == 2


def test_cli_error_is_one_line(tmp_path):
    path = _write(tmp_path, _nodes(3) + "\nedge [ source 0 target 1 distance 2 ]")
    proc = subprocess.run([sys.executable, "-m", "dfl.topology", "show", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "disconnected" in proc.stderr
    assert "Traceback" not in proc.stderr

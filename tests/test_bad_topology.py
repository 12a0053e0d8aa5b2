"""Malformed topology files: each is refused with one line naming the file, the line, the node and the field.

Every case writes its file in tmp_path with known line numbers, so the tests
also check that the line blamed is the one at fault (networkx's reader blames
a key without a value on the next line, and a missing ']' or quote on the
end of the file).
"""

from __future__ import annotations

import pytest

from dfl import topology
from dfl.errors import DflError, run_cli

NODE_B = '  node [ id 1 label "b" lat 1.0 lon 2.0 ]'
EDGE = "  edge [ source 0 target 1 distance 5 ]"


def write(tmp_path, lines, name="bad.gml"):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def node_a(*fields, node_b=NODE_B, more=()):
    """A two-silo graph whose node 0 ('a') starts on line 2 and has ``fields`` from line 5 on."""
    return ["graph [", "  node [", "    id 0", '    label "a"', *(f"    {f}" for f in fields), "  ]", node_b, EDGE,
            *more, "]"]


def refused(path, line, *fragments, call=topology.load):
    """The one-line error for ``path``: it starts with the file and the line at fault and has ``fragments``."""
    with pytest.raises(DflError) as err:
        call(path)
    msg = str(err.value)
    assert "\n" not in msg, msg
    assert msg.startswith(f"{path}: line {line}: "), msg
    for fragment in fragments:
        assert fragment in msg, msg
    return msg


# ---------------------------------------------------------------------------- coordinates

@pytest.mark.parametrize("fields, line, fragments", [
    (["lat 95.0", "lon 10"], 5, ("node 0 'a'", "lat 95.0", "outside [-90, 90]")),
    (["lat -90.5", "lon 10"], 5, ("node 0 'a'", "lat -90.5", "outside [-90, 90]")),
    (["lat 5", "lon -200.5"], 6, ("node 0 'a'", "lon -200.5", "outside [-180, 180]")),
    (["lat 5", 'lon "181 E"'], 6, ("node 0 'a'", "lon '181 E'", "outside [-180, 180]")),
    (['lat "-38.9 S"', "lon 1"], 5, ("node 0 'a'", "lat '-38.9 S'", "both a sign and a hemisphere")),
    (['lat "38.9 E"', "lon 1"], 5, ("node 0 'a'", "lat '38.9 E'", "a latitude takes N or S")),
    (["lat 1", 'lon "77 N"'], 6, ("node 0 'a'", "lon '77 N'", "a longitude takes E or W")),
    (['lat "38 54 N"', "lon 1"], 5, ("node 0 'a'", "lat '38 54 N'", "not a number of degrees")),
    (['lat "north"', "lon 1"], 5, ("node 0 'a'", "lat 'north'", "not a number of degrees")),
    (['lat ""', "lon 1"], 5, ("node 0 'a'", "lat ''", "not a number of degrees")),
    (["lat NAN", "lon 1"], 5, ("node 0 'a'", "lat nan", "not a finite number")),
    (["lat +INF", "lon 1"], 5, ("node 0 'a'", "lat inf", "not a finite number")),
    (["lat [ deg 5 ]", "lon 1"], 5, ("node 0 'a'", "lat '[...]'", "not a number of degrees")),
    (["lat 5"], 5, ("node 0 'a' has lat but no lon",)),
    (["Longitude 5"], 5, ("node 0 'a' has Longitude but no Latitude",)),
    (["lat 1", "lon 2", "Latitude 1", "Longitude 2"], 7, ("node 0 'a'", "both lat/lon and Latitude/Longitude")),
    (["lat 1", "lat 2", "lon 3"], 6, ("node 0 'a'", "'lat' given twice (on lines 5 and 6)")),
])
def test_bad_coordinates_refused(tmp_path, fields, line, fragments):
    refused(write(tmp_path, node_a(*fields)), line, *fragments)


def test_coordinates_on_some_nodes_only_refused(tmp_path):
    """Positions used to vanish silently when one node lacked them."""
    path = write(tmp_path, node_a("lat 1", "lon 2", node_b='  node [ id 1 label "b" ]'))
    refused(path, 8, "node 1 'b' has no lat/lon, but node 0 'a' (line 2) has", "every node coordinates or none")


@pytest.mark.parametrize("lat, lon, expected", [
    ('"38.9 N"', '"77.0 W"', (38.9, -77.0)),
    ('"38.9n"', '"77W"', (38.9, -77.0)),
    ('"33.9 S"', '"151.2 E"', (-33.9, 151.2)),
    ('"-33.9"', '"151.2"', (-33.9, 151.2)),
    ("90", "-180", (90.0, -180.0)),
])
def test_hemisphere_and_string_coordinates_parsed(tmp_path, lat, lon, expected):
    """A hemisphere letter is accepted deliberately (S and W negate); see topology.coordinate."""
    topo = topology.load(write(tmp_path, node_a(f"lat {lat}", f"lon {lon}")))
    assert topo.positions[0] == pytest.approx(expected)
    assert topo.positions[1] == (1.0, 2.0)


def test_latitude_longitude_spelling_read(tmp_path):
    node_b = '  node [ id 1 label "b" Latitude 1.0 Longitude 2.0 ]'
    topo = topology.load(write(tmp_path, node_a("Latitude 48.85", "Longitude 2.35", node_b=node_b)))
    assert topo.positions == ((48.85, 2.35), (1.0, 2.0))


def test_unquoted_hemisphere_blamed_on_its_own_line(tmp_path):
    """networkx reports `lat 38.9 N` at the ']' on the next line; the word N is on line 5."""
    path = write(tmp_path, node_a("lat 38.9 N", "lon 77.0 W"))
    refused(path, 5, "not a readable GML graph", "node 0 'a'", "'N' has no value", 'quote the whole value')


# ---------------------------------------------------------------------------- GML syntax

@pytest.mark.parametrize("lines, line, fragments", [
    (["graph [", "  node [", "    id 0", "    label", "  ]", NODE_B, EDGE, "]"], 4, ("node 0: 'label' has no value",)),
    (["graph [", "  node [", "    id 0", '    label "a', "  ]", NODE_B, EDGE, "]"], 4,
     ("string is not closed on its line",)),
    (["graph [", "  node [", "    id 0", '    label "a"', NODE_B, EDGE, "]"], 5,
     ("'node' inside node 0 'a', which starts at line 2", "']' missing")),
    (["graph [", '  node [ id 0 label "a" ]', NODE_B, EDGE, "]", "]"], 6, ("this ']' closes nothing",)),
    (["graph [", '  node [ id 0 label "a" $ ]', NODE_B, EDGE, "]"], 2, ("cannot read '$'",)),
    (["graph [", '  node [ id 0 label "a" 7 ]', NODE_B, EDGE, "]"], 2, ("node 0 'a': value 7 has no key",)),
    (["graph [", '  node [ id 0 label "a" ]', NODE_B, EDGE], 1, ("the '[' of the graph opened here is never closed",)),
    (["graph 5"], 1, ("'graph' must be followed by '[ ... ]'",)),
    (["graph [", '  node 5', NODE_B, EDGE, "]"], 2, ("'node' must be followed by '[ ... ]'",)),
    (["graph [", '  node [ id 0 label "a" ]', NODE_B, EDGE, "]", "graph [ ]"], 6, ("a second graph",)),
    (["# nothing but a comment"], 1, ("no 'graph [ ... ]' in the file",)),
    (["graph [", "  name", "]"], 2, ("'name' has no value",)),
])
def test_malformed_gml_refused_at_the_right_line(tmp_path, lines, line, fragments):
    refused(write(tmp_path, lines), line, "not a readable GML graph", *fragments)


def test_non_ascii_byte_refused_at_its_line(tmp_path):
    path = tmp_path / "bad.gml"
    path.write_bytes("\n".join(node_a()).replace('"a"', '"S\u00e3o Paulo"').encode("utf-8"))
    refused(path, 4, "not a readable GML graph", "byte 0xc3 is not ASCII", "&#NNN;")


def test_comment_with_a_quote_is_fine(tmp_path):
    """A comment holding one '"' sends networkx's reader into its multi-line string mode."""
    lines = node_a("lat 1", "lon 2")
    lines.insert(1, '  # the "a" node')
    assert topology.load(write(tmp_path, lines)).labels == ("a", "b")


# ---------------------------------------------------------------------------- nodes and edges

@pytest.mark.parametrize("lines, line, fragments", [
    (["graph [", '  node [ label "a" ]', NODE_B, EDGE, "]"], 2, ("node 'a' has no id",)),
    (["graph [", '  node [ id "x" label "a" ]', NODE_B, EDGE, "]"], 2, ("node 'a': id 'x' must be an integer",)),
    (["graph [", '  node [ id 0.5 label "a" ]', NODE_B, EDGE, "]"], 2, ("node 'a': id 0.5 must be an integer",)),
    (["graph [", '  node [ id 0 id 1 label "a" ]', NODE_B, EDGE, "]"], 2, ("node 0 'a': 'id' given twice",)),
    (["graph [", '  node [ id 1 label "a" ]', NODE_B, EDGE, "]"], 3,
     ("node id 1 is given twice (node 1 'a' at line 2, node 1 'b' at line 3)",)),
    (["graph [", '  node [ id 5 label "a" lat 0 lon 0 ]', NODE_B, "  edge [ source 5 target 1 distance 5 ]", "]"], 2,
     ("node 5 'a': id 5 is not a silo rank", "0..1")),
    (["graph [", '  node [ id 0 label "b" ]', NODE_B, EDGE, "]"], 3, ("duplicate node label 'b' (nodes 0 and 1)",)),
    (["graph [", '  node [ id 0 label "a" lat 1 lon 1 ]', NODE_B, "  edge [ source 0 target 9 distance 5 ]", "]"], 4,
     ("edge #0: target 9 is not a node id",)),
    (["graph [", '  node [ id 0 label "a" lat 1 lon 1 ]', NODE_B, "  edge [ target 1 distance 5 ]", "]"], 4,
     ("edge #0 has no source",)),
    (["graph [", '  node [ id 0 label "a" lat 1 lon 1 ]', NODE_B, EDGE, "  edge [ source 1 target 0 distance 2 ]", "]"],
     5, ("edge b - a appears twice (lines 4 and 5)",)),
    (["graph [", '  node [ id 0 label "a" lat 1 lon 1 ]', NODE_B, "  edge [ source 0 target 1 distance 5 distance 6 ]",
      "]"], 4, ("edge a - b: 'distance' given twice",)),
    (["graph [", '  node [ id 0 label "a" lat 1 lon 1 ]', NODE_B, "  edge [ source 0 target 1 ]", "]"], 4,
     ("edge a - b has no distance",)),
    (["graph [", '  node [ id 0 label "a" lat 1 lon 1 ]', NODE_B, "  edge [ source 0 target 1", '    distance "far"',
      "  ]", "]"], 5, ("edge a - b has distance 'far'",)),
])
def test_bad_nodes_and_edges_refused_at_their_line(tmp_path, lines, line, fragments):
    refused(write(tmp_path, lines), line, *fragments)


# ---------------------------------------------------------------------------- convert

def test_convert_keeps_lat_lon_coordinates(tmp_path):
    """convert used to read only Latitude/Longitude and silently dropped lat/lon."""
    raw = write(tmp_path, node_a('lat "38.9 N"', 'lon "77.0 W"'), "raw.gml")
    topo = topology.convert(raw, tmp_path / "out.gml", name="two")
    assert topo.positions == ((38.9, -77.0), (1.0, 2.0))
    assert "lat 38.9" in (tmp_path / "out.gml").read_text()  # written as signed degrees


def test_convert_keeps_latitude_longitude_coordinates(tmp_path):
    node_b = '  node [ id 1 label "b" Latitude 1.0 Longitude 2.0 ]'
    raw = write(tmp_path, node_a("Latitude 48.85", "Longitude 2.35", node_b=node_b), "raw.gml")
    assert topology.convert(raw, tmp_path / "out.gml", name="two").positions == ((48.85, 2.35), (1.0, 2.0))


@pytest.mark.parametrize("fields, node_b, line, fragment", [
    (["lat 95", "lon 1"], NODE_B, 5, "node 0 'a': lat 95 is outside [-90, 90]"),
    (["lat 1"], NODE_B, 5, "node 0 'a' has lat but no lon"),
    (["Latitude 1", "Longitude 2"], '  node [ id 1 label "b" ]', 8, "node 1 'b' has no lat/lon"),
])
def test_convert_refuses_rather_than_drops_coordinates(tmp_path, fields, node_b, line, fragment):
    raw = write(tmp_path, node_a(*fields, node_b=node_b), "raw.gml")
    refused(raw, line, fragment, call=lambda p: topology.convert(p, tmp_path / "out.gml", name="two"))
    assert not (tmp_path / "out.gml").exists()


def test_convert_refuses_malformed_raw_file(tmp_path):
    raw = write(tmp_path, ["graph [", "  node [", "    id 0", "    label", "  ]", "]"], "raw.gml")
    refused(raw, 4, "'label' has no value", call=lambda p: topology.convert(p, tmp_path / "out.gml", name="x"))


def test_convert_keeps_the_shortest_parallel_link(tmp_path):
    more = ("  multigraph 1", "  edge [ source 1 target 0 distance 3 ]")
    raw = write(tmp_path, node_a("lat 0", "lon 0", more=more), "raw.gml")
    assert topology.convert(raw, tmp_path / "out.gml", name="two").distance[0, 1] == 3.0


# ---------------------------------------------------------------------------- command line

@pytest.mark.parametrize("argv", [["show", "{bad}"], ["convert", "{bad}", "{out}", "--name", "x"]])
def test_cli_error_is_one_line(tmp_path, capsys, argv):
    bad = write(tmp_path, node_a("lat 38.9 N", "lon 1"))
    args = [a.format(bad=bad, out=tmp_path / "out.gml") for a in argv]
    with pytest.raises(SystemExit) as exit_info:
        run_cli(topology.main, args)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {bad}: line 5: ") and "\n" not in err and "'N' has no value" in err, err

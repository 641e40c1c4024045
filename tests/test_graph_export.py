"""`rag3dsg export`: GraphML and networkx node-link JSON that networkx reads back, "near" both ways."""

from __future__ import annotations

import json

import networkx as nx
import pytest

from backend.cli import main as rag3dsg
from backend.export.graph_formats import ExportConfig, export_graph, to_networkx
from backend.graph.scene_graph import Edge
from tests.graph_fixtures import CAPTIONS, saved_run, small_graph

NEAR = {(4, 3), (1, 3), (2, 1)}
DIRECTED = {(6, 3, "on"), (5, 3, "on")}


def edge_set(g) -> set[tuple[int, int, str]]:
    return {(int(u), int(v), d["relation"]) for u, v, d in g.edges(data=True)}


def test_graphml_reads_back_with_scalars_and_near_both_ways(tmp_path):
    run = saved_run(tmp_path)
    out, graph, edges = export_graph(ExportConfig(run=run, format="graphml"))
    assert out == run / "graph.graphml" and edges == 5 + 3
    g = nx.read_graphml(out, node_type=int)
    assert g.number_of_nodes() == 8 and g.number_of_edges() == 8
    expected = DIRECTED | {(a, b, "near") for a, b in NEAR} | {(b, a, "near") for a, b in NEAR}
    assert edge_set(g) == expected
    assert not any(rel != "near" and (v, u, rel) in edge_set(g) for u, v, rel in edge_set(g))  # on stays one way
    mirrored = {(u, v) for u, v, d in g.edges(data=True) if d["mirrored"]}
    assert mirrored == {(b, a) for a, b in NEAR}
    for node in graph.nodes:
        attrs = g.nodes[node.id]
        assert attrs["caption"] == CAPTIONS[node.id] and attrs["is_background"] is node.is_background
        assert (attrs["x"], attrs["y"], attrs["z"]) == pytest.approx(tuple(node.center))
        assert (attrs["extent_x"], attrs["extent_y"], attrs["extent_z"]) == pytest.approx(tuple(node.extent))
        assert json.loads(attrs["crop_captions"]) == node.crop_captions
        assert isinstance(attrs["n_points"], int) and isinstance(attrs["reliability"], float)
        assert ("rag_anchor" in attrs) == (node.rag_anchor is not None)  # GraphML has no null: left out
    assert g.nodes[2]["rag_anchor"] == 3
    assert json.loads(g.graph["provenance"]) == graph.provenance


def test_networkx_json_reads_back_as_the_same_multidigraph(tmp_path):
    run = saved_run(tmp_path)
    out, graph, _ = export_graph(ExportConfig(run=run, format="networkx-json", out=tmp_path / "x" / "g.json"))
    data = json.loads(out.read_text(encoding="utf-8"))
    g = nx.node_link_graph(data, edges="edges")
    assert isinstance(g, nx.MultiDiGraph) and g.number_of_nodes() == 8 and g.number_of_edges() == 8
    assert edge_set(g) == edge_set(to_networkx(graph))
    assert g.nodes[1]["center"] == graph.node(1).center and g.nodes[1]["rag_anchor"] is None
    assert g.graph["provenance"] == graph.provenance
    assert {k for _, _, k in g.edges(keys=True)} == {"on", "near"}


def test_near_stored_both_ways_is_not_doubled():
    graph = small_graph()
    graph.edges.append(Edge(3, 4, "near", "desk beside the lamp"))
    g = to_networkx(graph)
    assert g.number_of_edges(4, 3) == 1 and g.number_of_edges(3, 4) == 1
    assert not g.edges[3, 4, "near"]["mirrored"] and not g.edges[4, 3, "near"]["mirrored"]


def test_the_export_command_and_its_errors(tmp_path, capsys):
    run = saved_run(tmp_path)
    assert rag3dsg(["export", str(run), "--format", "graphml"]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {run / 'graph.graphml'}: 8 nodes, 8 edges (graphml; near in both directions)"
    assert nx.read_graphml(run / "graph.graphml").number_of_nodes() == 8
    assert rag3dsg(["export", str(run), "--format", "networkx-json", "--out", str(tmp_path / "g.json")]) == 0
    assert nx.node_link_graph(json.loads((tmp_path / "g.json").read_text()), edges="edges").number_of_edges() == 8
    capsys.readouterr()
    (run / "graph.json").unlink()
    assert rag3dsg(["export", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"rag3dsg export: error: {run / 'graph.json'}: no such file (is {run} the output of `rag3dsg build`?)"
    (run / "graph.json").write_text("{not json", encoding="utf-8")
    assert rag3dsg(["export", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a readable scene graph" in err and "\n" not in err


def test_a_failed_export_leaves_the_earlier_file_as_it_was(tmp_path, monkeypatch):
    run = saved_run(tmp_path)
    out, _, _ = export_graph(ExportConfig(run=run))
    before = out.read_bytes()

    def write_half_then_fail(g, f):
        f.write(b"<?xml half a file")
        raise OSError("disk full")

    monkeypatch.setattr(nx, "write_graphml", write_half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        export_graph(ExportConfig(run=run))
    assert out.read_bytes() == before and not list(run.glob("*.part"))


@pytest.mark.parametrize("command, positional", [("query", ["RUN", "TEXT"]), ("export", ["RUN"])])
def test_query_and_export_help_name_their_positional_arguments(command, positional, capsys):
    assert rag3dsg([command, "--help"]) == 0
    text = capsys.readouterr().out
    usage = text.splitlines()[0]
    assert usage.startswith(f"usage: rag3dsg {command} ") and [w for w in usage.split() if w in positional] == positional
    assert "--config FILE.yaml" in text and "--run " not in text and "--text " not in text

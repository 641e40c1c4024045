"""`rag3dsg export RUN --format graphml|networkx-json`: the scene graph for other tools.

Both formats hold one networkx MultiDiGraph (`to_networkx`):

- nodes keyed by node id, with graph.json's fields; GraphML allows only scalars, so there the
  centre becomes x, y, z, the extent extent_x, extent_y, extent_z (metres, map frame), the crop
  captions a JSON list in a string, and a field that is null (rag_anchor, reshot_caption,
  consensus_caption) is left out. networkx-json keeps the lists and the nulls.
- edges "source relation target" keyed by their relation, with `relation` and `reason`
  (graph.json records no confidence). "near" is symmetric: every near edge is there in both
  directions, the one graph.json does not store marked `mirrored` = true. "on", "in" and
  "part of" stay directed.
- graph attributes: where it came from, and the build's provenance (a JSON string in GraphML).

networkx-json is `networkx.node_link_data(G, edges="edges")`; read it back with
`networkx.node_link_graph(data, edges="edges")`. GraphML reads back with `networkx.read_graphml`
(node ids come back as strings unless `node_type=int`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated, Literal, Optional

from tyro.conf import Positional, arg

from backend.graph.run_graph import load_run_graph
from backend.graph.scene_graph import SceneGraph
from shared.atomic_file import atomic_path

SYMMETRIC_RELATIONS = ("near",)
"""Relations that hold both ways; the others read "source relation target" only."""
DEFAULT_NAMES = {"graphml": "graph.graphml", "networkx-json": "graph.networkx.json"}


@dataclass
class ExportConfig:
    """`rag3dsg export RUN`: write a run's scene graph as GraphML or networkx node-link JSON."""

    run: Positional[Annotated[Path, arg(metavar="RUN")]]
    """The run directory of `rag3dsg build` (graph.json)."""
    format: Literal["graphml", "networkx-json"] = "graphml"
    """graphml (scalar attributes, for Gephi, yEd, Cytoscape, networkx) or networkx-json (node_link_data)."""
    out: Optional[Path] = None
    """The file to write (default RUN/graph.graphml or RUN/graph.networkx.json)."""


def _networkx():
    try:
        import networkx
    except ImportError as exc:
        raise ImportError("rag3dsg export needs networkx: pip install 'rag3dsg[backend]'") from exc
    return networkx


def to_networkx(graph: SceneGraph, source: str = ""):
    """The scene graph as a networkx MultiDiGraph, "near" in both directions (see the module docs)."""
    nx = _networkx()

    g = nx.MultiDiGraph(generator="rag3dsg export", source=source, near="both directions; mirrored=true marks the copy",
                        provenance=graph.provenance)
    for node in graph.nodes:
        attrs = asdict(node)
        del attrs["id"]  # the node's key
        g.add_node(node.id, **attrs)
    stored = {(e.source, e.target, e.relation) for e in graph.edges}
    for edge in graph.edges:
        g.add_edge(edge.source, edge.target, key=edge.relation, relation=edge.relation, reason=edge.reason, mirrored=False)
    for edge in graph.edges:
        if edge.relation in SYMMETRIC_RELATIONS and (edge.target, edge.source, edge.relation) not in stored:
            g.add_edge(edge.target, edge.source, key=edge.relation, relation=edge.relation, reason=edge.reason,
                       mirrored=True)
    return g


def graphml_scalars(attrs: dict) -> dict:
    """Node attributes as GraphML allows them: str, int, float, bool; None left out."""
    flat: dict = {}
    for name, value in attrs.items():
        if value is None:
            continue
        if name == "center":
            flat.update(x=float(value[0]), y=float(value[1]), z=float(value[2]))
        elif name == "extent":
            flat.update(extent_x=float(value[0]), extent_y=float(value[1]), extent_z=float(value[2]))
        elif isinstance(value, (list, tuple, dict)):
            flat[name] = json.dumps(value)
        else:
            flat[name] = value
    return flat


def to_graphml_graph(graph: SceneGraph, source: str = ""):
    """`to_networkx` with every attribute a GraphML scalar."""
    g = to_networkx(graph, source)
    for node_id in g.nodes:
        attrs = graphml_scalars(g.nodes[node_id])
        g.nodes[node_id].clear()
        g.nodes[node_id].update(attrs)
    g.graph["provenance"] = json.dumps(g.graph["provenance"], sort_keys=True)
    return g


def _write_atomically(path: Path, write) -> None:
    """`write(file)` into a temporary file beside `path`, then put it in place (a failure leaves `path` as it was)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        write(f)


def export_graph(config: ExportConfig) -> tuple[Path, SceneGraph, int]:
    """Write the export; (the file written, the graph, the number of edges written)."""
    nx = _networkx()

    graph = load_run_graph(config.run)
    out = Path(config.out) if config.out is not None else Path(config.run) / DEFAULT_NAMES[config.format]
    source = str(Path(config.run) / "graph.json")
    if config.format == "graphml":
        g = to_graphml_graph(graph, source)
        _write_atomically(out, lambda f: nx.write_graphml(g, f))
    else:
        g = to_networkx(graph, source)
        data = nx.node_link_data(g, edges="edges")
        _write_atomically(out, lambda f: f.write((json.dumps(data, indent=1) + "\n").encode("utf-8")))
    return out, graph, g.number_of_edges()

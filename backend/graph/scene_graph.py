"""The scene graph a run produces, and its file `graph.json`.

    {
      "format_version": 1,
      "nodes": [{"id", "caption", "tag", "reliability", "is_background", "rag_anchor", "center",
                 "extent", "n_points", "n_observations", "crop_captions", "reshot_caption",
                 "consensus_caption", "caption_rule"}, ...],
      "edges": [{"source", "target", "relation", "reason"}, ...],
      "provenance": {"config": {...}, "providers": {...}, "versions": {...}, ...}
    }

An edge reads "source relation target": {"source": 12, "target": 3, "relation": "on"} is
"object 12 is on object 3". Relations are "on", "in", "part of" and "near"; pairs judged
"none" get no edge. Node ids are the fused objects' ids; `rag_anchor` is the id of the reliable
node whose caption was the context of this node's re-caption, or null.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

from backend.types import EDGE_RELATIONS, Edge  # noqa: F401  (graph.json's edges; re-exported)

GRAPH_FORMAT_VERSION = 1


@dataclass
class Node:
    """One object of the scene graph."""

    id: int
    caption: str
    """The final caption (after re-shot verification and, for uncertain objects, RAG)."""
    tag: str
    """The caption's canonical head noun (synonyms and modifiers removed), for search and scoring."""
    reliability: float
    """s_hat: mean similarity of the consensus crop captions to the re-shot caption, 0..1."""
    is_background: bool
    """Wall, floor, ceiling or similar: kept in the file, left out of edges and of the RAG document."""
    rag_anchor: Optional[int]
    """The document node whose caption was the RAG context, or None when the node was reliable."""
    center: list[float]
    """Axis-aligned box centre, map frame, metres."""
    extent: list[float]
    """Axis-aligned box size, metres."""
    n_points: int
    n_observations: int
    crop_captions: list[str] = field(default_factory=list)
    """Captions of the object's top-k crops, best crop first."""
    reshot_caption: Optional[str] = None
    consensus_caption: Optional[str] = None
    """The merger's caption from the consensus cluster and the re-shot caption (or "invalid")."""
    caption_rule: str = ""
    """How the final caption was reached (the merge rule, "rag", "passive majority", ...)."""


@dataclass
class SceneGraph:
    nodes: list[Node]
    edges: list[Edge]
    provenance: dict = field(default_factory=dict)
    """The resolved config, the providers' names, package versions, the capture."""

    def node(self, node_id: int) -> Node:
        for node in self.nodes:
            if node.id == node_id:
                return node
        raise KeyError(f"no node {node_id} in the graph")

    def validate(self) -> None:
        ids = [n.id for n in self.nodes]
        if len(set(ids)) != len(ids):
            raise ValueError("graph has repeated node ids")
        known = set(ids)
        for edge in self.edges:
            if edge.source not in known or edge.target not in known:
                raise ValueError(f"edge {edge.source} -> {edge.target} refers to a node not in the graph")
        for node in self.nodes:
            if node.rag_anchor is not None and node.rag_anchor not in known:
                raise ValueError(f"node {node.id}: rag_anchor {node.rag_anchor} is not in the graph")

    def to_dict(self) -> dict:
        return {
            "format_version": GRAPH_FORMAT_VERSION,
            "nodes": [asdict(n) for n in self.nodes],
            "edges": [asdict(e) for e in self.edges],
            "provenance": self.provenance,
        }

    def save(self, path: Path) -> Path:
        self.validate()
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n", encoding="utf-8")
        return path

    @classmethod
    def load(cls, path: Path) -> SceneGraph:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if data.get("format_version") != GRAPH_FORMAT_VERSION:
            raise ValueError(f"{path}: graph format_version {data.get('format_version')!r}, this build reads {GRAPH_FORMAT_VERSION}")
        graph = cls([Node(**n) for n in data["nodes"]], [Edge(**e) for e in data["edges"]], data.get("provenance", {}))
        graph.validate()
        return graph

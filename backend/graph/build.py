"""From described objects and their edges (backend/edges/build.py) to the scene graph."""

from __future__ import annotations

from typing import Sequence

from backend.graph.scene_graph import Edge, Node, SceneGraph
from backend.mapping.objects import MapObject
from backend.semantics.stage import ObjectSemantics


def make_node(obj: MapObject, item: ObjectSemantics) -> Node:
    return Node(
        id=obj.id,
        caption=item.final_caption,
        tag=item.tag,
        reliability=float(item.reliability),
        is_background=bool(item.is_background),
        rag_anchor=item.rag_anchor,
        center=[float(v) for v in obj.center()],
        extent=[float(v) for v in obj.extent()],
        n_points=int(len(obj.points)),
        n_observations=int(obj.n_observations),
        crop_captions=list(item.crop_captions),
        reshot_caption=item.reshot_caption,
        consensus_caption=item.consensus_caption,
        caption_rule=item.caption_rule,
    )


def assemble_graph(objects: Sequence[MapObject], semantics: Sequence[ObjectSemantics], edges: list[Edge],
                   provenance: dict) -> SceneGraph:
    by_id = {s.object_id: s for s in semantics}
    graph = SceneGraph([make_node(o, by_id[o.id]) for o in objects], edges, provenance)
    graph.validate()
    return graph

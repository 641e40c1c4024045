"""The scene graph and its semantic review in the run's Rerun recording.

Entities added to those of rerun_log.py:

    world/graph/nodes              every node's box, labelled "id: caption" (background grey)
    world/graph/edges              one line per edge between box centres, labelled by its relation
    review/crop                    the object's best crop       } on the `object` timeline: one
    review/crops/<k>               all its captioned crops      }
    review/reshot                  its re-shot (best view)      } step per object, so scrubbing
    review/reshot_views/<k>        the other top views          } it walks through the objects
    review/captions                a markdown card: crop captions with their similarity to the
                                   re-shot caption, the consensus, the reliability, the RAG
                                   anchor and the final caption
    review/reliability             the object's reliability (a scalar on the `object` timeline)

`blueprint()` lays it out: the 3D scene graph beside the review panel and the camera images.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from backend.graph.scene_graph import SceneGraph
from backend.semantics.stage import ObjectSemantics
from backend.viz.rerun_log import RerunLog, object_color


def blueprint():
    """Rerun's layout for a `rag3dsg build` recording."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="scene graph"),
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="review/crop", name="best crop"),
                    rrb.Spatial2DView(origin="review/reshot", name="re-shot"),
                ),
                rrb.TextDocumentView(origin="review/captions", name="captions"),
                rrb.Spatial2DView(origin="world/camera/image", name="camera"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def caption_card(item: ObjectSemantics, node_caption: str) -> str:
    lines = [f"### object {item.object_id}: {node_caption}", ""]
    sims = list(item.consensus.similarities) if item.consensus is not None else []
    chosen = set(item.consensus.consensus_indices) if item.consensus is not None else set()
    lines.append("| crop | caption | similarity to re-shot | consensus |")
    lines.append("| --- | --- | --- | --- |")
    for i, caption in enumerate(item.crop_captions):
        sim = f"{sims[i]:.2f}" if i < len(sims) else ""
        lines.append(f"| {i} | {caption} | {sim} | {'yes' if i in chosen else ''} |")
    lines += [
        "",
        f"- re-shot caption: {item.reshot_caption}",
        f"- consensus caption: {item.consensus_caption} ({item.merge_rule or 'no rule'})",
        f"- reliability: {item.reliability:.3f}",
        f"- background: {'yes' if item.is_background else 'no'}",
        f"- RAG anchor: {item.rag_anchor if item.rag_anchor is not None else 'none'}",
        f"- final caption: {item.final_caption} ({item.caption_rule})",
    ]
    return "\n".join(lines)


def log_graph(log: RerunLog, graph: SceneGraph, semantics: Sequence[ObjectSemantics]) -> None:
    rr, s = log.rr, log.stream
    s.reset_time()
    nodes = graph.nodes
    if nodes:
        colors = [np.array([150, 150, 150], np.uint8) if n.is_background else object_color(n.id) for n in nodes]
        s.log("world/graph/nodes", rr.Boxes3D(centers=[n.center for n in nodes],
                                              sizes=[np.maximum(n.extent, 1e-3) for n in nodes],
                                              colors=colors, labels=[f"{n.id}: {n.caption}" for n in nodes]), static=True)
    centers = {n.id: np.asarray(n.center) for n in nodes}
    if graph.edges:
        s.log("world/graph/edges", rr.LineStrips3D([[centers[e.source], centers[e.target]] for e in graph.edges],
                                                   labels=[e.relation for e in graph.edges],
                                                   colors=[[255, 255, 255]]), static=True)
    by_id = {n.id: n for n in nodes}
    for step, item in enumerate(semantics):
        s.set_time("object", sequence=step)
        s.log("review/crops", rr.Clear(recursive=True))
        if item.crop_queries:
            s.log("review/crop", rr.Image(item.crop_queries[item.best_crop].rgb))
            for k, query in enumerate(item.crop_queries):
                s.log(f"review/crops/{k}", rr.Image(query.rgb))
        if item.reshot is not None:
            s.log("review/reshot", rr.Image(item.reshot.best.rgb))
            for k, view in enumerate(item.reshot.rendered[1:], start=1):
                s.log(f"review/reshot_views/{k}", rr.Image(view.rgb))
        s.log("review/captions", rr.TextDocument(caption_card(item, by_id[item.object_id].caption),
                                                 media_type=rr.MediaType.MARKDOWN))
        s.log("review/reliability", rr.Scalars(float(item.reliability)))

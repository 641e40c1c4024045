"""The scene graph and its semantic review in the run's Rerun recording.

Entities added to those of rerun_log.py, all static unless said otherwise:

    world/graph/nodes/<id>           an object node: its box coloured by reliability (red 0 ..
                                     green 1), labelled "id: caption"
    world/graph/nodes/<id>/points    its points, in their colours
    world/graph/background/<id>      a wall, floor or ceiling node (grey box, its points below)
    world/graph/edges/<relation>     one arrow per edge, source -> target, labelled by its
                                     relation (on, in, part_of)
    world/graph/near                 the `near` edges (hidden by the blueprint: they are many)
    world/review/highlight           on the `object` timeline: the reviewed object's box
    world/review/context             ... and the RAG anchor whose caption was its context
    review/crop, review/crops/<k>    its best crop and all captioned crops (`object` timeline)
    review/reshot, review/reshot_views/<k>   its re-shot and the other top views
    review/captions                  a card: crop captions with their similarity to the re-shot
                                     caption, the consensus, reliability, the caption before and
                                     after RAG and why it changed
    review/reliability               reliability per reviewed object (`object` timeline)

`blueprint()` lays it out and opens on the `object` timeline: the finished map (static) with
the reviewed object highlighted, beside its crop, re-shot and caption card.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from backend.graph.scene_graph import Node, SceneGraph
from backend.mapping.objects import MapObject
from backend.semantics.lexicon import canonical
from backend.semantics.stage import ObjectSemantics
from backend.viz.rerun_log import LINE_RADIUS, POINT_RADIUS, RerunLog, png_image, subsample

RELATION_COLORS = {"on": (80, 160, 255), "in": (255, 120, 40), "part of": (200, 80, 255), "near": (170, 170, 170)}
BACKGROUND_COLOR = (150, 150, 150)
HIGHLIGHT_COLOR = (255, 230, 0)
CONTEXT_COLOR = (0, 230, 230)


REVIEW_TILE_PX = 256
"""Crops are shown letterboxed into a square of this side, so the review's 2D view keeps one
frame from object to object (Rerun fits a view to the first image it shows)."""


def review_tile(rgb: np.ndarray, side: int = REVIEW_TILE_PX) -> np.ndarray:
    """`rgb` scaled (nearest neighbour: the provider's pixels, only larger) to fit a dark `side`-square, centred."""
    import cv2

    h, w = rgb.shape[:2]
    scale = side / max(h, w, 1)
    nh, nw = max(1, min(side, round(h * scale))), max(1, min(side, round(w * scale)))
    tile = np.full((side, side, 3), 32, dtype=np.uint8)
    y, x = (side - nh) // 2, (side - nw) // 2
    tile[y:y + nh, x:x + nw] = cv2.resize(np.ascontiguousarray(rgb[..., :3]), (nw, nh), interpolation=cv2.INTER_NEAREST)
    return tile


def reliability_color(reliability: float) -> np.ndarray:
    """Red (0) through yellow to green (1)."""
    r = float(np.clip(reliability, 0.0, 1.0))
    return np.array([255 * min(1.0, 2 * (1 - r)), 255 * min(1.0, 2 * r), 40], dtype=np.uint8)


def relation_entity(relation: str) -> str:
    return "world/graph/near" if relation == "near" else f"world/graph/edges/{relation.replace(' ', '_')}"


def node_entity(node: Node) -> str:
    return f"world/graph/{'background' if node.is_background else 'nodes'}/{node.id}"


def blueprint():
    """Rerun's layout for a `rag3dsg build` recording."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            # The camera's images stay out of the 3D view (its frustum stays in): on the `object`
            # timeline there is no camera pose, and an image without its pinhole is an error badge.
            rrb.Spatial3DView(origin="world", name="scene graph (box colour: reliability, red 0 to green 1)",
                              contents=["+ world/**", "- world/camera/image/rgb", "- world/camera/image/depth",
                                        "- world/camera/image/segments"],
                              overrides={"world/graph/near": rrb.EntityBehavior(visible=False)}),
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="review/crop", name="best crop"),
                    rrb.Spatial2DView(origin="review/reshot", name="re-shot"),
                ),
                rrb.TextDocumentView(origin="review/captions", name="captions"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="review/reliability", name="reliability"),
                    rrb.Spatial2DView(origin="world/camera/image", name="camera (frame timeline)"),
                    active_tab=0,
                ),
                row_shares=[2, 3, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="object", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _why(item: ObjectSemantics, by_id: dict[int, Node]) -> str:
    if item.is_background:
        return "judged background (wall, floor or ceiling): kept out of the RAG document and the edges"
    if item.rag_anchor is None:
        return "reliable enough to join the object document: the consensus caption stands"
    anchor = by_id.get(item.rag_anchor)
    named = f"node {item.rag_anchor} ({anchor.caption})" if anchor is not None else f"node {item.rag_anchor}"
    if item.caption_rule == "rag":
        if item.final_caption == item.consensus_caption:
            outcome = "caption kept"
        elif canonical(item.final_caption) == canonical(item.consensus_caption):  # "tv" for "television"
            outcome = "the same thing in other words"
        else:
            outcome = "caption changed"
        return f"uncertain (outside the reliable document): re-captioned with {named} as context; {outcome}"
    return f"uncertain: asked again with {named} as context, the answer named nothing, the consensus caption stands"


def caption_card(item: ObjectSemantics, node: Node, by_id: dict[int, Node]) -> str:
    """The review's markdown: what each crop was called, what was compared with what, and the
    caption before and after RAG with the reason."""
    crops = ", ".join(f"{c}{' (best)' if i == item.best_crop else ''}" for i, c in enumerate(item.crop_captions))
    lines = [f"### object {item.object_id}: {node.caption}", "", f"- crop captions: {crops or 'none'}",
             f"- re-shot caption: {item.reshot_caption if item.reshot_caption is not None else 'none (no re-shot)'}"]
    consensus = item.consensus
    if consensus is not None:
        against = "the re-shot caption" if consensus.reference == "reshot" else \
            f"the medoid crop caption \"{consensus.reference_caption}\" (the re-shot named nothing, or there was none)"
        lines += ["", f"compared with {against}; answers that named nothing are left out:", "",
                  "| caption | similarity | consensus |", "| --- | --- | --- |"]
        chosen = set(consensus.consensus_indices)
        lines += [f"| {c} | {sim:.2f} | {'yes' if i in chosen else ''} |"
                  for i, (c, sim) in enumerate(zip(consensus.crop_captions, consensus.similarities))]
        lines.append("")
    lines += [
        f"- before RAG (consensus): **{item.consensus_caption}** ({item.merge_rule or 'no rule'})",
        f"- reliability: {item.reliability:.3f}",
        f"- after RAG (final): **{item.final_caption}** ({item.caption_rule})",
        f"- why: {_why(item, by_id)}",
    ]
    return "\n".join(lines)


def _log_nodes(log: RerunLog, graph: SceneGraph, objects: Sequence[MapObject]) -> None:
    rr, s = log.rr, log.stream
    points = {o.id: o for o in objects}
    for node in graph.nodes:
        entity = node_entity(node)
        color = np.array(BACKGROUND_COLOR, np.uint8) if node.is_background else reliability_color(node.reliability)
        s.log(entity, rr.Boxes3D(centers=[node.center], sizes=[np.maximum(node.extent, 1e-3)], colors=[color],
                                 labels=[f"{node.id}: {node.caption}"], show_labels=not node.is_background, radii=LINE_RADIUS),
              static=True)
        obj = points.get(node.id)
        if obj is not None and len(obj.points):
            keep = subsample(np.arange(len(obj.points)), log.config.max_points_per_object)
            colors = obj.colors[keep] if obj.colors is not None and len(obj.colors) == len(obj.points) else color
            s.log(f"{entity}/points", rr.Points3D(obj.points[keep], colors=colors, radii=POINT_RADIUS), static=True)


def _log_edges(log: RerunLog, graph: SceneGraph) -> None:
    rr, s = log.rr, log.stream
    centers = {n.id: np.asarray(n.center, dtype=np.float64) for n in graph.nodes}
    for relation in dict.fromkeys(e.relation for e in graph.edges):
        edges = [e for e in graph.edges if e.relation == relation]
        origins = np.array([centers[e.source] for e in edges])
        vectors = np.array([centers[e.target] for e in edges]) - origins
        s.log(relation_entity(relation), rr.Arrows3D(origins=origins, vectors=vectors, colors=[RELATION_COLORS[relation]],
                                                     labels=[relation] * len(edges), show_labels=relation != "near",
                                                     radii=-1.5), static=True)


def _log_review(log: RerunLog, graph: SceneGraph, semantics: Sequence[ObjectSemantics]) -> None:
    rr, s = log.rr, log.stream
    by_id = {n.id: n for n in graph.nodes}
    semantics = [item for item in semantics if item.object_id in by_id]
    for step, item in enumerate(semantics):
        node = by_id[item.object_id]
        s.set_time("object", sequence=step)
        s.log("review/crops", rr.Clear(recursive=True))
        s.log("review/reshot_views", rr.Clear(recursive=True))
        s.log("world/review/highlight", rr.Boxes3D(centers=[node.center], sizes=[np.asarray(node.extent) * 1.1 + 0.05],
                                                   colors=[HIGHLIGHT_COLOR], radii=-4.0, show_labels=True,
                                                   labels=[f"reviewing {node.id}: {node.caption}"]))
        anchor = by_id.get(item.rag_anchor) if item.rag_anchor is not None else None
        if anchor is not None:
            s.log("world/review/context", rr.Boxes3D(centers=[anchor.center], sizes=[np.asarray(anchor.extent) + 0.05],
                                                     colors=[CONTEXT_COLOR], radii=-3.0, show_labels=True,
                                                     labels=[f"context {anchor.id}: {anchor.caption}"]))
        else:
            s.log("world/review/context", rr.Clear(recursive=False))
        if item.crop_queries:
            s.log("review/crop", rr.Image(review_tile(item.crop_queries[item.best_crop].rgb)).compress(jpeg_quality=90))
            for k, query in enumerate(item.crop_queries):
                s.log(f"review/crops/{k}", rr.Image(review_tile(query.rgb)).compress(jpeg_quality=90))
        else:
            s.log("review/crop", rr.Clear(recursive=False))
        if item.reshot is not None:
            s.log("review/reshot", png_image(item.reshot.best.rgb))
            for k, view in enumerate(item.reshot.rendered[1:], start=1):
                s.log(f"review/reshot_views/{k}", png_image(view.rgb))
        else:
            s.log("review/reshot", rr.Clear(recursive=False))
        s.log("review/captions", rr.TextDocument(caption_card(item, node, by_id), media_type=rr.MediaType.MARKDOWN))
    if semantics:  # one column for the whole plot
        s.send_columns("review/reliability", indexes=[rr.TimeColumn("object", sequence=np.arange(len(semantics)))],
                       columns=rr.Scalars.columns(scalars=np.array([float(i.reliability) for i in semantics])))


def log_graph(log: RerunLog, graph: SceneGraph, semantics: Sequence[ObjectSemantics],
              objects: Sequence[MapObject] = ()) -> None:
    """The finished graph (static) and the per-object review (`object` timeline)."""
    log.stream.reset_time()
    _log_nodes(log, graph, objects)
    _log_edges(log, graph)
    _log_review(log, graph, semantics)

"""Scene-graph quality against the synthetic world's ground truth (node and edge precision).

A node is matched to the ground-truth instance holding the majority of its fused object's votes
(see mapping_metrics). Following the paper's human evaluation on Replica (precision, valid
count, duplicates), here measured instead of judged:

- valid nodes: not marked background and with a caption other than "invalid";
- a valid node is correct when it is matched to an object of interest and its caption names
  that object's category (the category, a synonym, or a generic name such as "table" for a
  desk: `backend.semantics.lexicon.names_category`);
- node precision = correct / valid;
- duplicates: valid nodes matched to an object of interest that another valid node is already
  matched to (per object, matched valid nodes - 1), whatever their captions: a fragment of an
  object shown as a second node is a duplicate whether it is named right or not. Counted over
  objects of interest only, as mapping's duplicates are (a second wall fragment left unmarked is
  a background-recall miss, not a duplicate), so no caption can make more duplicates than mapping left;
- background recall: of the nodes matched to the floor, walls or ceiling, the share marked
  background;
- edge precision: of the edges between matched nodes, the share whose relation the world
  records for that ordered pair ("near" also counts where the world has any relation).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass, field
from typing import Sequence

from backend.graph.scene_graph import SceneGraph
from backend.mapping.objects import MapObject
from backend.semantics.lexicon import names_category
from backend.simulated.truth import SimulationTruth
from backend.types import INVALID_CAPTION
from shared.sim.world import World


@dataclass
class GraphMetrics:
    nodes: int
    valid_nodes: int
    correct_nodes: int
    node_precision: float
    duplicates: int
    background_nodes: int
    background_recall: float
    """Share of the nodes matched to structural surfaces that were marked background (nan if none)."""
    edges: int
    scored_edges: int
    correct_edges: int
    edge_precision: float
    """nan when no edge joins two matched nodes."""
    strict: dict = field(default_factory=dict)
    """The same graph by the shared scorer (backend/eval/scoring.py, as `rag3dsg eval` scores real
    captures): strict and lenient precision with abstentions counted, one-to-one F1 over the
    objects the capture showed, and relation precision without structural edges (`strict_scores`)."""

    def summary(self) -> str:
        return (f"node precision {self.node_precision:.3f} ({self.correct_nodes}/{self.valid_nodes} valid of {self.nodes}), "
                f"duplicates {self.duplicates}, background recall {self.background_recall:.2f}, "
                f"edge precision {self.edge_precision:.3f} ({self.correct_edges}/{self.scored_edges} of {self.edges} edges)"
                + (f"; shared scorer: strict {self.strict['node_precision']:.3f}, F1 {self.strict['f1']:.3f}"
                   if self.strict else ""))


def _world_relations(world: World) -> dict[tuple[int, int], set[str]]:
    relations: dict[tuple[int, int], set[str]] = {}
    for r in world.relations:
        relations.setdefault((r.subject, r.object), set()).add(r.relation)
    return relations


STRICT_FIELDS = ("node_precision", "lenient_precision", "named_precision", "unnamed_nodes", "f1", "f1_precision",
                 "f1_recall", "duplicate_nodes", "object_relation_precision", "structural_edges")
"""The shared scorer's figures a simulated run reports beside its own (GraphMetrics.strict)."""


def strict_scores(graph: SceneGraph, objects: Sequence[MapObject], truth: SimulationTruth,
                  min_visible_pixels: int = 200) -> dict:
    """`graph` scored by the shared scorer against the synthetic world, the objects the capture
    showed (at least `min_visible_pixels` pixels with usable depth in one frame) in recall's scope."""
    from backend.eval.ground_truth import GroundTruth
    from backend.eval.scoring import ScoreConfig, score_graph

    gt = GroundTruth.from_world(truth.world, f"{truth.world.scene} seed {truth.world.seed}")
    seen = {i for i, n in truth.seen_pixels.items() if n >= min_visible_pixels}
    gt.objects = [dataclasses.replace(o, frames_visible=int(o.id in seen)) for o in gt.objects]
    score = score_graph(graph, {o.id: o.points for o in objects}, gt, ScoreConfig(min_frames_visible=1))
    return {name: getattr(score, name) for name in STRICT_FIELDS}


def evaluate_graph(graph: SceneGraph, objects: Sequence[MapObject], truth: SimulationTruth,
                   min_purity: float = 0.5) -> GraphMetrics:
    """`objects`: the fused objects the graph's nodes were built from (same ids); `truth`: the side
    channel that watched their mapping."""
    world = truth.world
    by_id = {o.id: o for o in objects}
    interest = {o.id: o for o in world.objects_of_interest()}
    structural = {o.id for o in world.objects if o.structural}
    match = {n.id: truth.majority_instance(by_id[n.id], min_purity) if n.id in by_id else None for n in graph.nodes}
    valid = correct = 0
    named: Counter = Counter()
    on_structure = marked = 0
    for node in graph.nodes:
        instance = match[node.id]
        if instance in structural:
            on_structure += 1
            marked += int(node.is_background)
        if node.is_background or node.caption == INVALID_CAPTION:
            continue
        valid += 1
        if instance in interest:
            named[instance] += 1
        if instance in interest and names_category(node.caption, interest[instance].category):
            correct += 1
    relations = _world_relations(world)
    scored = right = 0
    for edge in graph.edges:
        a, b = match.get(edge.source), match.get(edge.target)
        if a is None or b is None or a == b:
            continue
        scored += 1
        expected = relations.get((a, b), set())
        if edge.relation in expected or (edge.relation == "near" and (expected or relations.get((b, a)))):
            right += 1
    nan = float("nan")
    return GraphMetrics(
        nodes=len(graph.nodes),
        valid_nodes=valid,
        correct_nodes=correct,
        node_precision=correct / valid if valid else nan,
        duplicates=sum(n - 1 for n in named.values() if n > 1),
        background_nodes=sum(n.is_background for n in graph.nodes),
        background_recall=marked / on_structure if on_structure else nan,
        edges=len(graph.edges),
        scored_edges=scored,
        correct_edges=right,
        edge_precision=right / scored if scored else nan,
        strict=strict_scores(graph, objects, truth),
    )

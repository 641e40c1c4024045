"""The accuracy block of a build's metrics.json on a capture of the synthetic world."""

from __future__ import annotations

from dataclasses import asdict
from typing import Sequence

from backend.eval.graph_metrics import evaluate_graph
from backend.eval.mapping_metrics import evaluate_mapping
from backend.graph.scene_graph import SceneGraph
from backend.mapping.objects import MapObject
from backend.simulated.truth import SimulationTruth


def score_against_world(truth: SimulationTruth, objects: Sequence[MapObject], graph: SceneGraph) -> dict:
    """{"mapping": ..., "graph": ...} scored through the side channel that watched the mapping
    (empty when no frame had an instance image)."""
    if not truth.seen_pixels:
        return {}
    return {"mapping": asdict(evaluate_mapping(objects, truth)), "graph": asdict(evaluate_graph(graph, objects, truth))}

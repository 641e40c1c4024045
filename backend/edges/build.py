"""The edges stage: candidate pairs of described objects, then a relation for each from the judge."""

from __future__ import annotations

from typing import Callable, Optional, Sequence

from backend.edges.candidates import EdgeCandidateConfig, candidate_pairs
from backend.mapping.objects import MapObject
from backend.semantics.stage import ObjectSemantics
from backend.types import INVALID_CAPTION, Edge, ObjectSummary, RelationJudge

# RelationJudge answers about (a, b); an edge reads "source relation target".
_ANSWER_TO_EDGE = {
    "a on b": ("a", "on"), "b on a": ("b", "on"),
    "a in b": ("a", "in"), "b in a": ("b", "in"),
    "a part of b": ("a", "part of"), "b part of a": ("b", "part of"),
    "near": ("a", "near"),
}


def build_edges(objects: Sequence[MapObject], semantics: Sequence[ObjectSemantics], judge: RelationJudge,
                config: Optional[EdgeCandidateConfig] = None,
                progress: Optional[Callable[[int, int], None]] = None, delta_sample: Optional[float] = None) -> list[Edge]:
    """Relations between nearby objects; background and "invalid" objects take no part (a floor
    would otherwise be "under" everything). `delta_sample`: the mapping's (fusion.sample.delta_sample),
    which scales the candidate threshold (its default when None)."""
    by_id = {s.object_id: s for s in semantics}
    members = [o for o in objects if not by_id[o.id].is_background and by_id[o.id].final_caption != INVALID_CAPTION]
    summaries = [ObjectSummary(o.id, by_id[o.id].final_caption, o.center(), o.extent(), o.points) for o in members]
    pairs = candidate_pairs(summaries, config, delta_sample)
    edges = []
    for n, (i, j) in enumerate(pairs):
        a, b = summaries[i], summaries[j]
        answer = judge.relate(a, b)
        if answer.relation in _ANSWER_TO_EDGE:
            first, relation = _ANSWER_TO_EDGE[answer.relation]
            source, target = (a, b) if first == "a" else (b, a)
            edges.append(Edge(source.id, target.id, relation, answer.reason))
        if progress:
            progress(n + 1, len(pairs))
    return judge.settle(edges, summaries)

"""Scoring a graph's edges against ground-truth relations (the rules: backend/eval/scoring.py's docs).

Each scored edge gets an `EdgeScore`, so a reviewer can see which claims were wrong and what the
ground truth records between the two objects instead; `rag3dsg eval` prints the wrong "on",
"in" and "part of" edges.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Optional, Sequence

from backend.eval.ground_truth import GroundTruthObject, GroundTruthRelation


@dataclass
class EdgeScore:
    """One edge whose two ends match different ground-truth objects."""

    source: int
    relation: str
    target: int
    source_gt: int
    target_gt: int
    recorded: list[str]
    """What the ground truth records from source_gt to target_gt (and, after '<-', the other way)."""
    correct: bool
    structural: bool
    """An end is a wall, floor or ceiling."""
    text: str = ""


@dataclass
class RelationTally:
    """The edge figures GraphScore reports (see its fields)."""

    scored: int = 0
    correct: int = 0
    structural: int = 0
    correct_between_objects: int = 0
    contact: int = 0
    correct_contact: int = 0
    edges: list[EdgeScore] = field(default_factory=list)
    scored_relations: int = 0
    missed: list[dict] = field(default_factory=list)


def score_relations(edges: Sequence, match: Mapping[int, Optional[int]], captions: Mapping[int, str],
                    objects: Mapping[int, GroundTruthObject], relations: Sequence[GroundTruthRelation],
                    mapped_ids: set) -> RelationTally:
    """`edges` (source, relation, target over node ids) against `relations`, through `match` (node
    id -> matched ground-truth id or None)."""
    recorded: dict[tuple[int, int], set[str]] = {}
    for r in relations:
        recorded.setdefault((r.subject, r.object), set()).add(r.relation)
    tally = RelationTally()
    found: set[tuple[int, str, int]] = set()
    for edge in edges:
        a, b = match.get(edge.source), match.get(edge.target)
        if a is None or b is None or a == b:
            continue
        tally.scored += 1
        found.add((a, edge.relation, b))
        forward, backward = recorded.get((a, b), set()), recorded.get((b, a), set())
        right = edge.relation in forward or (edge.relation == "near" and bool(forward or backward))
        structural = objects[a].structural or objects[b].structural
        tally.correct += right
        if edge.relation != "near":
            tally.contact += 1
            tally.correct_contact += right
        if structural:
            tally.structural += 1
        else:
            tally.correct_between_objects += right
        says = sorted(forward) + [f"<- {r}" for r in sorted(backward)]
        text = (f"{captions.get(edge.source, '?')} ({edge.source}, {objects[a].category} {a}) {edge.relation} "
                f"{captions.get(edge.target, '?')} ({edge.target}, {objects[b].category} {b}): ground truth records "
                + (", ".join(says) if says else "nothing between them"))
        tally.edges.append(EdgeScore(edge.source, edge.relation, edge.target, a, b, says, right, structural, text))
    scored = [r for r in relations if r.subject in mapped_ids and r.object in mapped_ids]
    tally.scored_relations = len(scored)
    tally.missed = [
        {"subject": r.subject, "relation": r.relation, "object": r.object,
         "text": f"{objects[r.subject].category} ({r.subject}) {r.relation} {objects[r.object].category} ({r.object})"}
        for r in scored if (r.subject, r.relation, r.object) not in found
    ]
    return tally

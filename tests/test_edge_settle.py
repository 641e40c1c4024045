"""Rules 6 and 7 of the geometric judge (backend/edges/settle.py): what three objects tell.

Hand-built scenes with known answers, run through the edges stage (build_edges) with the real
judge: a mug beside a stack of papers whose cloud runs out under the mug at the table's level
(the 7-Scenes kitchen's error), a mug on a book that really is a layer, and the boundary (rule
6); two drawer fronts of one cabinet, one above the other (rule 7). Then the twelve synthetic
worlds' ground-truth geometry, with and without the rules.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from backend.edges import GeometricRelationJudge, GeometricRuleConfig
from backend.edges.build import build_edges
from backend.edges.settle import settle_layers
from backend.mapping.objects import MapObject
from backend.semantics.stage import ObjectSemantics
from backend.types import Edge
from tests.test_edges import _BACKWARD, _FORWARD, box_surface, part_surface, summary, table_top_and_legs

TABLE_TOP = 0.75


def scene(*clouds: tuple[str, np.ndarray]) -> tuple[list[MapObject], list[ObjectSemantics]]:
    objects = [MapObject(i, pts, np.zeros_like(pts, np.float32), np.array([1.0, 0, 0], np.float32), labels=Counter())
               for i, (_, pts) in enumerate(clouds)]
    semantics = [ObjectSemantics(i, [], [], final_caption=caption) for i, (caption, _) in enumerate(clouds)]
    return objects, semantics


def relations(objects, semantics, **rules) -> dict[tuple[int, int], str]:
    judge = GeometricRelationJudge(GeometricRuleConfig(**rules))
    return {(e.source, e.target): e.relation for e in build_edges(objects, semantics, judge)}


def mug(x: float, y: float, bottom: float) -> np.ndarray:
    return box_surface([x, y, bottom], [x + 0.08, y + 0.08, bottom + 0.1], spacing=0.008)


def papers_beside_the_mug() -> np.ndarray:
    """A 1.5 cm stack at x 0.40-0.70, with a fringe of its cloud at the table's level running 4 cm
    out under the mug's edge (depth of the table, given to the papers' mask)."""
    stack = box_surface([0.40, 0.20, TABLE_TOP], [0.70, 0.45, TABLE_TOP + 0.015])
    fringe = box_surface([0.30, 0.25, TABLE_TOP], [0.40, 0.40, TABLE_TOP + 0.002])
    return np.vstack([stack, fringe])


def test_a_mug_beside_a_stack_whose_cloud_runs_under_it_is_on_the_table_and_near_the_stack():
    objects, semantics = scene(("table", table_top_and_legs()), ("papers", papers_beside_the_mug()),
                               ("mug", mug(0.27, 0.28, TABLE_TOP)))
    got = relations(objects, semantics)
    assert got[(1, 0)] == "on"  # the papers lie on the table
    assert got[(2, 0)] == "on" and got[(2, 1)] == "near"
    edges = build_edges(objects, semantics, GeometricRelationJudge())
    reason = next(e.reason for e in edges if (e.source, e.target) == (2, 1))
    assert reason.startswith("layer: 2 rests on 1 and on 0") and "beside 1" in reason
    # The control: without rule 6 the pairwise answer stands, and the mug is "on" the papers.
    assert relations(objects, semantics, settle_layers=False)[(2, 1)] == "on"


def test_a_mug_on_a_book_on_the_table_is_on_the_book_and_near_the_table():
    book = box_surface([0.20, 0.20, TABLE_TOP], [0.50, 0.42, TABLE_TOP + 0.025])
    objects, semantics = scene(("table", table_top_and_legs()), ("book", book),
                               ("mug", mug(0.30, 0.26, TABLE_TOP + 0.025)))
    pairwise = relations(objects, semantics, settle_layers=False)
    assert pairwise[(2, 1)] == "on" and pairwise[(2, 0)] == "on"  # within the 3 cm gap of both tops
    got = relations(objects, semantics)
    assert got[(2, 1)] == "on" and got[(2, 0)] == "near" and got[(1, 0)] == "on"


@pytest.mark.parametrize("thickness, carrier", [(0.006, "table"), (0.014, "mat")])
def test_a_layer_counts_from_min_layer_m(thickness, carrier):
    mat = box_surface([0.20, 0.20, TABLE_TOP], [0.50, 0.42, TABLE_TOP + thickness])
    objects, semantics = scene(("table", table_top_and_legs()), ("mat", mat),
                               ("mug", mug(0.30, 0.26, TABLE_TOP + thickness)))
    got = relations(objects, semantics)  # min_layer_m 0.01
    on = [semantics[target].final_caption for (source, target), r in got.items() if source == 2 and r == "on"]
    assert on == [carrier], got


def test_settle_leaves_containment_and_a_missing_height_alone():
    edges = [Edge(2, 1, "in", "containment"), Edge(2, 0, "on", "support"), Edge(1, 0, "on", "support")]
    tops = {(2, 1): TABLE_TOP + 0.002, (2, 0): TABLE_TOP}
    support_top = lambda a, b: tops.get((a.id, b.id))  # noqa: E731 (heights given, not measured)
    objects = [_Id(i) for i in range(3)]
    # b's top 2 mm above c's: the "in" is no "on" to drop, and a's edge to c stands.
    assert settle_layers(edges, objects, support_top, 0.01) == edges
    tops[(2, 0)] = None  # no height under a for c: nothing to compare
    assert settle_layers([Edge(2, 1, "on", ""), *edges[1:]], objects, support_top, 0.01)[0].relation == "on"


class _Id:
    """Stands for an ObjectSummary where only the id is read (the heights are given above)."""

    def __init__(self, id: int) -> None:
        self.id = id


WORLDS = [(scene, seed) for scene in ("kitchen", "office", "living_room") for seed in (3, 7, 11, 19)]


def test_two_drawer_fronts_of_one_cabinet_are_near_each_other_not_one_on_the_other():
    cabinet = box_surface([0.0, 0.0, 0.0], [0.46, 0.6, 0.7])
    lower = box_surface([0.01, -0.02, 0.02], [0.45, 0.0, 0.34], spacing=0.008)
    upper = box_surface([0.01, -0.02, 0.35], [0.45, 0.0, 0.68], spacing=0.008)
    objects, semantics = scene(("filing cabinet", cabinet), ("drawer", lower), ("drawer", upper))
    got = relations(objects, semantics)
    assert got[(1, 0)] == "part of" and got[(2, 0)] == "part of"
    assert got[(2, 1)] == "near"
    edges = build_edges(objects, semantics, GeometricRelationJudge())
    reason = next(e.reason for e in edges if (e.source, e.target) == (2, 1))
    assert reason.startswith("parts: 2 and 1 are both part of 0, which holds them; pairwise 2 was on 1 (support:")
    # The control: without rule 7 the upper front rests on the lower one.
    assert relations(objects, semantics, settle_parts=False)[(2, 1)] == "on"
    # A box standing on the cabinet's top is part of nothing, and stays on it.
    box = box_surface([0.1, 0.1, 0.7], [0.3, 0.3, 0.9])
    objects, semantics = scene(("filing cabinet", cabinet), ("drawer", upper), ("box", box))
    assert relations(objects, semantics)[(2, 0)] == "on"


WORLDS = [(scene, seed) for scene in ("kitchen", "office", "living_room") for seed in (3, 7, 11, 19)]


def test_on_twelve_synthetic_worlds_the_rules_only_take_back_wrong_claims():
    """Each world's objects sampled on their true surfaces (as tests/test_edges.py's kitchen test):
    the pairwise answers, then `settle`. Measured: 38 claims taken back in 10 of the 12 worlds,
    every one wrong by the ground truth and none found before and lost after. Rule 6 takes back 8,
    all the same case, an orange in a bowl "on" the table or counter under the bowl (the
    generator's only nested support; the rule's other branch, a thin thing beside a whose cloud
    runs under it, the real kitchen's, does not occur here); rule 7 takes back 30, all a drawer
    front "on" the one below it in the offices' desks and filing cabinets. Only kitchen 7 (rule 6)
    and the demo's office 7 (rule 7, on its fused map) were looked at when the rules were made."""
    from shared.sim.scenes import generate_world

    from backend.edges import candidate_pairs

    judge = GeometricRelationJudge()
    taken_back = []
    for scene_name, seed in WORLDS:
        world = generate_world(scene_name, seed)
        category = {obj.id: obj.category for obj in world.objects_of_interest()}
        objects = []
        for obj in world.objects_of_interest():
            spacing = float(np.clip(0.02 * np.sqrt(np.linalg.norm(obj.extent)), 0.006, 0.02))
            objects.append(summary(obj.id, np.vstack([part_surface(p, spacing) for p in obj.parts]), obj.category))
        truth = {(r.subject, r.object): r.relation for r in world.relations}
        edges = []
        for i, j in candidate_pairs(objects):
            a, b = objects[i], objects[j]
            answer = judge.relate(a, b)
            if answer.relation in _FORWARD:
                edges.append(Edge(a.id, b.id, _FORWARD[answer.relation], answer.reason))
            elif answer.relation in _BACKWARD:
                edges.append(Edge(b.id, a.id, _BACKWARD[answer.relation], answer.reason))
        for before, after in zip(edges, judge.settle(edges, objects)):
            assert (before.source, before.target) == (after.source, after.target)
            if before.relation != after.relation:
                assert after.relation == "near", after
                right = truth.get((before.source, before.target)) == before.relation
                taken_back.append((after.reason.split(":")[0], category[before.source], right))
    assert not [t for t in taken_back if t[-1]], "a right claim was taken back"
    by_rule = {rule: sorted({c for r, c, _ in taken_back if r == rule}) for rule in ("layer", "parts")}
    assert by_rule == {"layer": ["orange"], "parts": ["drawer"]}, taken_back  # each rule has its case to do here
    assert len(taken_back) >= 30

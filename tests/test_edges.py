"""Edges: candidate pairs under the dynamic threshold, and the geometric relation rules.

Hand-built clouds are box surfaces sampled on a regular grid (no randomness), so each answer
follows from the geometry: a box on a table top, a box in an open box, a handle on a fridge.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from backend.edges import (
    EdgeCandidateConfig,
    GeometricRelationJudge,
    GeometricRuleConfig,
    candidate_pairs,
    find_candidates,
)
from backend.types import RELATIONS, Edge, ObjectSummary
from shared.sim.world import Box, Cylinder, Sphere


def box_surface(lo, hi, spacing=0.01, skip=()) -> np.ndarray:
    """Grid points on the faces of the box [lo, hi]; `skip` names faces to leave open, e.g. ("+z",)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    axes = [np.linspace(lo[k], hi[k], max(2, int(np.ceil((hi[k] - lo[k]) / spacing)) + 1)) for k in range(3)]
    faces = []
    for k in range(3):
        u, v = [axes[m] for m in range(3) if m != k]
        uu, vv = np.meshgrid(u, v, indexing="ij")
        for sign, value in (("-", lo[k]), ("+", hi[k])):
            if f"{sign}{'xyz'[k]}" in skip:
                continue
            face = np.empty((uu.size, 3))
            face[:, k] = value
            face[:, [m for m in range(3) if m != k]] = np.column_stack([uu.ravel(), vv.ravel()])
            faces.append(face)
    return np.unique(np.vstack(faces), axis=0)


def summary(obj_id: int, points: np.ndarray, caption: str = "") -> ObjectSummary:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return ObjectSummary(id=obj_id, caption=caption, center=(lo + hi) / 2, extent=hi - lo, points=points)


JUDGE = GeometricRelationJudge()


def table_top_and_legs() -> np.ndarray:
    top = box_surface([0.0, 0.0, 0.72], [1.2, 0.7, 0.75])
    legs = [box_surface([x, y, 0.0], [x + 0.05, y + 0.05, 0.72]) for x in (0.0, 1.15) for y in (0.0, 0.65)]
    return np.vstack([top, *legs])


def test_box_on_table_top_is_a_on_b_and_swapped_b_on_a():
    table = summary(1, table_top_and_legs(), "table")
    box = summary(2, box_surface([0.4, 0.2, 0.75], [0.6, 0.4, 0.95]), "box")
    answer = JUDGE.relate(box, table)
    assert answer.relation == "a on b", answer.reason
    assert answer.reason.startswith("support") and "z=0.750" in answer.reason
    assert JUDGE.relate(table, box).relation == "b on a"


def test_box_hovering_above_table_is_not_on_it():
    table = summary(1, table_top_and_legs())
    floating = summary(2, box_surface([0.4, 0.2, 0.85], [0.6, 0.4, 1.05]))  # 10 cm above the top
    assert JUDGE.relate(floating, table).relation == "near"


def test_small_box_in_open_box_is_a_in_b():
    crate = summary(1, box_surface([0.0, 0.0, 0.0], [0.5, 0.5, 0.4], skip=("+z",)), "open box")
    small = summary(2, box_surface([0.15, 0.15, 0.0], [0.3, 0.3, 0.15]), "small box")
    answer = JUDGE.relate(small, crate)
    assert answer.relation == "a in b", answer.reason
    assert "containment" in answer.reason and "100%" in answer.reason
    assert JUDGE.relate(crate, small).relation == "b in a"


def test_box_standing_on_floor_under_a_table_is_not_in_it():
    # Inside the table's box, but carried by the (unmapped) floor, not by the table: a chair pushed under a desk.
    table = summary(1, table_top_and_legs())
    under = summary(2, box_surface([0.4, 0.2, 0.0], [0.8, 0.5, 0.6]))
    assert JUDGE.relate(under, table).relation == "near"


def test_handle_flush_on_fridge_side_is_a_part_of_b():
    fridge = summary(1, box_surface([0.0, 0.0, 0.0], [0.7, 0.65, 1.8]), "fridge")
    handle = summary(2, box_surface([0.6, 0.65, 0.8], [0.62, 0.69, 1.3], spacing=0.005), "handle")
    answer = JUDGE.relate(handle, fridge)
    assert answer.relation == "a part of b", answer.reason
    assert "max-y side face" in answer.reason
    assert JUDGE.relate(fridge, handle).relation == "b part of a"


def test_drawer_front_set_into_a_desk_is_part_of_it():
    desk = summary(1, np.vstack([box_surface([0.0, 0.0, 0.72], [1.4, 0.7, 0.75]), box_surface([0.0, 0.05, 0.0], [0.45, 0.665, 0.72])]))
    drawer = summary(2, box_surface([0.02, 0.665, 0.3], [0.43, 0.683, 0.6], spacing=0.006))
    assert JUDGE.relate(drawer, desk).relation == "a part of b"


def test_a_drawer_front_thickened_by_depth_noise_is_still_part_of_its_cabinet():
    """The office's filing-cabinet drawers as fused: a 3 cm front on the cabinet's min-y face,
    seen from a few metres, its points spread +-8 cm across the face (Gaussian depth noise, a few
    outliers 20 cm out). Its box is a 30 cm slab, thicker than the rule allows; the middle half of
    its points is not. Without the noise handling it was judged "in" the cabinet."""
    rng = np.random.default_rng(5)
    cabinet = summary(1, box_surface([0.0, 0.0, 0.0], [0.46, 0.6, 0.65]))
    front = box_surface([0.01, -0.03, 0.05], [0.45, 0.0, 0.34], spacing=0.008)
    front[:, 1] += rng.normal(0.0, 0.05, len(front))
    front[: len(front) // 50, 1] -= 0.2
    drawer = summary(2, front)
    extent = drawer.points.max(axis=0) - drawer.points.min(axis=0)
    assert extent[1] > 0.15 * 0.6  # the box alone would fail the thickness test
    answer = JUDGE.relate(drawer, cabinet)
    assert answer.relation == "a part of b", answer.reason
    assert "min-y side face" in answer.reason
    # Thick for real (a 25 cm box standing against the cabinet) it is no part.
    crate = summary(3, box_surface([0.05, -0.25, 0.0], [0.4, 0.0, 0.3]))
    assert JUDGE.relate(crate, cabinet).relation != "a part of b"


def test_a_chair_pushed_flush_against_a_table_is_no_part_of_it_but_a_drawer_there_is():
    """The 7-Scenes kitchen's chairs as fused: a slab 10 cm thick of seat and back, flush with the
    table's long side below its top and touching it. Geometry alone calls that a part, as it
    would a drawer front; the chair's caption names a whole thing, so the rule does not fire."""
    table = summary(1, table_top_and_legs(), "dining table")
    seat_points = box_surface([0.3, 0.7, 0.38], [0.8, 0.8, 0.72], spacing=0.01)  # up to the top's underside
    chair, unnamed, drawer = summary(2, seat_points, "chair"), summary(2, seat_points, "object"), summary(2, seat_points, "drawer")
    geometry_only = GeometricRelationJudge(GeometricRuleConfig(named_wholes_are_not_parts=False))
    assert geometry_only.relate(chair, table).relation == "a part of b"  # what the chairs came out as
    assert JUDGE.relate(chair, table).relation == "near"
    assert JUDGE.relate(table, chair).relation == "near"  # either way round
    assert JUDGE.relate(unnamed, table).relation == "a part of b"  # an abstention leaves it to the geometry
    assert JUDGE.relate(drawer, table).relation == "a part of b"


def test_a_chair_back_rising_behind_a_tables_edge_is_near_it_not_on_it():
    """The 7-Scenes chairs pushed under the table, as fused: only the top 20 cm of each back shows,
    straddling the table top at its far edge. A few of the table's points under the back sit at
    the back's bottom (the top's edge face), so the support test alone finds it resting there;
    but the table's top runs through the back's height, so it is near the table, not on it."""
    top = box_surface([0.0, 0.0, 0.72], [1.2, 0.8, 0.75], skip=("-z",))  # seen from above: top and edges
    table = summary(1, top, "dining table")
    back = summary(2, box_surface([0.4, 0.78, 0.70], [0.8, 0.83, 0.9]), "chair")
    no_crossing_test = GeometricRelationJudge(GeometricRuleConfig(max_crossing_fraction=1.0))
    assert no_crossing_test.relate(back, table).relation == "a on b"  # what the chairs came out as
    answer = JUDGE.relate(back, table)
    assert answer.relation == "near", answer.reason
    # Controls: a box standing on the same table top is on it, and says how little of the table
    # lay within its height.
    box = summary(3, box_surface([0.4, 0.3, 0.75], [0.6, 0.5, 0.95]), "box")
    answer = JUDGE.relate(box, table)
    assert answer.relation == "a on b" and "0% of 1's points under it within its height" in answer.reason, answer.reason


def test_thin_item_lying_on_a_counter_by_its_front_edge_is_on_not_part_of():
    counter = summary(1, box_surface([0.0, 0.0, 0.0], [1.0, 0.6, 0.9]))
    remote = summary(2, box_surface([0.3, 0.54, 0.9], [0.5, 0.59, 0.92], spacing=0.005))
    assert JUDGE.relate(remote, counter).relation == "a on b"


def test_boxes_five_cm_apart_are_near_and_candidates():
    left = summary(1, box_surface([0.0, 0.0, 0.0], [0.3, 0.3, 0.3]))
    right = summary(2, box_surface([0.35, 0.0, 0.0], [0.65, 0.3, 0.3]))
    answer = JUDGE.relate(left, right)
    assert answer.relation == "near", answer.reason
    assert "0.050 m apart" in answer.reason
    (pair,) = find_candidates([left, right])
    assert (pair.i, pair.j) == (0, 1) and pair.distance_m == pytest.approx(0.05)
    assert pair.threshold_m == pytest.approx(20 * 0.01 * np.sqrt(np.sqrt(3 * 0.3**2)) + 0.05)


def test_the_mapping_delta_sample_scales_candidates_and_near_alike():
    # 0.3 m boxes 0.25 m apart: beyond the reach at delta_sample 0.01 m (0.194 m), within it at 0.02 m (0.338 m).
    left = summary(1, box_surface([0.0, 0.0, 0.0], [0.3, 0.3, 0.3]))
    right = summary(2, box_surface([0.55, 0.0, 0.0], [0.85, 0.3, 0.3]))
    assert candidate_pairs([left, right]) == [] and JUDGE.relate(left, right).relation == "none"
    assert candidate_pairs([left, right], delta_sample=0.02) == [(0, 1)]
    assert GeometricRelationJudge(delta_sample=0.02).relate(left, right).relation == "near"
    with pytest.raises(ValueError, match="delta_sample"):
        GeometricRelationJudge(delta_sample=0.0)


def test_boxes_three_metres_apart_are_not_candidates_and_unrelated():
    left = summary(1, box_surface([0.0, 0.0, 0.0], [0.3, 0.3, 0.3]))
    right = summary(2, box_surface([3.3, 0.0, 0.0], [3.6, 0.3, 0.3]))
    assert candidate_pairs([left, right]) == []
    assert JUDGE.relate(left, right).relation == "none"


def test_threshold_is_the_dynamic_nn_radius_times_the_multiple_plus_the_floor():
    cfg = EdgeCandidateConfig(gap_multiple=20.0, floor_m=0.05)
    a, b = np.array([0.3, 0.4, 0.0]), np.array([2.0, 0.0, 0.0])  # diagonals 0.5 m and 2 m
    expected = 20.0 * 0.01 * (np.sqrt(0.5) + np.sqrt(2.0)) / 2 + 0.05
    assert cfg.threshold(a, b) == pytest.approx(expected)  # the mapping's default delta_sample, 0.01 m
    assert cfg.threshold(a, b, delta_sample=0.01) == pytest.approx(expected)
    assert cfg.threshold(a, b, delta_sample=0.02) == pytest.approx(2 * expected - 0.05)
    # Single points at just under / just over the threshold (boxes of one point, diagonal 0).
    reach = cfg.threshold(np.zeros(3), np.zeros(3))
    assert reach == pytest.approx(0.05)
    near = [summary(1, np.zeros((1, 3))), summary(2, np.array([[reach * 0.999, 0.0, 0.0]]))]
    far = [summary(1, np.zeros((1, 3))), summary(2, np.array([[reach * 1.001, 0.0, 0.0]]))]
    assert candidate_pairs(near, cfg) == [(0, 1)] and candidate_pairs(far, cfg) == []


def _random_objects(rng: np.random.Generator, n: int, with_points: bool = True) -> list[ObjectSummary]:
    objects = []
    for k in range(n):
        center = rng.uniform([0, 0, 0], [4, 4, 1.5])
        size = rng.uniform(0.05, 0.8, size=3)
        pts = center + (rng.random((int(rng.integers(5, 60)), 3)) - 0.5) * size
        objects.append(summary(k, pts) if with_points else ObjectSummary(k, "", (pts.min(0) + pts.max(0)) / 2, pts.max(0) - pts.min(0)))
    return objects


def _brute_force(objects: list[ObjectSummary], cfg: EdgeCandidateConfig) -> list[tuple[int, int]]:
    """Every pair, every point pair: the definition, with the per-object cap spelled out."""
    close = {}
    for i, j in itertools.combinations(range(len(objects)), 2):
        d = float(cdist(objects[i].points, objects[j].points).min())
        if d <= cfg.threshold(objects[i].extent, objects[j].extent):
            close[(i, j)] = d
    if cfg.max_pairs_per_object == 0:
        return sorted(close)
    kept = set()
    for k in range(len(objects)):
        mine = sorted((d, pair) for pair, d in close.items() if k in pair)
        kept.update(pair for _, pair in mine[: cfg.max_pairs_per_object])
    return sorted(kept)


@pytest.mark.parametrize("cap", [0, 2])
def test_candidates_on_random_objects_equal_brute_force(cap):
    rng = np.random.default_rng(11)
    objects = _random_objects(rng, 80)
    cfg = EdgeCandidateConfig(max_pairs_per_object=cap)
    found = candidate_pairs(objects, cfg)
    assert found == _brute_force(objects, cfg)
    assert len(found) > 20  # the scene is dense enough for the comparison to mean something
    if cap:
        assert len(found) < len(_brute_force(objects, EdgeCandidateConfig(max_pairs_per_object=0)))


def test_candidates_without_points_use_box_distance():
    objects = _random_objects(np.random.default_rng(3), 30, with_points=False)
    cfg = EdgeCandidateConfig(max_pairs_per_object=0)
    expected = []
    for i, j in itertools.combinations(range(len(objects)), 2):
        lo_i, hi_i = objects[i].center - objects[i].extent / 2, objects[i].center + objects[i].extent / 2
        lo_j, hi_j = objects[j].center - objects[j].extent / 2, objects[j].center + objects[j].extent / 2
        gap = np.linalg.norm(np.maximum(0, np.maximum(lo_j - hi_i, lo_i - hi_j)))
        if gap <= cfg.threshold(objects[i].extent, objects[j].extent):
            expected.append((i, j))
    assert candidate_pairs(objects, cfg) == expected and expected


def test_bad_inputs_raise_naming_the_problem():
    with pytest.raises(ValueError, match="gap_multiple"):
        EdgeCandidateConfig(gap_multiple=-1)
    with pytest.raises(ValueError, match="max_pairs_per_object"):
        EdgeCandidateConfig(max_pairs_per_object=-2)
    with pytest.raises(ValueError, match="inside_fraction"):
        GeometricRuleConfig(inside_fraction=1.5)
    pts = box_surface([0, 0, 0], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="object 7: .*needs its points"):
        JUDGE.relate(ObjectSummary(7, "", np.zeros(3), np.ones(3)), summary(1, pts))
    with pytest.raises(ValueError, match="object 3: center and extent"):
        candidate_pairs([ObjectSummary(3, "", np.zeros(2), np.ones(3)), summary(1, pts)])


# The synthetic kitchen --------------------------------------------------------------------------


def part_surface(part, spacing: float) -> np.ndarray:
    """Points on the surface of one world part (map frame), on a regular grid."""
    if isinstance(part, Box):
        half = np.asarray(part.extent) / 2
        local = box_surface(-half, half, spacing)
        c, s = np.cos(part.yaw), np.sin(part.yaw)
        return local @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + np.asarray(part.center)
    if isinstance(part, Cylinder):
        angles = np.linspace(0, 2 * np.pi, max(8, int(2 * np.pi * part.radius / spacing)), endpoint=False)
        heights = np.linspace(-part.height / 2, part.height / 2, max(2, int(part.height / spacing) + 1))
        aa, hh = np.meshgrid(angles, heights)
        side = np.column_stack([part.radius * np.cos(aa.ravel()), part.radius * np.sin(aa.ravel()), hh.ravel()])
        g = np.arange(-part.radius, part.radius + spacing, spacing)
        gx, gy = np.meshgrid(g, g)
        disc = np.column_stack([gx.ravel(), gy.ravel()])[np.hypot(gx.ravel(), gy.ravel()) <= part.radius]
        caps = [np.column_stack([disc, np.full(len(disc), z)]) for z in (-part.height / 2, part.height / 2)]
        return np.vstack([side, *caps]) + np.asarray(part.center)
    if isinstance(part, Sphere):
        n = max(20, int(4 * np.pi * part.radius**2 / spacing**2))
        k = np.arange(n) + 0.5
        phi, theta = np.arccos(1 - 2 * k / n), np.pi * (1 + 5**0.5) * k
        unit = np.column_stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)])
        return part.radius * unit + np.asarray(part.center)
    raise TypeError(type(part))


def kitchen_summaries():
    from shared.sim.scenes import generate_world

    world = generate_world("kitchen", 7)
    objects = []
    for obj in world.objects_of_interest():
        # Twice the mapping's dynamic voxel for this size (a cheaper test), between 6 mm and 2 cm.
        spacing = float(np.clip(0.02 * np.sqrt(np.linalg.norm(obj.extent)), 0.006, 0.02))
        objects.append(summary(obj.id, np.vstack([part_surface(p, spacing) for p in obj.parts]), obj.category))
    return world, objects


_FORWARD = {"a on b": "on", "a in b": "in", "a part of b": "part of"}
_BACKWARD = {"b on a": "on", "b in a": "in", "b part of a": "part of"}


def test_kitchen_relations_recovered_from_geometry():
    """Measured on kitchen seed 7 with the default configs (surfaces sampled on a grid at twice
    the mapping's voxel, hidden faces included, no depth noise): all 28 ground-truth on / in /
    part-of relations (19 on, 1 in, 8 part of) found with the right type and direction, and all 28
    such edges predicted are right. The pairwise answers alone predict 29: an orange in a bowl,
    1.2 cm above the counter under the bowl, also rests on the counter within the support gap;
    the judge's `settle` (rule 6, backend/edges/settle.py) finds the bowl's bottom between them
    and makes that edge "near", as the ground truth has it. "near": 48 of the 104 ground-truth
    pairs (its generator calls boxes up to 0.5 m apart near, our reach is 0.13-0.29 m, see
    backend/edges/candidates.py), and all 48 predicted "near" edges are ground-truth near pairs.
    The bounds sit a little below these values."""
    world, objects = kitchen_summaries()
    truth = {}
    for rel in world.relations:
        truth[(rel.subject, rel.object)] = rel.relation
    edges = []
    for i, j in candidate_pairs(objects):
        a, b = objects[i], objects[j]
        answer = JUDGE.relate(a, b)
        assert answer.relation in RELATIONS and answer.reason
        if answer.relation in _FORWARD:
            edges.append(Edge(a.id, b.id, _FORWARD[answer.relation], answer.reason))
        elif answer.relation in _BACKWARD:
            edges.append(Edge(b.id, a.id, _BACKWARD[answer.relation], answer.reason))
        elif answer.relation == "near":
            edges.append(Edge(a.id, b.id, "near", answer.reason))
    predicted = {(e.source, e.target): e.relation for e in JUDGE.settle(edges, objects)}

    def found(key, rel):
        if rel == "near":
            return predicted.get(key) == "near" or predicted.get(key[::-1]) == "near"
        return predicted.get(key) == rel

    structured = {k: r for k, r in truth.items() if r != "near"}
    near = {k: r for k, r in truth.items() if r == "near"}
    structured_recall = np.mean([found(k, r) for k, r in structured.items()])
    near_recall = np.mean([found(k, r) for k, r in near.items()])
    claimed = {k: r for k, r in predicted.items() if r != "near"}
    structured_precision = np.mean([truth.get(k) == r for k, r in claimed.items()])
    undirected_truth = {frozenset(k) for k in truth}
    near_precision = np.mean([frozenset(k) in undirected_truth and truth.get(k, truth.get(k[::-1])) == "near"
                              for k, r in predicted.items() if r == "near"])
    print(f"kitchen 7: {len(structured)} on/in/part-of, {len(near)} near in truth; {len(claimed)} on/in/part-of "
          f"predicted, recall {structured_recall:.3f} precision {structured_precision:.3f}; "
          f"{sum(r == 'near' for r in predicted.values())} near predicted, recall {near_recall:.3f} precision {near_precision:.3f}")
    assert len(structured) >= 20 and len(near) >= 50  # the world holds enough of both kinds to measure
    assert structured_recall >= 0.95
    assert structured_precision > 0.97  # 28 of 28; without rule 6, 28 of 29 (0.966)
    assert near_recall >= 0.4
    assert near_precision >= 0.95


def test_cup_on_a_table_whose_box_clutter_raised_is_on_not_in():
    """A real table's cloud holds clutter (a stack of books at one end) that lifts its box above the
    cup standing in the middle; nothing of the table rises around the cup, so it is on the table."""
    clutter = box_surface([1.0, 0.5, 0.75], [1.2, 0.7, 0.95])
    table = summary(1, np.vstack([table_top_and_legs(), clutter]), "table")
    cup = summary(2, box_surface([0.5, 0.3, 0.75], [0.58, 0.38, 0.85]), "cup")
    answer = JUDGE.relate(cup, table)
    assert answer.relation == "a on b", answer.reason
    # The table's cloud also holds depth of the cup itself, beside it on one side (7-Scenes colour and
    # depth are misregistered by about 20 px): still on the table.
    ghost = box_surface([0.6, 0.3, 0.75], [0.66, 0.38, 0.85])
    ghost_table = summary(1, np.vstack([table_top_and_legs(), clutter, ghost]), "table")
    answer = JUDGE.relate(cup, ghost_table)
    assert answer.relation == "a on b", answer.reason
    # The same cup with a rim of the table's points around it (a tray built into the table) is in it.
    rim = box_surface([0.45, 0.25, 0.75], [0.63, 0.43, 0.84], skip=("+z", "-z"))
    tray_table = summary(1, np.vstack([table_top_and_legs(), clutter, rim]), "table")
    assert JUDGE.relate(cup, tray_table).relation == "a in b"

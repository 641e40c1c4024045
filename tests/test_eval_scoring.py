"""backend/eval/ground_truth.py and scoring.py, and `rag3dsg eval`: hand-built runs with analytic answers."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pytest

from backend.cli import main as rag3dsg
from backend.eval.ground_truth import GroundTruth, GroundTruthObject, GroundTruthRelation
from backend.eval.scoring import ScoreConfig, names_strictly, score_run
from backend.export.objects import save_objects
from backend.graph.scene_graph import Edge, Node, SceneGraph
from backend.mapping.objects import MapObject
from shared.sim.world import Appearance, Box, Relation, Room, World, WorldObject

FIXTURE = Path(__file__).parent / "data" / "gt_fixture.yaml"
TABLE = ((0.0, 0.0, 0.375), (1.2, 0.8, 0.75))
CUP = ((0.2, 0.1, 0.8), (0.08, 0.08, 0.1))
FLOOR = ((0.0, 0.0, -0.05), (6.0, 6.0, 0.1))
CHAIR = ((1.2, 0.0, 0.45), (0.5, 0.5, 0.9))
FAR = ((5.0, 5.0, 2.0), (0.2, 0.2, 0.2))  # inside no box


def grid(box: tuple, n: int = 4, shrink: float = 0.8) -> np.ndarray:
    """n^3 points on a grid filling `shrink` of an axis-aligned box (centre, extent)."""
    center, extent = np.asarray(box[0]), np.asarray(box[1]) * shrink
    axes = [np.linspace(c - e / 2, c + e / 2, n) for c, e in zip(center, extent)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def write_run(run: Path, nodes: Sequence[tuple], edges: Sequence[tuple] = ()) -> Path:
    """nodes: (id, caption, points[, is_background[, extent]]); edges: (source, relation, target)."""
    run.mkdir(parents=True, exist_ok=True)
    graph_nodes, objects = [], []
    for entry in nodes:
        node_id, caption, points = entry[:3]
        background = entry[3] if len(entry) > 3 else False
        extent: Optional[list] = entry[4] if len(entry) > 4 else None
        lo, hi = points.min(axis=0), points.max(axis=0)
        graph_nodes.append(Node(node_id, caption, caption, 0.9, background, None, ((lo + hi) / 2).tolist(),
                                extent or (hi - lo).tolist(), len(points), 3))
        objects.append(MapObject(node_id, points, np.zeros((len(points), 3), np.float32), np.full(4, 0.5)))
    SceneGraph(graph_nodes, [Edge(s, t, r) for s, r, t in edges]).save(run / "graph.json")
    save_objects(objects, run, {})
    return run


@pytest.fixture
def gt() -> GroundTruth:
    return GroundTruth.load(FIXTURE)


def test_fixture_loads_with_its_fields(gt):
    assert [o.id for o in gt.objects] == [1, 2, 3, 4, 5, 6]
    assert gt.coco_known and gt.object(5).coco is None and gt.object(1).coco == "dining table"
    assert gt.object(6).frames_visible == 3 and gt.object(3).structural
    assert GroundTruthRelation(2, "on", 1) in gt.relations


def test_an_object_caption_on_the_cup_is_matched_but_not_correct(tmp_path, gt):
    score = score_run(write_run(tmp_path / "run", [(1, "object", grid(CUP))]), gt)
    node = score.node_scores[0]
    assert node.gt_id == 2 and node.purity == 1.0 and not node.named and not node.correct
    assert (score.foreground_nodes, score.unnamed_nodes, score.correct_nodes) == (1, 1, 0)
    assert score.node_precision == 0.0 and math.isnan(score.named_precision)
    assert score.recalled == 0 and score.mapped == 1


def test_mug_names_a_cup_because_the_lexicon_says_a_mug_is_a_cup(tmp_path, gt):
    score = score_run(write_run(tmp_path / "run", [(1, "a white mug", grid(CUP)), (2, "table", grid(TABLE))]), gt)
    assert [n.correct for n in score.node_scores] == [True, True]  # "table" is a listed synonym of the dining table
    assert score.node_precision == 1.0 and score.named_precision == 1.0
    mug = GroundTruthObject(9, "mug", (), (0, 0, 0), (1, 1, 1), 0.0, False)
    assert not names_strictly("cup", mug, ScoreConfig())  # the broader name does not count ...
    assert names_strictly("cup", replace(mug, synonyms=("cup",)), ScoreConfig())  # ... unless listed
    box = GroundTruthObject(9, "storage box", ("container",), (0, 0, 0), (1, 1, 1), 0.0, False)
    assert not names_strictly("container", box, ScoreConfig())  # a broad name never counts, even when listed
    assert names_strictly("a storage box", box, ScoreConfig()) and not names_strictly("box", box, ScoreConfig())
    assert names_strictly("box", box, ScoreConfig(broad_names=[]))
    desk = GroundTruthObject(9, "desk", (), (0, 0, 0), (1, 1, 1), 0.0, False)
    assert not names_strictly("table", desk, ScoreConfig()) and not names_strictly("furniture", desk, ScoreConfig())


def test_a_broad_name_is_named_but_never_correct(tmp_path, gt):
    score = score_run(write_run(tmp_path / "run", [(1, "furniture", grid(CHAIR)), (2, "chair", grid(CHAIR, 3))]), gt)
    assert [n.correct for n in score.node_scores] == [False, True]
    assert score.unnamed_nodes == 0 and score.named_precision == 0.5
    assert score.lenient_precision == 1.0  # names_category lets the broader "furniture" count


def test_points_inside_two_boxes_go_to_the_smaller(tmp_path, gt):
    # z 0.76..0.79: inside the cup and inside the table's box grown by 0.05 m
    points = grid(((0.2, 0.1, 0.775), (0.05, 0.05, 0.03)))
    assert score_run(write_run(tmp_path / "run", [(1, "cup", points)]), gt).node_scores[0].gt_id == 2
    assert gt.object(1).contains(points, margin=0.05).all()


def test_a_node_straddling_two_boxes_without_majority_is_unmatched(tmp_path, gt):
    points = np.concatenate([grid(TABLE, 4)[:40], grid(CHAIR, 4)[:40], grid(FAR, 4)[:20]])
    run = write_run(tmp_path / "run", [(1, "table", points)])
    node = score_run(run, gt).node_scores[0]
    assert node.gt_id is None and node.purity == pytest.approx(0.4) and not node.correct
    loose = score_run(run, gt, ScoreConfig(min_purity=0.4)).node_scores[0]
    assert loose.gt_id == 4  # the 40/40 tie goes to the smaller grown box: the chair (0.36 m^3) over the table (0.99 m^3)


def test_yaw_rotates_the_box(tmp_path):
    rod = GroundTruthObject(1, "broom", (), (0.0, 0.0, 0.5), (1.0, 0.1, 0.1), math.pi / 2, False)
    along_y = np.stack([np.zeros(11), np.linspace(-0.45, 0.45, 11), np.full(11, 0.5)], axis=1)
    assert rod.contains(along_y).all() and not replace(rod, yaw=0.0).contains(along_y)[[0, -1]].any()
    tilted = replace(rod, yaw=math.pi / 6)  # the rod's axis is (cos 30, sin 30), its side (-sin 30, cos 30)
    axis, side = np.array([math.cos(math.pi / 6), math.sin(math.pi / 6), 0.0]), np.array([-0.5, math.cos(math.pi / 6), 0.0])
    centre = np.array(tilted.center)
    probes = np.stack([centre + 0.45 * axis, centre - 0.45 * axis, centre + 0.55 * axis, centre + 0.04 * side,
                       centre + 0.06 * side, centre + 0.45 * axis + 0.04 * side])
    assert tilted.contains(probes).tolist() == [True, True, False, True, False, True]
    assert tilted.contains(probes, margin=0.05).tolist() == [True, True, True, True, True, True]
    run = write_run(tmp_path / "run", [(1, "broom", along_y)])
    assert score_run(run, GroundTruth("rod", "test", [rod])).node_scores[0].correct
    assert score_run(run, GroundTruth("rod", "test", [replace(rod, yaw=0.0)])).node_scores[0].gt_id is None


def test_two_nodes_on_one_object_give_two_nodes_per_object(tmp_path, gt):
    left, right = grid(TABLE)[:32], grid(TABLE)[32:]
    score = score_run(write_run(tmp_path / "run", [(1, "dining table", left), (2, "table", right)]), gt)
    assert score.nodes_per_object == 2.0 and score.correct_nodes == 2 and score.recalled == 1
    three = score_run(write_run(tmp_path / "run3", [(1, "table", left), (2, "table", right), (3, "cup", grid(CUP))]), gt)
    assert three.nodes_per_object == 1.5


def test_an_oversize_node_is_listed_unless_it_is_a_large_thing(tmp_path, gt):
    nodes = [(1, "sofa", grid(FAR), False, [3.0, 0.5, 0.5]),  # matches nothing: listed
             (2, "dining table", grid(TABLE), False, [3.0, 0.8, 0.75]),  # a table: large things may be
             (3, "wall", grid(FAR), True, [6.0, 0.1, 3.0]),  # matches nothing but is background: not listed
             (4, "chair", grid(CHAIR), False, [2.0, 0.5, 0.9])]  # not over 2.5 m
    score = score_run(write_run(tmp_path / "run", nodes), gt)
    assert [o["id"] for o in score.oversize] == [1] and score.oversize[0]["longest_side_m"] == 3.0
    assert [o["id"] for o in score_run(tmp_path / "run", gt, ScoreConfig(oversize_m=1.5)).oversize] == [1, 4]


def test_relation_precision_and_recall(tmp_path, gt):
    nodes = [(1, "cup", grid(CUP)), (2, "table", grid(TABLE)), (3, "floor", grid(FLOOR), True),
             (4, "chair", grid(CHAIR)), (5, "thing", grid(FAR)), (6, "table", grid(TABLE, 3))]
    edges = [(1, "on", 2),  # cup on table: right
             (2, "near", 1),  # the world has cup on table: "near" counts either way
             (1, "in", 2),  # wrong relation
             (2, "on", 3),  # table on floor: right
             (4, "on", 2),  # the world has chair near table: wrong
             (5, "on", 2),  # node 5 matches nothing: not scored
             (6, "near", 2)]  # both ends on the table: not scored
    score = score_run(write_run(tmp_path / "run", nodes, edges), gt)
    assert (score.edges, score.scored_edges, score.correct_edges) == (7, 5, 3)
    assert score.relation_precision == pytest.approx(3 / 5)
    # scored: 2 on 1, 1 on 3, 4 near 1 (the book, 6, is matched by no node); found: the first two
    assert (score.gt_relations_scored, score.gt_relations_found) == (3, 2)
    assert score.relation_recall == pytest.approx(2 / 3)
    assert [(m["subject"], m["relation"], m["object"]) for m in score.missed_relations] == [(4, "near", 1)]
    # the edge with an end on the floor is counted apart: of the 4 between objects, 2 are right
    assert score.structural_edges == 1 and score.object_relation_precision == pytest.approx(2 / 4)
    # without the one "near": of the 4 edges that claim on or in, 2 are right
    assert (score.contact_edges, score.correct_contact_edges) == (4, 2)
    assert score.contact_relation_precision == pytest.approx(2 / 4)
    # each scored edge says what the ground truth records between its two objects
    by_edge = {(e.source, e.relation, e.target): e for e in score.edge_scores}
    assert set(by_edge) == {(1, "on", 2), (2, "near", 1), (1, "in", 2), (2, "on", 3), (4, "on", 2)}
    assert [k for k, e in by_edge.items() if e.correct] == [(1, "on", 2), (2, "near", 1), (2, "on", 3)]
    assert by_edge[(1, "in", 2)].recorded == ["on"] and by_edge[(2, "near", 1)].recorded == ["<- on"]
    assert by_edge[(2, "on", 3)].structural and not by_edge[(1, "on", 2)].structural
    assert by_edge[(1, "in", 2)].text.startswith("cup (1, ") and by_edge[(1, "in", 2)].text.endswith("records on")
    assert json.loads(json.dumps(score.to_dict()))["edge_scores"][0]["source"] == 1


def test_f1_counts_one_node_per_object_so_a_duplicate_costs_like_a_wrong_node(tmp_path, gt):
    left, right = grid(TABLE)[:32], grid(TABLE)[32:]
    nodes = [(1, "table", left), (2, "dining table", right), (3, "cup", grid(CUP)), (4, "object", grid(CHAIR))]
    score = score_run(write_run(tmp_path / "dup", nodes), gt)
    # strict precision lets both table nodes count; F1 finds the table once
    assert (score.correct_nodes, score.foreground_nodes, score.objects_found, score.duplicate_nodes) == (3, 4, 2, 1)
    assert score.node_precision == pytest.approx(3 / 4) and score.f1_precision == pytest.approx(2 / 4)
    assert score.f1_recall == pytest.approx(2 / 3)  # table and cup of the three in scope (the chair abstained)
    assert score.f1 == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))
    # the control: without the duplicate, F1's precision rises and strict precision does not move it the same way
    single = score_run(write_run(tmp_path / "single", [nodes[0], nodes[2], nodes[3]]), gt)
    assert single.duplicate_nodes == 0 and single.f1_precision == pytest.approx(2 / 3) and single.f1 > score.f1


def test_recall_scope_and_category_rows(tmp_path, gt):
    nodes = [(1, "cup", grid(CUP)), (2, "object", grid(CHAIR)), (3, "plant", grid(((-2.0, 2.0, 0.3), (0.4, 0.4, 0.6))))]
    run = write_run(tmp_path / "run", nodes)
    score = score_run(run, gt)  # in scope: table, cup, chair (the plant has no COCO class, the book 3 frames)
    assert (score.gt_in_scope, score.recalled, score.mapped) == (3, 1, 2)
    assert score.recall == pytest.approx(1 / 3) and score.mapped_recall == pytest.approx(2 / 3)
    rows = {r.category: (r.count, r.recalled, r.mapped, r.nodes_matched, r.correct_nodes) for r in score.categories}
    assert rows == {"chair": (1, 0, 1, 1, 0), "cup": (1, 1, 1, 1, 1), "dining table": (1, 0, 0, 0, 0)}
    wide = score_run(run, gt, ScoreConfig(coco_only=False, min_frames_visible=3))
    assert (wide.gt_in_scope, wide.recalled) == (5, 2) and "plant" in {r.category for r in wide.categories}


def test_world_json_loads_through_the_same_loader_and_scores(tmp_path):
    def obj(i: int, category: str, box: tuple, structural: bool = False, synonyms: Sequence[str] = ()) -> WorldObject:
        return WorldObject(i, category, list(synonyms), list(box[0]), list(box[1]), 0.0,
                           [Box(list(box[0]), list(box[1]))], Appearance([0.5, 0.5, 0.5]), structural)

    world = World("kitchen", 7, Room([6.0, 6.0, 3.0]),
                  [obj(1, "dining table", TABLE, synonyms=["kitchen table"]), obj(2, "mug", CUP), obj(3, "floor", FLOOR, True)],
                  [Relation(2, "on", 1), Relation(1, "on", 3)])
    path = world.save(tmp_path / "world.json")
    gt = GroundTruth.load(path)
    assert gt.name == "kitchen-7" and not gt.coco_known
    assert [(o.id, o.category, o.structural, o.coco, o.frames_visible) for o in gt.objects] == [
        (1, "dining table", False, None, None), (2, "mug", False, None, None), (3, "floor", True, None, None)]
    assert gt.object(1).synonyms == ("kitchen table",) and GroundTruthRelation(2, "on", 1) in gt.relations
    run = write_run(tmp_path / "run", [(1, "mug", grid(CUP)), (2, "kitchen table", grid(TABLE)), (3, "floor", grid(FLOOR), True)],
                    [(1, "on", 2)])
    score = score_run(run, gt)  # no COCO classes recorded: coco_only leaves both objects in scope; table on floor missed
    assert (score.gt_in_scope, score.recalled, score.relation_precision, score.relation_recall) == (2, 2, 1.0, 0.5)


@pytest.mark.parametrize("text, message", [
    ("format_version: 2\nobjects: []\n", "format_version must be 1"),
    ("format_version: 1\nobjects:\n  - {id: 1, category: cup, center: [0, 0, 0]}\n", "objects[0].extent: missing"),
    ("format_version: 1\nobjects:\n  - {id: 1, category: cup, center: [0, 0], extent: [1, 1, 1]}\n", "objects[0].center"),
    ("format_version: 1\nobjects:\n  - {id: 1, category: cup, center: [0, 0, 0], extent: [1, -1, 1]}\n", "sizes must be >= 0"),
    ("format_version: 1\nobjects:\n  - {id: 1, category: cup, center: [0, 0, 0], extent: [1, 1, 1], frames_visible: many}\n",
     "objects[0].frames_visible"),
    ("format_version: 1\nobjects:\n  - {id: 1, category: cup, center: [0, 0, 0], extent: [1, 1, 1]}\n"
     "relations:\n  - {subject: 1, relation: on, object: 7}\n", "relations[0].object: no object with id 7"),
    ("format_version: 1\nobjects:\n  - {id: 1, category: cup, center: [0, 0, 0], extent: [1, 1, 1]}\n"
     "relations:\n  - {subject: 1, relation: under, object: 1}\n", "relations[0].relation"),
    ("format_version: 1\nobjects:\n  - {id: 1, category: cup, coco: cup, center: [0, 0, 0], extent: [1, 1, 1]}\n"
     "  - {id: 2, category: cup, center: [0, 0, 0], extent: [1, 1, 1]}\n", "objects[1] has no `coco` field"),
])
def test_bad_ground_truth_names_the_file_and_field(tmp_path, text, message):
    path = tmp_path / "bad_gt.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as error:
        GroundTruth.load(path)
    assert message in str(error.value) and "bad_gt.yaml" in str(error.value)


def test_eval_command_prints_and_writes_the_scores(tmp_path, capsys):
    run = write_run(tmp_path / "run", [(1, "mug", grid(CUP)), (2, "table", grid(TABLE)), (3, "object", grid(CHAIR))],
                    [(1, "on", 2), (3, "on", 2), (3, "near", 2)])
    assert rag3dsg(["eval", str(run), "--gt", str(FIXTURE)]) == 0
    out = capsys.readouterr().out
    assert "strict node precision 0.667 (2/3" in out and "| cup | 1 | 1 | 1 | 1 | 1 |" in out
    # the wrong on/in/part-of edges, with what the file records instead; a wrong or right "near" is not listed
    assert [line.strip() for line in out.splitlines() if "wrong edge" in line] == [
        "wrong edge: object (3, chair 4) on table (2, dining table 1): ground truth records near"]
    saved = json.loads((run / "eval.json").read_text())
    assert saved["correct_nodes"] == 2 and saved["recall"] == pytest.approx(2 / 3)
    assert rag3dsg(["eval", str(run), "--gt", str(FIXTURE), "--out", str(tmp_path / "e.json"), "--score.min-purity", "1.1"]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["matched_foreground_nodes"] == 0


def test_eval_command_errors_are_one_line_with_exit_code_2(tmp_path, capsys):
    run = write_run(tmp_path / "run", [(1, "cup", grid(CUP))])
    (run / "graph.json").unlink()
    assert rag3dsg(["eval", str(run), "--gt", str(FIXTURE)]) == 2
    err = capsys.readouterr().err.strip()
    assert "graph.json" in err and len(err.splitlines()) == 1 and "Traceback" not in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("format_version: 1\nobjects: [{id: 1}]\n")
    assert rag3dsg(["eval", str(run), "--gt", str(bad)]) == 2
    assert "objects[0].category: missing" in capsys.readouterr().err


def test_overlapping_boxes_a_table_node_matches_the_table_not_the_chair_tucked_under_it(tmp_path):
    """Boxes overlap on real frames (a chair's box reaches under the table top). Each box's share is
    measured on its own; the smallest box holding half the best share (and min_purity) wins."""
    table = GroundTruthObject(1, "dining table", [], [0.0, 0.0, 0.7], [2.0, 1.0, 0.1], 0.0, False, "dining table", 50)
    chair = GroundTruthObject(2, "chair", [], [0.8, 0.0, 0.45], [0.5, 0.5, 0.9], 0.0, False, "chair", 50)
    magazine = GroundTruthObject(3, "magazine", ["book"], [-0.5, 0.0, 0.76], [0.3, 0.2, 0.02], 0.0, False, "book", 50)
    gt = GroundTruth("overlap", "test", [table, chair, magazine], [])
    table_points = grid(((0.0, 0.0, 0.7), (2.0, 1.0, 0.1)), n=10)  # a fifth lies in the chair's box too
    run = write_run(tmp_path / "run", [(1, "dining table", table_points), (2, "chair", grid(((0.8, 0.0, 0.3), (0.4, 0.4, 0.5)))),
                                       (3, "book", grid(((-0.5, 0.0, 0.765), (0.3, 0.2, 0.01))))])
    score = score_run(run, gt, ScoreConfig(min_frames_visible=0))
    assert [n.gt_id for n in score.node_scores] == [1, 2, 3]
    assert score.correct_nodes == 3
    # A magazine node whose mask took table top around it: 60% of it in the magazine's box.
    wide = np.vstack([grid(((-0.5, 0.0, 0.765), (0.3, 0.2, 0.01)), n=6), grid(((-0.5, 0.3, 0.76), (0.3, 0.2, 0.01)), n=5)])
    share = float(np.mean(magazine.contains(wide, 0.05)))
    assert 0.5 <= share < 0.7
    run = write_run(tmp_path / "wide", [(3, "book", wide)])
    assert [n.gt_id for n in score_run(run, gt, ScoreConfig(min_frames_visible=0)).node_scores] == [3]
    # Asking the smaller box to hold as much as the best (the largest share wins) gives it to the table.
    assert [n.gt_id for n in score_run(run, gt, ScoreConfig(min_frames_visible=0, min_relative_share=1.0)).node_scores] == [1]

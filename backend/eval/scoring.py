"""Score a built scene graph (a `rag3dsg build` run directory) against ground truth.

One scorer for both kinds of ground truth (`backend.eval.ground_truth.GroundTruth`: the
synthetic world.json or a hand-checked YAML file). The rules:

Matching. For each node, the share of its fused points (objects.npz, same ids as the graph's
nodes) inside each ground-truth box (oriented by yaw, every face grown by `box_margin_m`) is
measured, each box on its own: boxes may overlap (a chair tucked under a table). Of the boxes
holding at least `min_purity` of the points and at least `min_relative_share` of the largest
share, the smallest (grown volume; then the lower id) is the node's object: a node is credited
to the smallest object it substantially covers. So a magazine node whose mask took some of the
table top around it (all its points in the table's grown box, 60% in the magazine's) matches
the magazine, and a table node whose edges reach into the boxes of the chairs tucked under it
matches the table. With no box holding `min_purity` (or no points) the node is unmatched.
Structural objects (floor, walls) take part.

Nodes. Foreground nodes are those not marked is_background. A caption is an abstention
(unnamed) when its canonical name (backend.semantics.lexicon) is empty or one of
`abstentions` ("object", "unknown", "invalid"); a name is broad when it is an abstention or one
of `broad_names` ("furniture", "container", "thing", "item"). A node is correct when it is a
foreground node matched to a non-structural object and its caption names that object strictly:
not broad (unless it is the category itself, word for word: "storage box", whose canonical name
is the broad "container"), and its canonical name equals the canonical name of the category or of a listed
synonym (or its normalised text equals one of them), or the category is one of its broader
names in the lexicon (a "mug" names a "cup"; a "cup" names a "mug" only when "cup" is a listed
synonym; "table" names a desk only when listed). This is stricter than `names_category`, which
lets any broader name count. `lenient_precision` reports that rule for comparison.

- node_precision = correct / foreground nodes (abstentions count as not correct);
- named_precision = correct / foreground nodes with a name (not an abstention);
- in scope for recall: non-structural objects; with `coco_only` and a file that records COCO
  classes (`coco_known`), only those with a COCO class; where `frames_visible` is known, only
  those seen in >= `min_frames_visible` frames. recall = share of those matched by at least one
  correct node; mapped_recall = share matched by any node (background ones included);
- nodes_per_object = foreground nodes matched to non-structural objects (in scope or not) /
  the number of distinct objects they match;
- oversize: foreground nodes whose longest graph extent exceeds `oversize_m`, unless matched to
  a structural object or to one whose category is (or is narrower than) a `large_categories`
  name;
- relation precision: of the edges whose two ends match different objects, the share whose
  relation the ground truth records for that ordered pair ("near" is also correct where it
  records any relation between the two, either way). Relation recall: of the ground-truth
  relations whose two objects are each matched by some node, the share with an edge of the same
  relation in the same direction between nodes matched to them; the misses are listed;
- one-to-one F1 over ground-truth objects: each object can be found by one correct node, so a
  second correct node on the same object (a duplicate) counts against precision like a wrong
  or unnamed one. f1_precision = objects found / foreground nodes, f1_recall = objects in scope
  found / objects in scope (= recall), f1 their harmonic mean; duplicate_nodes counts the
  correct nodes beyond the first per object;
- object relation precision: relation precision over the edges between two non-structural
  objects; edges with an end on a wall, floor or ceiling are counted apart (structural_edges);
- contact relation precision: relation precision over the scored edges that claim "on", "in" or
  "part of" (contact_edges), leaving "near" out: a file that records no "near" relations, such as
  the 7-Scenes one, can refute a "near" only by chance, so with it every "near" counts as wrong
  in relation precision and this figure says how the claims it does check fare;
- per category (objects in scope): count, recalled, mapped, foreground nodes matched, correct.

Undefined ratios (nothing to divide by) are nan here and null in `to_dict`.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from backend.eval.ground_truth import GroundTruth, GroundTruthObject
from backend.eval.relation_scoring import EdgeScore, score_relations
from backend.semantics.lexicon import canonical, generic_of, normalize, names_category
from backend.semantics.lexicon import is_abstention as lexicon_abstains
from shared.errors import ConfigError, InputError


@dataclass
class ScoreConfig:
    """How nodes are matched to ground-truth objects and judged."""

    box_margin_m: float = 0.05
    """Every face of a ground-truth box is moved out by this much (metres) before points are assigned."""
    min_purity: float = 0.5
    """A node matches its object only when at least this share of its points lies in that object's grown box."""
    min_relative_share: float = 0.5
    """Boxes holding at least this fraction of the largest share of a node's points compete; the smallest wins."""
    min_frames_visible: int = 10
    """Objects seen in fewer capture frames are out of recall's scope (when the file records frames_visible)."""
    coco_only: bool = True
    """Recall counts only objects with a COCO class (when the ground truth records COCO classes)."""
    oversize_m: float = 2.5
    """A foreground node whose longest box side exceeds this (metres) is listed as oversize ..."""
    large_categories: list[str] = field(default_factory=lambda: ["wall", "floor", "counter", "table"])
    """... unless it matches a structural object or one of these categories (or a narrower one)."""
    abstentions: list[str] = field(default_factory=lambda: ["object", "unknown", "invalid"])
    """Captions that name nothing (the empty caption too): foreground nodes with them are unnamed."""
    broad_names: list[str] = field(default_factory=lambda: ["furniture", "container", "thing", "item"])
    """Names too broad to count as naming any object (abstentions never count either)."""


@dataclass
class NodeScore:
    """One node of the graph, as the scorer saw it."""

    id: int
    caption: str
    canonical: str
    is_background: bool
    n_points: int
    gt_id: Optional[int]
    """The matched ground-truth object, or None."""
    gt_category: Optional[str]
    purity: float
    """Share of the node's points inside the best object's box (0 with no points)."""
    named: bool
    correct: bool
    lenient_correct: bool
    """Correct under the lenient rule (`names_category`: broader names count)."""
    longest_side_m: float


@dataclass
class CategoryRow:
    """One ground-truth category in recall's scope."""

    category: str
    count: int
    recalled: int
    mapped: int
    nodes_matched: int
    correct_nodes: int


@dataclass
class GraphScore:
    """Everything `score_run` measures (see the module docs for the rules)."""

    run: str
    ground_truth: str
    config: dict
    nodes: int
    foreground_nodes: int
    unnamed_nodes: int
    matched_foreground_nodes: int
    correct_nodes: int
    node_precision: float
    named_precision: float
    lenient_precision: float
    gt_in_scope: int
    recalled: int
    recall: float
    mapped: int
    mapped_recall: float
    nodes_per_object: float
    oversize: list[dict]
    edges: int
    scored_edges: int
    correct_edges: int
    relation_precision: float
    gt_relations_scored: int
    gt_relations_found: int
    relation_recall: float
    missed_relations: list[dict]
    categories: list[CategoryRow]
    node_scores: list[NodeScore]
    objects_found: int = 0
    """Distinct ground-truth objects (in scope or not) with at least one correct node."""
    duplicate_nodes: int = 0
    """Correct nodes beyond the first on their object."""
    f1_precision: float = float("nan")
    f1_recall: float = float("nan")
    f1: float = float("nan")
    structural_edges: int = 0
    """Scored edges with an end on a structural object (wall, floor, ceiling), left out of the next figure."""
    object_relation_precision: float = float("nan")
    contact_edges: int = 0
    """Scored edges whose relation is "on", "in" or "part of" (not "near")."""
    correct_contact_edges: int = 0
    contact_relation_precision: float = float("nan")
    edge_scores: list[EdgeScore] = field(default_factory=list)
    """Every scored edge, right or wrong, with what the ground truth records between its two objects."""

    def summary(self) -> str:
        """One paragraph of the headline figures."""
        return (
            f"strict node precision {_fmt(self.node_precision)} ({self.correct_nodes}/{self.foreground_nodes} foreground "
            f"nodes; named {_fmt(self.named_precision)} with {self.unnamed_nodes} unnamed; lenient {_fmt(self.lenient_precision)}), "
            f"recall {_fmt(self.recall)} ({self.recalled}/{self.gt_in_scope} in scope; mapped {_fmt(self.mapped_recall)}), "
            f"F1 {_fmt(self.f1)} (one node per object: {self.duplicate_nodes} duplicates count against it), "
            f"{_fmt(self.nodes_per_object, 2)} nodes per object, {len(self.oversize)} oversize, "
            f"relations: precision {_fmt(self.relation_precision)} ({self.correct_edges}/{self.scored_edges} of {self.edges} edges; "
            f"on, in and part of: {_fmt(self.contact_relation_precision)}, {self.correct_contact_edges}/{self.contact_edges}), "
            f"recall {_fmt(self.relation_recall)} ({self.gt_relations_found}/{self.gt_relations_scored})"
        )

    def to_dict(self) -> dict:
        """JSON-ready: nan becomes null."""
        return _nan_to_none(asdict(self))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1) + "\n", encoding="utf-8")
        return path

    def markdown(self) -> str:
        """The per-category table (with a totals row) as GitHub markdown."""
        lines = ["| category | in scope | recalled | mapped | nodes matched | correct nodes |",
                 "|---|---:|---:|---:|---:|---:|"]
        for row in self.categories:
            lines.append(f"| {row.category} | {row.count} | {row.recalled} | {row.mapped} | {row.nodes_matched} | {row.correct_nodes} |")
        total = [sum(getattr(r, k) for r in self.categories) for k in ("count", "recalled", "mapped", "nodes_matched", "correct_nodes")]
        lines.append("| **all** | " + " | ".join(str(t) for t in total) + " |")
        return "\n".join(lines)


def _fmt(value: float, digits: int = 3) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _ratio(num: int, den: int) -> float:
    return num / den if den else float("nan")


def _nan_to_none(value):
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_nan_to_none(v) for v in value]
    return value


# Matching -------------------------------------------------------------------------------

def box_shares(points: np.ndarray, gt: GroundTruth, margin: float) -> dict[int, float]:
    """Per ground-truth object, the share of the points inside its grown box (zeros left out)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(points) == 0:
        return {}
    shares = {o.id: float(np.mean(o.contains(points, margin))) for o in gt.objects}
    return {i: s for i, s in shares.items() if s > 0}


def match_points(points: np.ndarray, gt: GroundTruth, config: ScoreConfig) -> tuple[Optional[int], float]:
    """(matched object id or None, its share of the points): see the module docs."""
    shares = box_shares(points, gt, config.box_margin_m)
    if not shares:
        return None, 0.0
    top = max(shares.values())
    if top < config.min_purity:
        return None, top
    volume = {o.id: o.grown_volume(config.box_margin_m) for o in gt.objects}
    close = [i for i, s in shares.items() if s >= max(config.min_purity, config.min_relative_share * top)]
    best = min(close, key=lambda i: (volume[i], i))
    return best, shares[best]


# Naming ---------------------------------------------------------------------------------

def is_abstention(caption: str, config: ScoreConfig) -> bool:
    """Whether the caption names nothing: the product's own rule (lexicon.is_abstention: "object",
    "unknown", "I cannot tell", ...) or one of `abstentions` ("invalid")."""
    name = canonical(caption)
    return lexicon_abstains(caption) or name in {canonical(a) for a in config.abstentions} \
        or normalize(caption) in config.abstentions


def is_broad(caption: str, config: ScoreConfig) -> bool:
    """An abstention or a name too broad to count ("furniture", "container", ...)."""
    return is_abstention(caption, config) or canonical(caption) in {canonical(b) for b in config.broad_names} \
        or normalize(caption) in config.broad_names


def names_strictly(caption: str, obj: GroundTruthObject, config: ScoreConfig) -> bool:
    """The strict naming rule of the module docs."""
    name, text = canonical(caption), normalize(caption)
    exact = text == normalize(obj.category) and text not in {*config.abstentions, *config.broad_names}
    if is_broad(caption, config) and not exact:  # "box" -> container is broad, the category "storage box" is not
        return False
    allowed = obj.names()
    if name in {canonical(n) for n in allowed} or text in {normalize(n) for n in allowed}:
        return True
    return canonical(obj.category) in generic_of(caption)


def _is_large(obj: GroundTruthObject, config: ScoreConfig) -> bool:
    large = {canonical(n) for n in config.large_categories}
    return obj.structural or canonical(obj.category) in large or bool(large & set(generic_of(obj.category)))


# Scoring --------------------------------------------------------------------------------

def in_scope(obj: GroundTruthObject, gt: GroundTruth, config: ScoreConfig) -> bool:
    """Whether an object counts toward recall (see the module docs)."""
    if obj.structural:
        return False
    if config.coco_only and gt.coco_known and obj.coco is None:
        return False
    return obj.frames_visible is None or obj.frames_visible >= config.min_frames_visible


def load_run(run_dir: str | Path):
    """(SceneGraph, {object id: N x 3 points}) of a build run; FileNotFoundError / ValueError for bad runs."""
    from backend.export.objects import load_objects
    from backend.graph.scene_graph import SceneGraph

    run_dir = Path(run_dir)
    for name in ("graph.json", "objects.json", "objects.npz"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"{run_dir / name}: no such file (is {run_dir} the output of `rag3dsg build`?)")
    try:
        graph = SceneGraph.load(run_dir / "graph.json")
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise InputError(f"{run_dir / 'graph.json'}: not a readable scene graph: {exc!r}") from exc
    try:
        objects = load_objects(run_dir)
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise InputError(f"{run_dir / 'objects.json'}: not a readable object list: {exc!r}") from exc
    return graph, {o.id: np.asarray(o.points, dtype=float) for o in objects}


def score_run(run_dir: str | Path, gt: GroundTruth, config: Optional[ScoreConfig] = None) -> GraphScore:
    """Score the run's graph.json and fused objects against `gt` (rules in the module docs)."""
    graph, points = load_run(run_dir)
    return score_graph(graph, points, gt, config, run=str(run_dir))


def score_graph(graph, points: dict[int, np.ndarray], gt: GroundTruth, config: Optional[ScoreConfig] = None,
                run: str = "") -> GraphScore:
    """Score a scene graph whose node ids are the keys of `points` (each fused object's map-frame
    points) against `gt` (rules in the module docs)."""
    config = config or ScoreConfig()
    objects = {o.id: o for o in gt.objects}

    scores: list[NodeScore] = []
    for node in graph.nodes:
        pts = points.get(node.id, np.zeros((0, 3)))
        gt_id, purity = match_points(pts, gt, config)
        obj = objects.get(gt_id) if gt_id is not None else None
        foreground = not node.is_background
        countable = foreground and obj is not None and not obj.structural
        scores.append(NodeScore(
            id=node.id, caption=node.caption, canonical=canonical(node.caption), is_background=node.is_background,
            n_points=len(pts), gt_id=gt_id, gt_category=obj.category if obj else None, purity=float(purity),
            named=not is_abstention(node.caption, config),
            correct=countable and names_strictly(node.caption, obj, config),
            lenient_correct=countable and not is_abstention(node.caption, config) and any(
                names_category(node.caption, n) for n in obj.names()),
            longest_side_m=float(max(node.extent)) if node.extent else 0.0,
        ))
    fg = [s for s in scores if not s.is_background]
    correct = [s for s in fg if s.correct]
    named = [s for s in fg if s.named]

    scope = [o for o in gt.objects if in_scope(o, gt, config)]
    recalled_ids = {s.gt_id for s in correct}
    mapped_ids = {s.gt_id for s in scores if s.gt_id is not None}
    on_objects = [s for s in fg if s.gt_id is not None and not objects[s.gt_id].structural]

    oversize = [
        {"id": s.id, "caption": s.caption, "longest_side_m": s.longest_side_m, "gt_id": s.gt_id, "gt_category": s.gt_category}
        for s in fg if s.longest_side_m > config.oversize_m and not (s.gt_id is not None and _is_large(objects[s.gt_id], config))
    ]

    match = {s.id: s.gt_id for s in scores}
    captions = {n.id: n.caption for n in graph.nodes}
    edges = score_relations(graph.edges, match, captions, objects, gt.relations, mapped_ids)

    rows = []
    for category in sorted({o.category for o in scope}):
        members = [o for o in scope if o.category == category]
        ids = {o.id for o in members}
        rows.append(CategoryRow(
            category=category, count=len(members), recalled=len(ids & recalled_ids), mapped=len(ids & mapped_ids),
            nodes_matched=sum(1 for s in fg if s.gt_id in ids), correct_nodes=sum(1 for s in correct if s.gt_id in ids),
        ))

    recalled = sum(1 for o in scope if o.id in recalled_ids)
    mapped = sum(1 for o in scope if o.id in mapped_ids)
    distinct = len({s.gt_id for s in on_objects})
    f1_precision, f1_recall = _ratio(len(recalled_ids), len(fg)), _ratio(recalled, len(scope))
    f1 = 2 * f1_precision * f1_recall / (f1_precision + f1_recall) if f1_precision + f1_recall > 0 else (
        0.0 if f1_precision == 0 or f1_recall == 0 else float("nan"))
    return GraphScore(
        run=run, ground_truth=gt.source, config=asdict(config),
        nodes=len(scores), foreground_nodes=len(fg), unnamed_nodes=len(fg) - len(named),
        matched_foreground_nodes=sum(1 for s in fg if s.gt_id is not None), correct_nodes=len(correct),
        node_precision=_ratio(len(correct), len(fg)), named_precision=_ratio(len(correct), len(named)),
        lenient_precision=_ratio(sum(1 for s in fg if s.lenient_correct), len(fg)),
        gt_in_scope=len(scope), recalled=recalled, recall=_ratio(recalled, len(scope)),
        mapped=mapped, mapped_recall=_ratio(mapped, len(scope)),
        nodes_per_object=_ratio(len(on_objects), distinct), oversize=oversize,
        edges=len(graph.edges), scored_edges=edges.scored, correct_edges=edges.correct,
        relation_precision=_ratio(edges.correct, edges.scored),
        gt_relations_scored=edges.scored_relations, gt_relations_found=edges.scored_relations - len(edges.missed),
        relation_recall=_ratio(edges.scored_relations - len(edges.missed), edges.scored_relations),
        missed_relations=edges.missed,
        categories=rows, node_scores=scores,
        objects_found=len(recalled_ids), duplicate_nodes=len(correct) - len(recalled_ids),
        f1_precision=f1_precision, f1_recall=f1_recall, f1=f1,
        structural_edges=edges.structural,
        object_relation_precision=_ratio(edges.correct_between_objects, edges.scored - edges.structural),
        contact_edges=edges.contact, correct_contact_edges=edges.correct_contact,
        contact_relation_precision=_ratio(edges.correct_contact, edges.contact),
        edge_scores=edges.edges,
    )


# The command ----------------------------------------------------------------------------

@dataclass
class EvalConfig:
    """`rag3dsg eval RUN --gt FILE`: score a build run against ground truth."""

    run: Path = Path("runs/build")
    """The run directory of `rag3dsg build` (graph.json, objects.json, objects.npz)."""
    gt: Optional[Path] = None
    """Required. Ground truth: a synthetic world.json or a hand-checked YAML file (backend/eval/ground_truth.py)."""
    out: Optional[Path] = None
    """Where to write the scores as JSON (default RUN/eval.json)."""
    score: ScoreConfig = field(default_factory=ScoreConfig)
    """The matching and naming rules."""
    visible_in: Optional[Path] = None
    """A capture whose frames recount each object's frames_visible (backend/eval/gt_overlay.py), for a
    run built on part of a sequence (`rag3dsg convert --skip-frames/--max-frames`); None = the file's counts."""


def run_eval(config: EvalConfig) -> tuple[GraphScore, Path]:
    """Load the ground truth, score the run, write the JSON; (score, path written)."""
    if config.gt is None:
        raise ConfigError("no ground truth given: pass --gt FILE (a world.json or a ground-truth YAML file)")
    gt = GroundTruth.load(config.gt)
    if config.visible_in is not None:
        from dataclasses import replace as replaced

        from backend.eval.gt_overlay import count_visible

        counts = count_visible(Path(config.visible_in), [asdict(o) for o in gt.objects])
        gt = replaced(gt, objects=[replaced(o, frames_visible=counts[o.id]) for o in gt.objects])
    score = score_run(config.run, gt, config.score)
    out = config.out if config.out is not None else Path(config.run) / "eval.json"
    return score, score.save(out)

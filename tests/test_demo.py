"""`rag3dsg demo` end to end, run once as a user runs it, and the must-show checks on its outputs.

The demo is the standard scene: one full lap of the synthetic office (seed 7), recorded by the
edge agent, built with the simulated providers. Its capture also serves the mapping and the
semantics checks: recall and duplicates of the fused objects, and the negative controls of the
semantics stage on the same fused objects (black re-shots, a random re-shot view). How the
modes compare is a benchmark on held-out worlds (benchmarks/semantics.py), not a test: office 7
is one of the simulated VLM's calibration worlds.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from backend.demo import demo_build_config
from backend.baselines import conceptgraphs_style, score_semantics_modes
from backend.export.objects import load_objects
from backend.simulated.truth import SimulationTruth

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess, float]:
    out = tmp_path_factory.mktemp("demo") / "run"
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "backend.cli", "demo", "--out", str(out)],
                            capture_output=True, text=True, timeout=900)
    return out, result, time.monotonic() - started


def test_demo_completes_and_prints_its_summary(demo):
    out, result, seconds = demo
    assert result.returncode == 0, result.stderr[-3000:]
    print(f"demo took {seconds:.0f} s")
    for row in ("synthetic world", "edge agent capture", "mapping", "semantics", "edges", "outputs"):
        assert row in result.stdout
    # on a pipe (as `rag3dsg demo | cat`): a start and an end line per stage, no bars
    for stage, unit in (("rendering", "frames"), ("edge agent", "frames"), ("mapping", "frames"),
                        ("semantics", "objects"), ("edges", "pairs")):
        assert f"{stage}: started" in result.stderr and f" {unit} in " in result.stderr, stage
    assert "writing graph: done in" in result.stderr and "\r" not in result.stderr and "it/s" not in result.stderr
    assert (out / "sim" / "world.json").exists() and (out / "capture" / "world.json").exists()
    assert any((out / "capture").glob("*.mcap"))
    for name in ("graph.json", "metrics.json", "graph.rrd", "build_config.yaml", "objects.json"):
        assert (out / "build" / name).exists(), name


def test_graph_json_has_the_documented_fields(demo):
    out, _, _ = demo
    graph = json.loads((out / "build" / "graph.json").read_text())
    node_fields = {"id", "caption", "tag", "reliability", "is_background", "rag_anchor", "center", "extent",
                   "n_points", "n_observations"}
    assert graph["nodes"] and all(node_fields <= set(n) for n in graph["nodes"])
    ids = {n["id"] for n in graph["nodes"]}
    assert graph["edges"] and all({"source", "target", "relation", "reason"} <= set(e) for e in graph["edges"])
    assert all(e["source"] in ids and e["target"] in ids for e in graph["edges"])
    assert any(n["is_background"] for n in graph["nodes"]) and any(n["rag_anchor"] is not None for n in graph["nodes"])
    provenance = graph["provenance"]
    assert provenance["providers"]["captioner"] == "simulated-vlm" and provenance["versions"]["prompts"]
    assert provenance["config"]["semantics"]["mode"] == "full"


def test_the_recording_reads_back_with_rerun_and_holds_the_review(demo):
    from rerun.chunk import RrdReader

    out, _, _ = demo
    entities = {str(c.entity_path) for c in RrdReader(str(out / "build" / "graph.rrd")).store().stream().to_chunks()}
    expected = {"/world/camera/image/rgb", "/world/trajectory", "/world/graph/edges/on", "/world/review/highlight",
                "/review/crop", "/review/reshot", "/review/captions", "/review/reliability"}
    assert expected <= entities, expected - entities
    graph = json.loads((out / "build" / "graph.json").read_text())
    assert {f"/world/graph/{'background' if n['is_background'] else 'nodes'}/{n['id']}" for n in graph["nodes"]} <= entities
    # the target: a tenth of the 541 MB the lap used to take, as BENCHMARKS.md measures
    assert (out / "build" / "graph.rrd").stat().st_size <= 60e6


def test_query_finds_the_demo_chairs_and_the_graphml_export_loads(demo, tmp_path):
    """`rag3dsg query RUN "something to sit on"`: every node that is a chair in the world's ground
    truth ranks in the top 3; the control is a query about something else, which ranks them below
    its top 3. The GraphML export reads back into networkx with every node and near both ways."""
    import networkx as nx

    from backend.eval.scoring import EvalConfig, run_eval
    from backend.graph.query import QueryConfig, run_query

    out, _, _ = demo
    run = out / "build"
    score, _ = run_eval(EvalConfig(run=run, gt=out / "sim" / "world.json", out=tmp_path / "eval.json"))
    chairs = {n.id for n in score.node_scores if n.gt_category and "chair" in n.gt_category}
    assert chairs, "the office has chairs"
    top = {h.node.id for h in run_query(QueryConfig(run=run, text="something to sit on", top_k=3)).hits}
    assert chairs <= top, (chairs, top)
    control = {h.node.id for h in run_query(QueryConfig(run=run, text="something to read", top_k=3)).hits}
    assert not chairs & control, (chairs, control)
    assert subprocess.run([sys.executable, "-m", "backend.cli", "export", str(run), "--format", "graphml", "--out",
                           str(tmp_path / "g.graphml")], capture_output=True, text=True).returncode == 0
    g = nx.read_graphml(tmp_path / "g.graphml")
    graph = json.loads((run / "graph.json").read_text())
    assert g.number_of_nodes() == len(graph["nodes"])
    near = [(e["source"], e["target"]) for e in graph["edges"] if e["relation"] == "near"]
    assert near and all(g.has_edge(str(t), str(s)) and g.has_edge(str(s), str(t)) for s, t in near)


def test_standard_scene_mapping_recall_and_duplicates(demo):
    out, _, _ = demo
    mapping = json.loads((out / "build" / "metrics.json").read_text())["mapping"]
    assert mapping["ground_truth_seen"] >= 30  # a full lap sees most of the office's 43 objects of interest
    assert mapping["recall"] >= 0.9, mapping
    assert mapping["duplicate_rate"] <= 0.05, mapping
    assert mapping["impure_objects"] <= 0.05 * mapping["fused_objects"], mapping


def _strict(scores) -> dict[str, float]:
    return {mode: m.strict["node_precision"] for mode, m in scores.items()}


@pytest.fixture(scope="module")
def demo_objects(demo):
    out, _, _ = demo
    objects = load_objects(out / "build")
    return objects, SimulationTruth.load(out / "build", out / "capture", objects)


@pytest.fixture(scope="module")
def mode_scores(demo_objects):
    objects, truth = demo_objects
    scores = score_semantics_modes(objects, truth, demo_build_config())
    for mode, metrics in scores.items():
        print(f"{mode}: {metrics.summary()}")
    return scores


def black_reshots(monkeypatch) -> None:
    """Test double for the negative control: the semantics stage's re-shots come back rendered
    black. Their point indices, and so what the side channel says lies under each pixel, are
    untouched; only the pixels the VLM is shown go dark."""
    import backend.semantics.stage as stage

    real_reshoot = stage.reshoot

    def reshoot_in_the_dark(*args, **kwargs):
        result = real_reshoot(*args, **kwargs)
        for view in result.rendered:
            view.rgb = np.zeros_like(view.rgb)
        return result

    monkeypatch.setattr(stage, "reshoot", reshoot_in_the_dark)


def test_every_mode_captions_the_same_fused_objects(demo, mode_scores):
    """The semantics stage neither merges nor drops nodes: every mode has one node per fused
    object, so no mode has more duplicates among its named nodes than mapping left (which of a
    duplicate pair gets a valid caption differs by mode; fewer duplicates are checked against the
    ConceptGraphs-style pipeline below)."""
    out, _, _ = demo
    mapping = json.loads((out / "build" / "metrics.json").read_text())["mapping"]
    assert {m.nodes for m in mode_scores.values()} == {mapping["fused_objects"]}, mapping
    duplicates = {mode: m.duplicates for mode, m in mode_scores.items()}
    assert max(duplicates.values()) <= mapping["duplicates"], (duplicates, mapping)


@pytest.mark.xfail(strict=True, reason="issue 16: under the simulated VLM calibrated to the paper's passive and "
                                       "re-shot figures the full method does not beat passive captions on office 7 "
                                       "(strict precision 0.727 against 0.791; BENCHMARKS.md has the held-out worlds)")
def test_the_full_method_beats_passive_captions(mode_scores):
    """The paper's claim, on the demo world (a calibration world: passive and reshot_only were
    fitted on it, full was not). Recorded as it stands; it flips when the method or the
    simulator's evidence changes."""
    strict = _strict(mode_scores)
    assert strict["full"] > strict["passive"], strict


def test_black_re_shots_pull_the_full_method_down_to_passive_or_below(demo_objects, mode_scores, monkeypatch):
    """Negative control: with every re-shot rendered black the re-shots show nothing, and the full
    method must fall to passive's level (at most 2 points above it)."""
    objects, truth = demo_objects
    black_reshots(monkeypatch)
    dark = _strict(score_semantics_modes(objects, truth, demo_build_config(), modes=("full",)))["full"]
    strict = _strict(mode_scores)
    print(f"full {strict['full']:.3f}, with black re-shots {dark:.3f}, passive {strict['passive']:.3f}")
    assert dark < strict["full"]
    assert dark <= strict["passive"] + 0.02, (dark, strict)


@pytest.mark.xfail(strict=True, reason="issue 16: a re-shot view drawn at random scores 0.767 against the view "
                                       "score's 0.727 on office 7 under the calibrated simulated VLM: both show the "
                                       "object alone, and the simulator finds no gain in the scored view")
def test_a_random_re_shot_view_loses_to_the_view_score(demo_objects, mode_scores):
    """Negative control: the captioned view drawn at random instead of by the paper's view score."""
    objects, truth = demo_objects
    config = demo_build_config()
    config.semantics.reshot.view_choice = "random"
    random_view = _strict(score_semantics_modes(objects, truth, config, modes=("full",)))["full"]
    strict = _strict(mode_scores)
    print(f"full {strict['full']:.3f}, with a random view {random_view:.3f}")
    assert random_view < strict["full"], (random_view, strict)


def test_full_method_has_fewer_duplicates_than_a_conceptgraphs_style_pipeline(demo, tmp_path):
    """The paper's main comparison: ConceptGraphs' fixed-voxel mapping with passive captions, on the
    same capture. Duplicates come from mapping, so they are a test; how the node precisions compare
    is the semantics study's (BENCHMARKS.md: on the held-out worlds the two overlap)."""
    out, _, _ = demo
    full = json.loads((out / "build" / "metrics.json").read_text())["graph"]
    config = demo_build_config()  # the build the demo ran, on the demo's capture
    config.capture = out / "capture"
    baseline = conceptgraphs_style(config, tmp_path / "cg")
    print(f"conceptgraphs-style: {baseline.metrics.summary()}; full: {full}")
    assert full["duplicates"] < baseline.metrics.duplicates, (full, baseline.metrics)

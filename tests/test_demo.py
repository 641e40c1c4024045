"""`rag3dsg demo` end to end, run once as a user runs it, and the must-show checks on its outputs.

The demo is the standard scene: one full lap of the synthetic office (seed 7), recorded by the
edge agent, built with the simulated providers. Its capture also serves the mapping and the
semantics must-shows: recall and duplicates of the fused objects, and the full method against
the passive baseline and the ablations on the same fused objects.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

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
    expected = {"/world/camera/image/rgb", "/world/trajectory", "/world/graph/nodes", "/world/graph/edges",
                "/review/crop", "/review/reshot", "/review/captions", "/review/reliability"}
    assert expected <= entities, expected - entities
    assert any(e.startswith("/world/objects/") for e in entities)


def test_standard_scene_mapping_recall_and_duplicates(demo):
    out, _, _ = demo
    mapping = json.loads((out / "build" / "metrics.json").read_text())["mapping"]
    assert mapping["ground_truth_seen"] >= 30  # a full lap sees most of the office's 43 objects of interest
    assert mapping["recall"] >= 0.9, mapping
    assert mapping["duplicate_rate"] <= 0.05, mapping
    assert mapping["impure_objects"] <= 0.05 * mapping["fused_objects"], mapping


def test_full_method_beats_the_passive_baseline_and_every_ablation(demo):
    out, _, _ = demo
    objects = load_objects(out / "build")
    scores = score_semantics_modes(objects, SimulationTruth.load(out / "build", out / "capture", objects))
    for mode, metrics in scores.items():
        print(f"{mode}: {metrics.summary()}")
    precision = {mode: m.node_precision for mode, m in scores.items()}
    duplicates = {mode: m.duplicates for mode, m in scores.items()}
    assert precision["full"] >= precision["passive"] + 0.10, precision
    # The passive mode shares every fused object with the full method, fragments included, and the
    # semantics stage does not merge nodes: its duplicates can tie but must not be fewer than full's.
    # Fewer duplicates are checked against the ConceptGraphs-style pipeline below.
    assert duplicates["full"] <= duplicates["passive"], duplicates
    for ablation in ("no_reshot", "no_rag", "no_uncertainty"):
        assert precision["full"] > precision[ablation], (ablation, precision)
    # Random retrieval only loses the context's help, which the simulated VLM models as halving
    # already small error rates (and a 10% echo of an unrelated context): on one lap that is a node
    # or none. benchmarks/semantics.py reports it on five worlds (BENCHMARKS.md).
    assert precision["full"] >= precision["random_rag"], precision


def test_full_method_beats_a_conceptgraphs_style_passive_pipeline(demo, tmp_path):
    """The paper's main comparison: ConceptGraphs' fixed-voxel mapping with passive captions, on the
    same capture. Fewer duplicates and higher node precision for the full method."""
    out, _, _ = demo
    full = json.loads((out / "build" / "metrics.json").read_text())["graph"]
    config = demo_build_config()  # the build the demo ran, on the demo's capture
    config.capture = out / "capture"
    baseline = conceptgraphs_style(config, tmp_path / "cg")
    print(f"conceptgraphs-style: {baseline.metrics.summary()}; full: {full}")
    assert full["duplicates"] < baseline.metrics.duplicates, (full, baseline.metrics)
    assert full["node_precision"] >= baseline.metrics.node_precision + 0.10, (full, baseline.metrics)

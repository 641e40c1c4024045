"""`rag3dsg map` end to end: a simulated capture with simulated providers, and real 7-Scenes
frames with the CPU defaults (YOLOX-Nano + depth, appearance-and-label embeddings)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from backend.cli import main as rag3dsg
from backend.export.objects import load_objects
from backend.ingest.capture_reader import CaptureReaderConfig
from backend.pipeline import BuildConfig, MapConfig, build_graph, build_map
from backend.simulated.configs import SimulatedEmbedderConfig, SimulatedSegmenterConfig
from backend.simulated.truth import SimulationTruth
from shared.sim.pipeline import SimConfig
from tests.sim_util import record_sim_capture


@pytest.fixture(scope="module")
def sim_capture(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("map")
    return record_sim_capture(SimConfig(scene="office", seed=7, seconds=2.0, out=root / "sim"), root)


def rrd_entities(path: Path) -> set[str]:
    from rerun.chunk import RrdReader

    return {str(chunk.entity_path) for chunk in RrdReader(str(path)).store().stream().to_chunks()}


def test_a_simulated_capture_maps_to_objects_and_its_side_channel_knows_their_truth(sim_capture, tmp_path):
    config = MapConfig(capture=sim_capture, out=tmp_path / "run", ingest=CaptureReaderConfig(frame_stride=3, max_frames=8))
    config.perception.segmenter = SimulatedSegmenterConfig()
    config.perception.embedder = SimulatedEmbedderConfig()
    config.maintenance.min_observations = 1
    result = build_map(config)
    assert result.frames == 8 and result.objects and result.simulation is not None
    saved = load_objects(tmp_path / "run")
    assert [o.id for o in saved] == [o.id for o in result.objects]
    assert [o.segments for o in saved] == [o.segments for o in result.objects]
    assert all(len(o.points) > 0 and o.segments for o in saved)
    # the side channel, reloaded from the run and the capture, gives each object its votes
    truth = SimulationTruth.load(tmp_path / "run", sim_capture, saved)
    assert all(truth.votes_of(o) == result.simulation.votes_of(o) and truth.votes_of(o) for o in saved)
    crop = saved[0].crops[0]
    instance = truth.instance_at(crop.stamp_ns)[crop.box_xyxy[1]:crop.box_xyxy[3], crop.box_xyxy[0]:crop.box_xyxy[2]]
    assert crop.image.shape[:2] == crop.mask.shape == instance.shape and crop.mask.any()
    assert int(truth.votes_of(saved[0]).most_common(1)[0][0]) in set(instance[crop.mask].tolist())
    data = json.loads((tmp_path / "run" / "objects.json").read_text())
    assert data["provenance"]["segmenter"] and data["objects"][0]["crops"]
    assert (tmp_path / "run" / "map_config.yaml").exists()
    entities = rrd_entities(tmp_path / "run" / "map.rrd")
    assert {"/world/camera", "/world/camera/image/rgb", "/world/camera/image/depth", "/world/trajectory"} <= entities
    assert {f"/world/map/{o.id}" for o in result.objects} <= entities  # the final objects, nothing short-lived


def test_simulated_providers_refuse_a_real_capture(team_shared, tmp_path):
    capture = tmp_path / "kitchen"
    assert rag3dsg(["convert", "7scenes", str(team_shared / "data" / "7scenes-redkitchen"), "--out", str(capture),
                    "--max-frames", "3"]) == 0
    config = MapConfig(capture=capture, out=tmp_path / "run")
    config.perception.segmenter = SimulatedSegmenterConfig()
    config.viz.enabled = False
    with pytest.raises(ValueError, match="synthetic world"):
        build_map(config)


def majority_label(obj) -> str | None:
    return obj.labels.most_common(1)[0][0] if obj.labels else None


@pytest.mark.slow
def test_seven_scenes_with_cpu_defaults_finds_the_table_chairs_and_a_cup(team_shared, tmp_path):
    """All 200 real frames of the team's 7-Scenes excerpt, the default config (stride 5), built
    to a scene graph with the embedded CPU providers."""
    capture = tmp_path / "kitchen"
    assert rag3dsg(["convert", "7scenes", str(team_shared / "data" / "7scenes-redkitchen"), "--out", str(capture)]) == 0
    config = BuildConfig(capture=capture, out=tmp_path / "run")
    model = str(team_shared / "models" / "yolox_nano.onnx")
    config.models.yolox_onnx = model  # one knob: the segmenter and the captioner both ask the registry
    built = build_graph(config)
    result = built.map
    assert built.graph.provenance["providers"]["captioner"] == "yolox-captioner"
    captions = [n.caption for n in built.graph.nodes]
    # Crops are named by the detections they were cut from: the chairs too, whose crops (a few
    # slats of a backrest) YOLOX-Nano found nothing in when it was run again on the crop alone.
    assert "dining table" in captions and "cup" in captions and "chair" in captions, captions
    assert "object" not in captions and "unknown" not in captions, captions
    labels = [majority_label(o) for o in result.objects]
    assert labels.count("dining table") == 1, labels
    assert labels.count("chair") >= 2, labels
    assert labels.count("cup") >= 1, labels
    cup = next(o for o in result.objects if majority_label(o) == "cup")
    assert max(cup.extent()) < 0.4  # a mug-sized object, not the table top it stands on
    table = next(o for o in result.objects if majority_label(o) == "dining table")
    low, high = np.percentile(table.points[:, 2], [2, 98])
    assert high - low < 0.2 and min(table.extent()[:2]) > 0.8  # converted z up: the table top lies level
    for name in ("graph.rrd", "objects.json", "graph.json", "metrics.json"):
        assert (tmp_path / "run" / name).exists(), name


def endpoint_answer(request):
    """The fake VLM/LLM's answers, chosen by which prompt the request carries."""
    from tests.doubles.openai_server import Scripted

    text = "\n".join(request.texts())
    if "object_relation" in text:
        return Scripted('{"object_relation": "near", "reason": "they are close"}')
    if '"possible_tags"' in text:
        return Scripted('```json\n{"reason": "all agree", "possible_tags": ["chair"], "object_tag": "chair"}\n```')
    if '"answer": "yes" or "no"' in text:
        return Scripted('{"answer": "no", "category": null}')
    return Scripted("a chair")


@pytest.mark.slow  # 4-8 s: the fast lane keeps within its 4-minute budget; .ci/run runs the slow lane
def test_build_through_an_openai_compatible_endpoint_and_a_rerun_from_cache(sim_capture, tmp_path, monkeypatch):
    """`rag3dsg build` with every role on the endpoint (a local fake server): graph.json is written,
    usage is counted in metrics.json, and a second build answers every call from the cache."""
    from tests.doubles.openai_server import FakeOpenAIServer

    monkeypatch.setenv("RAG3DSG_TEST_KEY", "sk-test-never-logged")
    with FakeOpenAIServer(endpoint_answer) as server:
        args = [str(sim_capture), "--ingest.max-frames", "6", "--ingest.frame-stride", "3",
                "perception.segmenter:simulated", "perception.embedder:simulated",
                "providers.vlm:endpoint", "providers.llm:endpoint", "relations:endpoint",
                "--providers.vlm.endpoint.base-url", server.base_url, "--providers.vlm.endpoint.model", "llava-test",
                "--providers.vlm.endpoint.api-key-env", "RAG3DSG_TEST_KEY",
                "--providers.vlm.endpoint.cache-dir", str(tmp_path / "cache"), "--viz.no-enabled",
                "--maintenance.min-observations", "1"]
        assert rag3dsg(["build", *args, "--out", str(tmp_path / "first")]) == 0
        first_requests = len(server.requests)
        assert first_requests > 0 and any(r.images() for r in server.requests)
        assert rag3dsg(["build", *args, "--out", str(tmp_path / "second")]) == 0
        assert len(server.requests) == first_requests  # the re-run cost nothing
    assert (tmp_path / "first" / "build_config.yaml").exists()  # named for the command, with or without Rerun
    graph = json.loads((tmp_path / "first" / "graph.json").read_text())
    assert graph["nodes"] and all(n["caption"] for n in graph["nodes"])
    assert graph["provenance"]["providers"]["captioner"] == "openai:llava-test"
    first = json.loads((tmp_path / "first" / "metrics.json").read_text())["usage"]
    second = json.loads((tmp_path / "second" / "metrics.json").read_text())["usage"]
    assert first["calls"] - first["cached_calls"] == first_requests and first["prompt_tokens"] > 0 and first["cost_usd"] > 0
    assert second["cached_calls"] == second["calls"] > 0 and second["cost_usd"] == 0
    # a simulated capture is also scored by the shared scorer, as `rag3dsg eval` scores real ones
    strict = json.loads((tmp_path / "first" / "metrics.json").read_text())["graph"]["strict"]
    assert {"node_precision", "lenient_precision", "f1", "duplicate_nodes", "object_relation_precision"} <= set(strict)
    assert 0 <= strict["node_precision"] <= strict["lenient_precision"] <= 1
    for run in ("first", "second"):
        for path in (tmp_path / run).rglob("*"):
            if path.is_file() and path.suffix in (".json", ".yaml"):
                assert "sk-test-never-logged" not in path.read_text()


def test_a_vlm_that_cannot_tell_abstains_and_never_names_a_node(sim_capture, tmp_path, monkeypatch):
    """The abstention rule holds for an endpoint VLM too: answers such as "I cannot tell." never
    form a consensus; with no name from anyone a node is "unknown" with reliability 0."""
    from tests.doubles.openai_server import FakeOpenAIServer, Scripted

    def cannot_tell(request):
        if "object_relation" in "\n".join(request.texts()):
            return Scripted('{"object_relation": "near", "reason": "close"}')
        return Scripted("I cannot tell what this is.")

    monkeypatch.setenv("RAG3DSG_TEST_KEY", "sk-test")
    with FakeOpenAIServer(cannot_tell) as server:
        assert rag3dsg(["build", str(sim_capture), "--ingest.max-frames", "6", "--ingest.frame-stride", "3",
                        "perception.segmenter:simulated", "perception.embedder:simulated",
                        "providers.vlm:endpoint", "--providers.vlm.endpoint.base-url", server.base_url,
                        "--providers.vlm.endpoint.model", "llava-test", "--providers.vlm.endpoint.api-key-env",
                        "RAG3DSG_TEST_KEY", "--providers.vlm.endpoint.cache-dir", str(tmp_path / "cache"),
                        "--viz.no-enabled", "--maintenance.min-observations", "1", "--out", str(tmp_path / "run")]) == 0
    nodes = json.loads((tmp_path / "run" / "graph.json").read_text())["nodes"]
    assert nodes
    for node in nodes:
        assert node["caption"] == "unknown" and node["reliability"] == 0.0, node
        assert "abstained" in node["caption_rule"]


def test_a_build_against_an_endpoint_failing_a_fifth_of_its_requests_finishes_and_counts_each_kind(
        sim_capture, tmp_path, monkeypatch, capsys):
    """Issue 14 (5): 500s, 429s, timeouts, garbage and empty answers on a random fifth of the requests
    (seeded): the build ends with a graph, no failure names a node, and metrics.json counts each kind."""
    import random

    from tests.doubles.openai_server import FakeOpenAIServer, Scripted

    draw = random.Random(5)
    failures = [Scripted(status=500), Scripted(status=429, headers={"Retry-After": "0"}), Scripted(delay_s=1.0),
                Scripted(raw_body=b"}{ not json"), Scripted(no_choices=True), Scripted(content="}{ garbage")]

    failed = [0]

    def flaky(request):
        if draw.random() < 0.2:  # a seeded fifth of the requests, failing in each way in turn
            failed[0] += 1
            return failures[failed[0] % len(failures)]
        return endpoint_answer(request)

    monkeypatch.setenv("RAG3DSG_TEST_KEY", "sk-test")
    with FakeOpenAIServer(flaky) as server:
        code = rag3dsg(["build", str(sim_capture), "--ingest.max-frames", "6", "--ingest.frame-stride", "3",
                        "perception.segmenter:simulated", "perception.embedder:simulated",
                        "providers.vlm:endpoint", "providers.llm:endpoint", "relations:endpoint",
                        "--providers.vlm.endpoint.base-url", server.base_url, "--providers.vlm.endpoint.model", "llava-test",
                        "--providers.vlm.endpoint.api-key-env", "RAG3DSG_TEST_KEY", "--providers.vlm.endpoint.cache-dir",
                        str(tmp_path / "cache"), "--providers.vlm.endpoint.timeout-s", "0.3",
                        "--providers.vlm.endpoint.max-retries", "0", "--providers.vlm.endpoint.initial-backoff-s", "0.01",
                        "--providers.vlm.endpoint.max-backoff-s", "0.01", "--viz.no-enabled",
                        "--maintenance.min-observations", "1", "--out", str(tmp_path / "run")])
    assert code == 0
    graph = json.loads((tmp_path / "run" / "graph.json").read_text())
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert graph["nodes"]
    kinds = {kind for counts in metrics["provider_failures"].values() for kind in counts}
    # No transport retries here (the retry rules have their own tests), so each of these is counted as
    # it came; an empty or garbage answer to a JSON role may be mended by its one corrective retry.
    transport = {"endpoint error: HTTP 500", "endpoint error: HTTP 429", "endpoint error: timeout",
                 "endpoint error: not a chat completion"}
    assert failed[0] >= len(failures) and transport <= kinds, (failed[0], kinds)
    assert kinds <= transport | {"empty answer", "unusable answer"}, kinds
    assert 0 < metrics["failed_share"] < 0.5
    for node in graph["nodes"]:
        assert node["caption"] not in ("", "}{ not json", "}{ garbage") and not (node["caption"] == "unknown" and node["reliability"] > 0)
    assert "provider requests failed and fell back" in capsys.readouterr().err


def test_a_5_mb_answer_is_a_counted_failure_and_never_reaches_the_graph_or_the_cache(sim_capture, tmp_path, monkeypatch):
    """Issue 14 (10): one 5 MB "word" from the VLM passed the caption limit and made a 472 MB
    graph.json and a 426 MB cache. Three caption answers and one merger answer are 5 MB here."""
    import threading

    from tests.doubles.openai_server import FakeOpenAIServer, Scripted

    huge = "x" * 5_000_000
    lock = threading.Lock()
    left = {"caption": 3, "consensus": 1}

    def oversized(request):
        text = "\n".join(request.texts())
        role = "consensus" if '"possible_tags"' in text else "caption" if "middle of this picture" in text else None
        with lock:
            if role is not None and left[role] > 0:
                left[role] -= 1
                return Scripted(huge if role == "caption" else
                                json.dumps({"reason": "", "possible_tags": [], "object_tag": huge}))
        return endpoint_answer(request)

    monkeypatch.setenv("RAG3DSG_TEST_KEY", "sk-test")
    with FakeOpenAIServer(oversized) as server:
        code = rag3dsg(["build", str(sim_capture), "--ingest.max-frames", "6", "--ingest.frame-stride", "3",
                        "perception.segmenter:simulated", "perception.embedder:simulated",
                        "providers.vlm:endpoint", "providers.llm:endpoint",
                        "--providers.vlm.endpoint.base-url", server.base_url, "--providers.vlm.endpoint.model", "llava-test",
                        "--providers.vlm.endpoint.api-key-env", "RAG3DSG_TEST_KEY", "--providers.vlm.endpoint.cache-dir",
                        str(tmp_path / "cache"), "--viz.no-enabled", "--maintenance.min-observations", "1",
                        "--out", str(tmp_path / "run")])
    assert code == 0 and left == {"caption": 0, "consensus": 0}
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    failures = metrics["provider_failures"]
    assert failures["captioner"] == {"oversized answer": 3} and failures["merger"] == {"oversized answer": 1}, failures
    graph_file = tmp_path / "run" / "graph.json"
    assert graph_file.stat().st_size < 1_000_000 and "x" * 64 not in graph_file.read_text()
    stored = list((tmp_path / "cache").rglob("*.json"))
    assert stored and sum(path.stat().st_size for path in stored) < 1_000_000
    assert not any("x" * 64 in path.read_text() for path in stored)
    from backend.caption_checks import is_sane_caption

    assert all(is_sane_caption(node["caption"]) for node in json.loads(graph_file.read_text())["nodes"])


def test_an_empty_map_says_whether_perception_found_nothing_or_objects_were_seen_too_rarely():
    from backend.ingest.capture_reader import CaptureReadStats
    from backend.pipeline import MapResult

    nothing = MapResult([], 12, CaptureReadStats(), {}, Path("run"))
    assert "perception found nothing to map in 12 frames" in nothing.empty_hint(5)
    rare = MapResult([], 2, CaptureReadStats(), {}, Path("run"), rarely_seen=4, min_observations=3)
    assert rare.empty_hint(5).startswith("no object was kept: 2 frames were mapped (at --ingest.frame-stride 5)")
    assert "each of the 4 objects" in rare.empty_hint(5) and "fewer than 3" in rare.empty_hint(5)
    kept = MapResult([object()], 2, CaptureReadStats(), {}, Path("run"), rarely_seen=4, min_observations=3)
    assert kept.empty_hint(5) == ""

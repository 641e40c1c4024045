"""The CPU default pipeline on the team's real 7-Scenes kitchen frames: reproducible builds,
detector-named crops and abstaining nodes (issue: real frames first).

Needs ../shared (the frames and the YOLOX-Nano file); skips with a reason where it is absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.cli import main as rag3dsg
from backend.ingest.posed_frame import PosedFrame
from backend.mapping.downsample import SampleConfig
from backend.mapping.local_objects import LocalExtractionConfig, extract_local_objects
from backend.mapping.objects import MapObject
from backend.perception.depth_segments import DetectorSegmenter, DetectorSegmenterConfig
from backend.models import ModelsConfig
from backend.pipeline import BuildConfig, build_graph
from backend.semantics.caption_rules import RuleCaptionMerger
from backend.semantics.detector_captioner import DetectorCaptioner, DetectorCaptionerConfig, RuleBackgroundJudge
from backend.semantics.factory import SemanticProviders
from backend.types import UNNAMED_CAPTION
from backend.semantics.stage import SemanticsConfig, crop_queries, describe_object
from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from tests.doubles.hash_text_encoder import HashTextEncoder


@pytest.fixture(scope="module")
def kitchen_capture(tmp_path_factory) -> Path:
    from tests.conftest import team_shared_dir

    shared = team_shared_dir()
    if not (shared / "data" / "7scenes-redkitchen").is_dir():
        pytest.skip(f"team data folder not found at {shared} (set RAG3DSG_TEAM_SHARED to its location)")
    capture = tmp_path_factory.mktemp("kitchen") / "capture"
    assert rag3dsg(["convert", "7scenes", str(shared / "data" / "7scenes-redkitchen"), "--out", str(capture)]) == 0
    return capture


def kitchen_build_config(capture: Path, out: Path, team_shared: Path, **ingest) -> BuildConfig:
    config = BuildConfig(capture=capture, out=out)
    model = str(team_shared / "models" / "yolox_nano.onnx")
    config.models.yolox_onnx = model  # one knob: the segmenter and the captioner both ask the registry
    for key, value in ingest.items():
        setattr(config.ingest, key, value)
    return config


def graph_without_run_paths(path: Path) -> str:
    graph = json.loads(path.read_text(encoding="utf-8"))
    graph["provenance"]["config"].pop("out")
    return json.dumps(graph, sort_keys=True)


@pytest.mark.slow  # converts the real kitchen and builds it twice, about 20 s
def test_two_builds_of_the_same_real_capture_give_the_same_graph(kitchen_capture, team_shared, tmp_path):
    graphs = []
    for run in ("a", "b"):
        config = kitchen_build_config(kitchen_capture, tmp_path / run, team_shared, frame_stride=10)
        config.viz.enabled = False
        build_graph(config)
        graphs.append(graph_without_run_paths(tmp_path / run / "graph.json"))
    assert graphs[0] == graphs[1]
    assert len(json.loads(graphs[0])["nodes"]) >= 5
    # What perception and local extraction left out is counted, by reason, in metrics.json.
    skipped = json.loads((tmp_path / "a" / "metrics.json").read_text(encoding="utf-8"))["skipped"]
    assert skipped and all(isinstance(n, int) and n > 0 for n in skipped.values()), skipped


@pytest.mark.slow
def test_twenty_builds_of_the_real_capture_with_twenty_plane_seeds_never_raise(kitchen_capture, team_shared, tmp_path):
    """The support-plane cut crashed 2 builds in 3 on real frames (a degenerate RANSAC plane).
    Builds are deterministic now, so the same build twenty times would draw the same planes:
    each build here draws others (seed 0..19) over the whole capture at the default stride."""
    for seed in range(20):
        config = kitchen_build_config(kitchen_capture, tmp_path / f"run{seed}", team_shared)
        config.viz.enabled = False
        config.perception.segmenter.refine.support.seed = seed
        captions = {n.caption for n in build_graph(config).graph.nodes}
        assert {"dining table", "chair", "cup"} <= captions, (seed, captions)


@pytest.mark.slow  # two builds of the real kitchen, about 25 s
def test_on_the_real_kitchen_nothing_is_on_a_chair_once_the_table_top_goes_back_to_the_table(
        kitchen_capture, team_shared, tmp_path):
    """The chairs pushed under the table: their boxes cover the strip of table top in front of
    their backs, and exclusive masks gave that strip to the smaller mask, the chair's. Control:
    with the step off, a chair node holds table top and a cup or a book is "on" it."""
    def chair_supports(enabled: bool) -> list[str]:
        config = kitchen_build_config(kitchen_capture, tmp_path / f"run-{enabled}", team_shared)
        config.viz.enabled = False
        config.perception.segmenter.supporter_surfaces.enabled = enabled
        graph = build_graph(config).graph
        caption = {n.id: n.caption for n in graph.nodes}
        assert sum(c == "chair" for c in caption.values()) >= 2 and "dining table" in caption.values()
        return [f"{caption[e.source]} on chair {e.target}" for e in graph.edges
                if e.relation == "on" and caption[e.target] == "chair"]

    assert chair_supports(False), "the control found nothing on a chair: the test no longer tests the step"
    assert chair_supports(True) == []


@pytest.mark.slow  # two builds of the real kitchen, about 25 s
def test_on_the_real_kitchen_the_mug_beside_the_papers_is_on_the_table_not_on_the_papers(
        kitchen_capture, team_shared, tmp_path):
    """The mug at the table's left end stands beside the stack of papers (frames 0 and 110): the
    papers' cloud runs out onto the table around the mug, at the table's level, and pairwise the
    mug rested on both. Rule 6 (backend/edges/settle.py) keeps it on the table. Control: with the
    rule off, something is "on" a book."""
    def on_books(settle: bool) -> list[str]:
        config = kitchen_build_config(kitchen_capture, tmp_path / f"run-{settle}", team_shared)
        config.viz.enabled = False
        config.relations.settle_layers = settle
        graph = build_graph(config).graph
        caption = {n.id: n.caption for n in graph.nodes}
        tables = {i for i, c in caption.items() if c == "dining table"}
        cups_on_table = [e.source for e in graph.edges if e.relation == "on" and e.target in tables
                         and caption[e.source] == "cup"]
        assert len(cups_on_table) == 2, (settle, graph.edges)
        return [f"{caption[e.source]} {e.source} on book {e.target}" for e in graph.edges
                if e.relation == "on" and caption[e.target] == "book"]

    assert on_books(False), "the control found nothing on a book: the test no longer tests the rule"
    assert on_books(True) == []


def frame_zero(team_shared: Path) -> PosedFrame:
    """7-Scenes frame 0 as the pipeline sees it (identity pose: the test reads crops, not the map)."""
    folder = team_shared / "data" / "7scenes-redkitchen"
    rgb = cv2.imread(str(folder / "frame-000000.color.jpg"))[:, :, ::-1].copy()
    depth = cv2.imread(str(folder / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
    depth[depth >= 65535] = 0
    intrinsics = CameraIntrinsics(width=640, height=480, fx=585.0, fy=585.0, cx=320.0, cy=240.0)
    return PosedFrame(0, 0, rgb, depth / 1000.0, intrinsics, Pose.identity())


def frame_zero_objects(team_shared: Path, rgbd_segments: bool = False) -> list[MapObject]:
    """Frame 0's segments (YOLOX-Nano boxes refined with depth, and with `rgbd_segments` the
    class-agnostic RGB-D segments) as one-view objects. Their embeddings are a fixed vector: the
    embedder is not under test here."""
    frame = frame_zero(team_shared)
    models = ModelsConfig(yolox_onnx=str(team_shared / "models" / "yolox_nano.onnx"))
    detections = DetectorSegmenter(DetectorSegmenterConfig(rgbd_segments=rgbd_segments), models=models).segment(frame)
    for d in detections:
        d.embedding = np.ones(8, np.float32) / np.sqrt(8)
    local = extract_local_objects(frame, detections, LocalExtractionConfig(), SampleConfig())
    return [MapObject(i, o.points, o.colors, o.embedding, crops=[o.crop]) for i, o in enumerate(local)]


def test_a_real_crop_detected_as_a_chair_is_captioned_chair(team_shared):
    objects = frame_zero_objects(team_shared)
    chairs = [o for o in objects if o.crops[0].label == "chair"]
    assert chairs, [o.crops[0].label for o in objects]
    models = ModelsConfig(yolox_onnx=str(team_shared / "models" / "yolox_nano.onnx"))
    captioner = DetectorCaptioner(DetectorCaptionerConfig(), models=models)
    again = DetectorCaptioner(DetectorCaptionerConfig(use_detector_label=False), detector=captioner.detector)
    for chair in chairs:
        query = crop_queries(chair, 1)[0]
        assert query.detector_label == "chair" and query.detector_score > 0.3
        assert captioner.caption(query) == "chair"
        # The old behaviour, for the record: YOLOX run again on the small crop.
        print(f"chair crop {query.rgb.shape[:2]}: re-detection inside the crop says {again.caption(query)!r}")


def test_a_real_node_whose_answers_all_abstain_is_not_object_with_reliability_one(team_shared):
    objects = [o for o in frame_zero_objects(team_shared, rgbd_segments=True) if o.crops[0].label is None]
    models = ModelsConfig(yolox_onnx=str(team_shared / "models" / "yolox_nano.onnx"))
    providers = SemanticProviders(DetectorCaptioner(DetectorCaptionerConfig(), models=models), RuleBackgroundJudge(),
                                  RuleCaptionMerger())
    abstaining = 0
    for obj in objects:
        result = describe_object(obj, providers, SemanticsConfig(), HashTextEncoder())
        assert result.final_caption != "object"
        if all(c == "unknown" for c in result.crop_captions) and result.reshot_caption == "unknown":
            abstaining += 1
            assert result.final_caption == UNNAMED_CAPTION and result.reliability == 0.0
    assert abstaining >= 1, "no class-agnostic segment of frame 0 had every answer abstain"


@pytest.mark.slow  # a short conversion and two small builds, about 15 s
def test_a_capture_too_short_for_the_stride_says_why_its_graph_is_empty_and_the_advice_works(
        team_shared, tmp_path, capsys):
    """The kitchen's last 10 frames at the default stride (5) map 2 frames, and every object needs 3
    observations: the graph is empty, and the build says why and what to change. At stride 1 the
    same frames give nodes, and no such line."""
    capture = tmp_path / "capture"
    assert rag3dsg(["convert", "7scenes", str(team_shared / "data" / "7scenes-redkitchen"), "--skip-frames", "190",
                    "--max-frames", "10", "--out", str(capture)]) == 0
    model = ["--models.yolox-onnx", str(team_shared / "models" / "yolox_nano.onnx"), "--viz.no-enabled"]
    capsys.readouterr()
    assert rag3dsg(["build", str(capture), "--out", str(tmp_path / "stride5"), *model]) == 0
    said = capsys.readouterr()
    assert "graph.json (0 nodes" in said.out
    assert "no object was kept: 2 frames were mapped (at --ingest.frame-stride 5)" in said.err
    assert "fewer than 3 of them" in said.err
    metrics = json.loads((tmp_path / "stride5" / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["rarely_seen"]["dropped"] > 0 and metrics["rarely_seen"]["min_observations"] == 3
    assert rag3dsg(["build", str(capture), "--out", str(tmp_path / "stride1"), "--ingest.frame-stride", "1", *model]) == 0
    said = capsys.readouterr()
    assert "graph.json (0 nodes" not in said.out and "no object was kept" not in said.err


@pytest.mark.slow  # a conversion of 60 frames, a live run and an offline build, about 15 s
def test_rag3dsg_live_on_real_frames_keeps_the_stream_and_builds_the_offline_graph(team_shared, tmp_path):
    """Real frames through the streaming path: the agent's streamer (a test double publishing the
    converted kitchen's file as the agent does, a tenth of it lost on the way and backfilled)
    feeds `rag3dsg live` with the CPU defaults; the received capture is the file, message for
    message, and its graph is the offline build's."""
    import threading

    from backend.graph.scene_graph import SceneGraph
    from tests.capture_compare import mcap_library_messages
    from tests.test_stream_backend import ROBOT, AgentDouble
    from tests.zenoh_util import free_tcp_port, listening

    capture = tmp_path / "capture"
    assert rag3dsg(["convert", "7scenes", str(team_shared / "data" / "7scenes-redkitchen"), "--max-frames", "60",
                    "--out", str(capture)]) == 0
    model = ["--models.yolox-onnx", str(team_shared / "models" / "yolox_nano.onnx"), "--viz.no-enabled"]
    port = free_tcp_port()
    agent = AgentDouble(capture, listening(port))
    n = len(agent.messages)
    codes: list[int] = []
    run = tmp_path / "live"
    args = ["live", "--robot", ROBOT, "--out", str(run), "--source.zenoh.mode", "peer",
            "--source.zenoh.connect", f"tcp/127.0.0.1:{port}", "--source.zenoh.no-multicast-scouting",
            "--source.reorder-window-s", "0.1", "--source.start-timeout-s", "30", "--progress-every-s", "1", *model]
    thread = threading.Thread(target=lambda: codes.append(rag3dsg(args)), daemon=True)
    thread.start()
    try:
        agent.wait_for_subscriber()
        agent.publish(range(n), skip=set(range(5, n, 10)))
        agent.end()
        thread.join(180)
    finally:
        agent.close()
    assert codes == [0]
    assert mcap_library_messages(run / "capture") == agent.messages
    stream = json.loads((run / "stream.json").read_text(encoding="utf-8"))
    assert stream["complete"] and stream["received_backfill"] > 0 and stream["lost"] == []
    from shared.capture.info import capture_info

    received = capture_info(run / "capture").received  # the kept capture says it is the robot's whole capture
    assert received is not None and received.complete and received.capture_id == int(stream["capture"], 16)
    assert rag3dsg(["build", str(capture), "--out", str(tmp_path / "offline"), *model]) == 0
    live, offline = SceneGraph.load(run / "graph.json"), SceneGraph.load(tmp_path / "offline" / "graph.json")
    assert {"dining table", "chair"} <= {n.caption for n in live.nodes}
    assert live.nodes == offline.nodes and live.edges == offline.edges

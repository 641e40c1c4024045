"""The build's Rerun recording, read back: the graph as graph.json has it, relations named on
the edges, background and `near` apart, the review on the `object` timeline, and levels that
decide how much goes in (backend/viz/)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import pytest

from backend.pipeline import BuildConfig, MapConfig, build_graph, build_map
from shared.errors import ConfigError
from shared.sim.pipeline import SimConfig
from tests.sim_util import record_sim_capture, simulated_build


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("review")
    return record_sim_capture(SimConfig(scene="office", seed=7, seconds=3.0, out=root / "sim"), root)


def read_recording(path: Path) -> dict[str, list]:
    """entity path -> its chunks' (is_static, timelines, record batch)."""
    from rerun.chunk import RrdReader

    chunks = defaultdict(list)
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        chunks[str(chunk.entity_path)].append((chunk.is_static, set(chunk.timeline_names), chunk.to_record_batch()))
    return chunks


def column(chunks: list, name: str) -> list:
    values = []
    for _, _, batch in chunks:
        if name in batch.schema.names:
            values += [v for row in batch.column(name).to_pylist() if row is not None for v in row]
    return values


@pytest.fixture(scope="module")
def review_build(capture, tmp_path_factory):
    config = simulated_build(BuildConfig(capture=capture, out=tmp_path_factory.mktemp("run") / "build"), frame_stride=2)
    config.viz.enabled = True
    config.viz.depth_every = 3
    result = build_graph(config)
    return result, read_recording(result.out / "graph.rrd")


@pytest.mark.slow  # a whole small build (about 30 s); .ci/run runs the slow lane too
def test_every_node_is_its_own_entity_labelled_with_its_final_caption(review_build):
    result, rec = review_build
    graph = json.loads((result.out / "graph.json").read_text())
    assert graph["nodes"] and any(n["is_background"] for n in graph["nodes"])
    for node in graph["nodes"]:
        entity = f"/world/graph/{'background' if node['is_background'] else 'nodes'}/{node['id']}"
        assert column(rec[entity], "Boxes3D:labels") == [f"{node['id']}: {node['caption']}"], entity
        assert all(static for static, _, _ in rec[entity])  # the finished map shows on every timeline
        assert rec[f"{entity}/points"], entity
        if not node["is_background"]:
            assert column(rec[entity], "Boxes3D:show_labels") == [True]
    # nothing left of the mapping-time placeholders ("26: object 26") or of short-lived objects
    assert not any(e.startswith(("/world/objects", "/mapping")) for e in rec)


@pytest.mark.slow  # a whole small build (about 30 s); .ci/run runs the slow lane too
def test_edges_carry_their_relation_and_near_lives_apart(review_build):
    result, rec = review_build
    graph = json.loads((result.out / "graph.json").read_text())
    by_relation = defaultdict(int)
    for edge in graph["edges"]:
        by_relation[edge["relation"]] += 1
    assert by_relation, "the small office build has no edges to check"
    for relation, count in by_relation.items():
        entity = "/world/graph/near" if relation == "near" else f"/world/graph/edges/{relation.replace(' ', '_')}"
        assert column(rec[entity], "Arrows3D:labels") == [relation] * count, entity


@pytest.mark.slow  # a whole small build (about 30 s); .ci/run runs the slow lane too
def test_the_review_walks_the_objects_on_its_own_timeline(review_build):
    result, rec = review_build
    steps = len(result.graph.nodes)
    for entity in ("/review/captions", "/review/crop", "/world/review/highlight"):
        assert all("object" in timelines for _, timelines, _ in rec[entity]), entity
    cards = column(rec["/review/captions"], "TextDocument:text")
    assert len(cards) == steps
    first = result.semantics[0]
    assert f"before RAG (consensus): **{first.consensus_caption}**" in cards[0]
    assert f"after RAG (final): **{first.final_caption}**" in cards[0] and "why:" in cards[0]
    assert column(rec["/review/reliability"], "Scalars:scalars") == pytest.approx([s.reliability for s in result.semantics])
    highlight = column(rec["/world/review/highlight"], "Boxes3D:labels")
    assert highlight == [f"reviewing {n.id}: {n.caption}" for n in result.graph.nodes]


@pytest.mark.slow  # a whole small build (about 30 s); .ci/run runs the slow lane too
def test_review_level_logs_colour_every_frame_and_encoded_depth_at_its_stride(review_build):
    result, rec = review_build
    frames = result.map.frames
    assert len(column(rec["/world/camera/image/rgb"], "EncodedImage:blob")) == frames
    depth = column(rec["/world/camera/image/depth"], "EncodedDepthImage:blob")
    assert len(depth) == -(-frames // 3)  # every 3rd processed frame, the first included
    assert column(rec["/world/camera/image/depth"], "EncodedDepthImage:media_type")[0] == "image/png"
    assert len(column(rec["/world/trajectory"], "LineStrips3D:strips")) == 1  # the path, logged once


def test_depth_png_keeps_millimetres():
    import cv2
    import numpy as np

    from backend.viz.rerun_log import depth_png

    depth = np.array([[0.0, 1.2346], [np.nan, 7.5]], dtype=np.float32)
    back = cv2.imdecode(np.frombuffer(depth_png(depth), np.uint8), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint16 and back.tolist() == [[0, 1235], [0, 7500]]  # rounded to the millimetre; NaN is no depth


@pytest.mark.slow  # two small maps, 10 s
@pytest.mark.parametrize("level", ["summary", "debug"])
def test_the_level_decides_what_goes_in(capture, tmp_path, level):
    config = simulated_build(MapConfig(capture=capture, out=tmp_path / "map"), frame_stride=4)
    config.viz.enabled, config.viz.level, config.viz.debug_objects_every = True, level, 2
    result = build_map(config)
    rec = read_recording(result.out / "map.rrd")
    objects = {e for e in rec if e.startswith("/world/map/") and not e.endswith("/box")}
    assert objects == {f"/world/map/{o.id}" for o in result.objects}
    if level == "summary":
        assert not any(e.startswith("/world/camera") for e in rec)
        assert not any(e.startswith("/mapping") for e in rec)
    else:
        assert len(column(rec["/world/camera/image/depth"], "EncodedDepthImage:blob")) == result.frames
        assert any(e.startswith("/mapping/objects/") for e in rec)


def test_a_bad_level_is_refused():
    from backend.viz.rerun_log import VizConfig

    with pytest.raises(ConfigError, match="level"):
        VizConfig(level="everything")


def test_a_review_tile_keeps_the_crop_pixels_and_its_aspect():
    import numpy as np

    from backend.viz.rerun_graph import review_tile

    crop = np.zeros((20, 10, 3), np.uint8)
    crop[:, :5] = (255, 0, 0)
    tile = review_tile(crop, side=40)
    assert tile.shape == (40, 40, 3)
    assert (tile[:, :10] == 32).all() and (tile[:, 30:] == 32).all()  # letterboxed left and right
    assert (tile[:, 10:20] == (255, 0, 0)).all() and (tile[:, 20:30] == 0).all()  # each pixel now 2 x 2


def test_the_review_says_whether_rag_changed_the_caption_or_only_its_words():
    """On the real kitchen the TV's consensus was "television" and RAG answered "tv": the review
    said "caption changed" for the same thing."""
    from backend.graph.scene_graph import Node
    from backend.semantics.stage import ObjectSemantics
    from backend.viz.rerun_graph import caption_card

    anchor = Node(id=1, caption="chair", tag="chair", reliability=1.0, is_background=False, rag_anchor=None,
                  center=[0.0, 0.0, 0.0], extent=[1.0, 1.0, 1.0], n_points=10, n_observations=3)
    cards = {}
    for final in ("television", "tv", "chair"):
        item = ObjectSemantics(object_id=25, crop_queries=[], crop_captions=["tv"], consensus_caption="television",
                               reliability=0.75, rag_anchor=1, final_caption=final, caption_rule="rag")
        cards[final] = caption_card(item, anchor, {1: anchor})
    assert cards["television"].endswith("node 1 (chair) as context; caption kept")
    assert cards["tv"].endswith("; the same thing in other words")
    assert cards["chair"].endswith("; caption changed")

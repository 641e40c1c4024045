"""Simulated providers on tiny instance images with known ids, handed to them through the
simulation's side channel (SimulationTruth), keyed by the frame's stamp."""

from __future__ import annotations

import numpy as np
import pytest

from backend.ingest.posed_frame import PosedFrame
from backend.perception.factory import PerceptionConfig, make_embedder, make_segmenter
from backend.providers import BuildContext
from backend.simulated.configs import SimulatedEmbedderConfig, SimulatedSegmenterConfig
from backend.simulated.perception import SimulatedEmbedder, SimulatedSegmenter, category_vector, touching_pairs
from backend.simulated.truth import SimulationTruth, instance_votes
from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from shared.sim.world import Room, World, WorldObject


def _world():
    def obj(i, cat, structural=False):
        return WorldObject(id=i, category=cat, synonyms=[], center=[0, 0, 0], extent=[1, 1, 1], yaw=0.0, structural=structural)

    return World(scene="office", seed=0, room=Room(size=[4, 4, 3]),
                 objects=[obj(1, "wall", True), obj(2, "chair"), obj(3, "chair"), obj(4, "mug")])


def _instance():
    """40 x 60: wall (1) everywhere, chairs 2 and 3 touching side by side, mug 4 alone, a hole (0)."""
    inst = np.ones((40, 60), np.uint16)
    inst[10:30, 5:20] = 2
    inst[10:30, 20:35] = 3
    inst[15:20, 45:50] = 4
    inst[0:2, 0:2] = 0
    return inst


def _truth(world=None, frames=range(400)):
    """The side channel with `_instance()` as the instance image of the frames at stamps `frames`."""
    truth = SimulationTruth(world or _world())
    for index in frames:
        truth.add_instance(index, _instance())
    return truth


def _frame(index=0):
    """Frame `index`, stamped `index` ns."""
    return PosedFrame(index, index, np.zeros((40, 60, 3), np.uint8), np.ones((40, 60), np.float32),
                      CameraIntrinsics(width=60, height=40), Pose.identity())


def _votes(detection):
    return instance_votes(_instance(), detection.mask)


def test_noise_off_gives_exact_masks():
    frame = _frame()
    exact = SimulatedSegmenterConfig(confidence_half_px=0, truncated_confidence_scale=1.0, confidence_sigma=0.0)
    dets = SimulatedSegmenter(_truth(frames=[0]), exact).segment(frame)
    assert len(dets) == 4
    for d in dets:
        (gid,) = _votes(d)
        np.testing.assert_array_equal(d.mask, _instance() == gid)
        assert d.confidence == pytest.approx(0.95) and d.label is None and d.source == "simulated"
    mug = next(d for d in dets if 4 in _votes(d))
    assert mug.box_xyxy == (45, 15, 50, 20) and _votes(mug) == {4: 25}


def test_confidence_follows_how_much_of_the_object_is_visible():
    """Without noise: area / (area + half) times the maximum, and a mask touching the border is
    scaled by the truncation factor, so a detector ranks a big, whole view first."""
    cfg = SimulatedSegmenterConfig(confidence_mean=0.9, confidence_half_px=300, truncated_confidence_scale=0.5,
                                   confidence_sigma=0.0)
    dets = SimulatedSegmenter(_truth(frames=[0]), cfg).segment(_frame())
    by_id = {next(iter(_votes(d))): d.confidence for d in dets}
    assert by_id[2] == pytest.approx(0.9 * 300 / 600) and by_id[3] == pytest.approx(0.9 * 300 / 600)
    assert by_id[4] == pytest.approx(0.9 * 25 / 325)
    wall_area = int((_instance() == 1).sum())
    assert by_id[1] == pytest.approx(0.9 * wall_area / (wall_area + 300) * 0.5)  # the wall touches the border
    assert by_id[2] > by_id[4]


def test_labels_structural_and_small_objects():
    cfg = SimulatedSegmenterConfig(with_labels=True, include_structural=False, min_pixels=30)
    dets = SimulatedSegmenter(_truth(frames=[0]), cfg).segment(_frame())
    assert sorted(d.label for d in dets) == ["chair", "chair"]  # wall left out, 25-px mug missed


def test_touching_pairs():
    assert touching_pairs(_instance(), {2, 3, 4}) == [(2, 3)]
    assert touching_pairs(_instance(), {1, 2, 3, 4}) == [(1, 2), (1, 3), (1, 4), (2, 3)]


def test_split_and_merge_rates_and_determinism():
    cfg = SimulatedSegmenterConfig(seed=3, split_prob=0.3, merge_prob=0.4, include_structural=False)
    seg = SimulatedSegmenter(_truth(), cfg)
    n = 400
    merges = splits = 0
    for i in range(n):
        dets = seg.segment(_frame(i))
        merged = any(set(_votes(d)) == {2, 3} for d in dets)
        merges += merged
        groups = 2 if merged else 3
        splits += len(dets) - groups
        for d in dets:
            assert d.mask.any()
    assert merges / n == pytest.approx(0.4, abs=0.07)
    # Each group (2 or 3 per frame) is split with probability 0.3.
    groups_total = 3 * n - merges
    assert splits / groups_total == pytest.approx(0.3, abs=0.05)
    a = [d.mask for d in seg.segment(_frame(7))]
    b = [d.mask for d in SimulatedSegmenter(_truth(frames=[7]), cfg).segment(_frame(7))]
    assert len(a) == len(b) and all((x == y).all() for x, y in zip(a, b))


def test_jitter_and_confidence_noise():
    cfg = SimulatedSegmenterConfig(seed=1, jitter_px=2, confidence_sigma=0.1, include_structural=False)
    seg = SimulatedSegmenter(_truth(), cfg)
    changed = 0
    confidences = []
    for i in range(50):
        for d in seg.segment(_frame(i)):
            votes = _votes(d)
            gid = max(votes, key=votes.get)
            changed += not np.array_equal(d.mask, _instance() == gid)
            confidences.append(d.confidence)
    assert changed > 50  # 4 of 5 radii change a mask
    assert 0.0 <= min(confidences) and max(confidences) <= 1.0 and np.std(confidences) > 0.03


def test_refuses_frames_the_simulation_has_no_instance_image_of():
    frame = _frame(5)
    with pytest.raises(ValueError, match="synthetic world"):
        SimulatedSegmenter(_truth(frames=[0])).segment(frame)
    with pytest.raises(ValueError, match="synthetic world"):
        SimulatedEmbedder(_truth(frames=[0])).embed(frame, [])


def test_embedder_categories_and_noise():
    truth = _truth(frames=[0, 1])
    frame = _frame()
    seg = SimulatedSegmenter(truth)
    emb = SimulatedEmbedder(truth, SimulatedEmbedderConfig(seed=0, dim=256, instance_sigma=0.3, observation_sigma=0.2))
    dets = seg.segment(frame)
    emb.embed(frame, dets)
    by_id = {max(_votes(d), key=_votes(d).get): d.embedding for d in dets}
    assert set(by_id) == {1, 2, 3, 4}
    for f in by_id.values():
        assert f.dtype == np.float32 and np.linalg.norm(f) == pytest.approx(1.0, abs=1e-6)
    chair = category_vector("chair", 256)
    assert by_id[2] @ chair > 0.85 and by_id[3] @ chair > 0.85  # 1 / sqrt(1 + 0.3^2 + 0.2^2) = 0.94
    assert by_id[2] @ by_id[3] > 0.75 and abs(by_id[2] @ by_id[4]) < 0.3
    # Same seed same bytes; another frame gets fresh observation noise.
    again = seg.segment(frame)
    SimulatedEmbedder(truth, emb.config).embed(frame, again)
    assert [d.embedding.tobytes() for d in again] == [d.embedding.tobytes() for d in dets]
    later = seg.segment(_frame(1))
    emb.embed(_frame(1), later)
    assert not np.array_equal(later[1].embedding, dets[1].embedding)


def test_factory_builds_simulated_providers():
    cfg = PerceptionConfig(segmenter=SimulatedSegmenterConfig(), embedder=SimulatedEmbedderConfig())
    assert isinstance(make_segmenter(cfg, BuildContext(simulation=_truth(frames=[]))), SimulatedSegmenter)
    assert isinstance(make_embedder(cfg, BuildContext(simulation=_truth(frames=[]))), SimulatedEmbedder)
    for make in (make_segmenter, make_embedder):
        with pytest.raises(ValueError, match="synthetic world"):
            make(cfg)  # a real capture: no side channel

"""Algorithm 1 fusion, the fixed-voxel baseline and map maintenance on tiny hand-built clouds."""

from __future__ import annotations

import numpy as np
import pytest

from backend.mapping.baseline import FixedVoxelConfig
from backend.mapping.downsample import SampleConfig, downsample
from backend.mapping.fusion import FusionConfig, ObjectMap, make_object_map, nn_ratio
from backend.mapping.maintenance import (
    MaintenanceConfig,
    MapMaintainer,
    denoise_objects,
    merge_overlapping_objects,
)
from backend.mapping.objects import Crop, LocalObject, SegmentRef

E1 = np.array([1.0, 0.0, 0.0])
E2 = np.array([0.0, 1.0, 0.0])


def cos_embedding(c: float) -> np.ndarray:
    """A unit vector whose cosine with E1 is c."""
    return np.array([c, np.sqrt(1 - c * c), 0.0])


def grid(nx: int, ny: int, step: float = 0.01, x0: int = 0, z: float = 0.0) -> np.ndarray:
    """A planar nx x ny grid at z, starting at column x0 (in steps)."""
    xs, ys = np.meshgrid((x0 + np.arange(nx)) * step, np.arange(ny) * step, indexing="ij")
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)


def local(points, embedding=E1, confidence=0.5, frame=0, label=None, segment=0) -> LocalObject:
    """A local object of frame `frame` (stamped frame * 1000 ns), segment number `segment` of that frame."""
    points = np.asarray(points, dtype=float)
    crop = Crop(frame, frame * 1000, (0, 0, 1, 1), confidence, np.array([0.0, 0.0, 1.0]))
    emb = np.asarray(embedding, dtype=np.float32)
    return LocalObject(points, np.zeros((len(points), 3), np.float32), emb / np.linalg.norm(emb), crop,
                       SegmentRef(frame * 1000, segment), label)


def box_faces(size: float, step: float, faces: list[str]) -> np.ndarray:
    """Grid points on the named faces ("+x", "+y", "+z") of the cube [0, size]^3."""
    n = round(size / step) + 1
    a, b = np.meshgrid(np.linspace(0, size, n), np.linspace(0, size, n), indexing="ij")
    a, b, s = a.ravel(), b.ravel(), np.full(a.size, size)
    layouts = {"+x": (s, a, b), "+y": (a, s, b), "+z": (a, b, s)}
    return np.vstack([np.stack(layouts[f], axis=1) for f in faces])


def dyn(points: np.ndarray) -> np.ndarray:
    return downsample(points, None, SampleConfig())[0]


# --- dnnratio -----------------------------------------------------------------------------------
def test_nn_radius_is_the_mean_of_both_dynamic_voxels() -> None:
    m = ObjectMap()
    small, large = grid(5, 5), grid(40, 30, x0=100)
    m.integrate([local(small), local(large, E2)], 0)
    d_small = np.linalg.norm(small.max(0) - small.min(0))
    d_large = np.linalg.norm(large.max(0) - large.min(0))
    assert m.nn_radius(0, 1) == pytest.approx(0.01 * (np.sqrt(d_small) + np.sqrt(d_large)) / 2, rel=1e-12)


def test_nn_ratio_identical_shifted_and_half_overlapping() -> None:
    cloud = grid(10, 10)
    delta_nn = 0.01 * np.sqrt(np.linalg.norm(cloud.max(0) - cloud.min(0)))  # both clouds the same size
    assert delta_nn < 0.004
    assert nn_ratio(cloud, cloud, delta_nn) == 1.0
    assert nn_ratio(cloud, cloud + [0, 0, 1.5 * delta_nn], delta_nn) == 0.0
    assert nn_ratio(cloud, cloud + [0, 0, 0.5 * delta_nn], delta_nn) == 1.0
    # Columns 5..9 coincide with the other cloud's columns 5..14; columns 0..4 are >= 1 cm away.
    assert nn_ratio(cloud, grid(10, 10, x0=5), delta_nn) == 0.5


@pytest.mark.parametrize("overlap_columns, expected_objects", [(5, 1), (4, 2)])
def test_geometry_only_fusion_thresholds_the_exact_ratio(overlap_columns: int, expected_objects: int) -> None:
    m = ObjectMap(FusionConfig(use_semantic=False))
    m.integrate([local(grid(10, 10, x0=10 - overlap_columns))], 0)
    m.integrate([local(grid(10, 10))], 1)  # theta = theta_spa = overlap_columns / 10 against 0.45
    assert len(m) == expected_objects


# --- Algorithm 1 ------------------------------------------------------------------------------------
def test_two_views_of_one_box_fuse_into_one_object() -> None:
    view_a = dyn(box_faces(0.3, 0.005, ["+x", "+z"]))
    view_b = dyn(box_faces(0.3, 0.005, ["+y", "+z"]))
    m = ObjectMap()
    assert m.integrate([local(view_a, frame=0)], 0) == [0]
    assert m.integrate([local(view_b, frame=1)], 1) == [0]
    assert len(m) == 1
    obj = m.objects[0]
    assert obj.n_observations == 2 and (obj.first_frame, obj.last_frame) == (0, 1)
    union = np.vstack([view_a, view_b])
    np.testing.assert_allclose(obj.points, downsample(union, None, SampleConfig())[0])
    voxel = SampleConfig().voxel_size(union)
    np.testing.assert_allclose(obj.bbox()[0], union.min(0), atol=voxel)
    np.testing.assert_allclose(obj.bbox()[1], union.max(0), atol=voxel)
    for axis in range(3):  # all three faces survive the re-downsampling
        assert np.count_nonzero(np.abs(obj.points[:, axis] - 0.3) < voxel) > 100
    assert len(obj.points) < len(union)


def test_two_nearby_distinct_boxes_stay_two() -> None:
    box = dyn(box_faces(0.3, 0.005, ["+x", "+y", "+z"]))
    m = ObjectMap()
    m.integrate([local(box, E1)], 0)
    m.integrate([local(box + [0.4, 0, 0], E2)], 1)  # 10 cm gap between the boxes
    assert len(m) == 2
    assert m.stats.nn_tests == 0  # the box prefilter skipped the far object


def test_literal_algorithm1_merges_far_objects_on_semantics_alone() -> None:
    # theta_sem = 0.5 for orthogonal embeddings already exceeds delta_sim = 0.45.
    m = ObjectMap(FusionConfig(require_overlap=False))
    m.integrate([local(grid(10, 10), E1)], 0)
    m.integrate([local(grid(10, 10) + [5.0, 0, 0], E2)], 1)
    assert len(m) == 1


@pytest.mark.parametrize("cosine, expected_objects", [(-0.72, 2), (-0.68, 1)])
def test_threshold_just_below_and_above_delta_sim(cosine: float, expected_objects: int) -> None:
    # Three columns of ten coincide: theta_spa = 0.3, theta = 0.3 + cos / 2 + 0.5 = 0.44 or 0.46.
    m = ObjectMap()
    m.integrate([local(grid(10, 10, x0=7), E1)], 0)
    m.integrate([local(grid(10, 10), cos_embedding(cosine))], 1)
    assert len(m) == expected_objects


def test_embedding_is_averaged_by_observation_count_and_bookkeeping_accumulates() -> None:
    m = ObjectMap(FusionConfig(top_k_crops=2, keep_detector_labels_apart=False))
    cloud = grid(10, 10)
    for frame, (conf, label) in enumerate([(0.5, "cup"), (0.9, "mug"), (0.7, "cup")]):
        m.integrate([local(cloud, E1, conf, frame, label, segment=2)], frame)
    m.integrate([local(cloud, E2, 0.1, 3, None, segment=5)], 3)
    obj = m.get(0)
    assert len(m) == 1 and obj.n_observations == 4
    np.testing.assert_allclose(obj.embedding, np.array([3, 1, 0]) / np.sqrt(10), atol=1e-6)
    assert [c.confidence for c in obj.crops] == [0.9, 0.7]
    assert obj.labels == {"cup": 2, "mug": 1}
    assert obj.segments == [(0, 2), (1000, 2), (2000, 2), (3000, 5)]  # what it was fused from, in order
    assert (obj.first_frame, obj.last_frame) == (0, 3)


def test_labelled_and_unlabelled_local_objects_each_join_only_their_own_kind() -> None:
    table, mug = grid(30, 30), grid(10, 10, x0=10)  # the mug's points lie on the table's
    m = ObjectMap()
    m.integrate([local(table, label="dining table")], 0)
    assert m.integrate([local(mug, label="cup")], 1) == [1]  # a different label: a new object
    assert m.integrate([local(mug, label="cup")], 2) == [1]  # its own label: merges
    assert m.integrate([local(mug)], 3) == [2]  # an unlabelled segment joins no labelled object
    assert m.integrate([local(mug)], 4) == [2]  # but the unlabelled one it made
    unlabelled = ObjectMap()
    unlabelled.integrate([local(table)], 0)
    assert unlabelled.integrate([local(mug, label="cup")], 1) == [1]  # a labelled one joins no unlabelled object
    literal = ObjectMap(FusionConfig(keep_detector_labels_apart=False))
    literal.integrate([local(table, label="dining table")], 0)
    assert literal.integrate([local(mug, label="cup")], 1) == [0]
    assert literal.integrate([local(mug)], 2) == [0]


def test_segments_of_one_frame_do_not_merge_with_each_other_by_default() -> None:
    cloud = grid(10, 10)
    assert ObjectMap().integrate([local(cloud), local(cloud)], 0) == [0, 1]
    assert ObjectMap(FusionConfig(match_objects_created_this_frame=True)).integrate([local(cloud), local(cloud)], 0) == [0, 0]


def test_kdtree_is_cached_until_the_object_changes() -> None:
    m = ObjectMap()
    m.integrate([local(grid(10, 10)), local(grid(10, 10, x0=100), E2)], 0)
    tree_0, tree_1 = m.geometry(0).kdtree(), m.geometry(1).kdtree()
    m.integrate([local(grid(10, 10, x0=2))], 1)  # merges into object 0 only
    assert m.geometry(1).kdtree() is tree_1
    assert m.geometry(0).kdtree() is not tree_0


def test_bad_local_objects_are_rejected() -> None:
    m = ObjectMap()
    with pytest.raises(ValueError, match="non-empty"):
        m.integrate([local(np.zeros((0, 3)))], 0)
    m.integrate([local(grid(3, 3))], 0)
    bad = local(grid(3, 3))
    bad.embedding = np.ones(5, np.float32)
    with pytest.raises(ValueError, match="5 dims"):
        m.integrate([bad], 1)
    with pytest.raises(ValueError, match="method"):
        FusionConfig(method="voxel")  # type: ignore[arg-type]


# --- the ConceptGraphs baseline ---------------------------------------------------------------------
def test_baseline_sums_raw_cosine_and_overlap_against_1_2() -> None:
    cloud = grid(10, 10, step=0.03)
    for cosine, dynamic_count, fixed_count in [(0.1, 1, 2), (0.3, 1, 1)]:
        counts = []
        for method in ("dynamic", "fixed_voxel"):
            m = make_object_map(FusionConfig(method=method))
            m.integrate([local(cloud, E1)], 0)
            m.integrate([local(cloud, cos_embedding(cosine))], 1)  # overlap 1: score 1 + cosine
            counts.append(len(m))
        assert counts == [dynamic_count, fixed_count]


def test_baseline_thins_small_objects_and_uses_a_fixed_radius() -> None:
    cup_top = grid(41, 41, step=0.002)  # an 8 x 8 cm face sampled every 2 mm
    dynamic, fixed = FusionConfig(), FusionConfig(method="fixed_voxel", fixed_voxel=FixedVoxelConfig(voxel_m=0.025))
    assert fixed.sample_config().voxel_size(cup_top) == 0.025
    assert dynamic.sample_config().voxel_size(cup_top) == pytest.approx(0.01 * np.sqrt(0.08 * np.sqrt(2)))
    fine = downsample(cup_top, None, dynamic.sample_config())[0]
    coarse = downsample(cup_top, None, fixed.sample_config())[0]
    assert len(coarse) <= 25
    assert len(fine) >= 400
    # A second view 1 cm above: within the baseline's 2.5 cm radius, beyond the dynamic ~3.4 mm one.
    counts = []
    for config, cloud in ((dynamic, fine), (fixed, coarse)):
        m = make_object_map(config)
        m.integrate([local(cloud)], 0)
        m.integrate([local(cloud + [0, 0, 0.01])], 1)
        counts.append(len(m))
    assert counts == [2, 1]


# --- maintenance ---------------------------------------------------------------------------------
@pytest.mark.parametrize("cosine, expected_objects", [(1.0, 1), (0.5, 2)])
def test_overlapping_fragments_merge_when_alike(cosine: float, expected_objects: int) -> None:
    m = ObjectMap()
    # Same frame, so fusion keeps them apart; 15 of fragment A's 20 columns lie on B (0.75 > 0.7).
    m.integrate([local(grid(20, 10), E1), local(grid(20, 10, x0=5), cos_embedding(cosine))], 0)
    assert len(m) == 2
    merges = merge_overlapping_objects(m, MaintenanceConfig())
    assert len(m) == expected_objects and len(merges) == 2 - expected_objects
    if expected_objects == 1:
        obj = m.objects[0]
        assert obj.n_observations == 2
        assert obj.bbox()[1][0] == pytest.approx(0.24, abs=0.01)


def test_rarely_seen_objects_are_dropped_only_at_the_end() -> None:
    m = ObjectMap()
    maintainer = MapMaintainer(MaintenanceConfig(interval_frames=1, min_observations=2))
    m.integrate([local(grid(10, 10)), local(grid(10, 10, x0=100), E2)], 0)
    m.integrate([local(grid(10, 10))], 1)  # object 0 seen twice, object 1 once
    assert maintainer.after_frame(m).dropped == [] and len(m) == 2
    report = maintainer.finish(m)
    assert report.dropped == [1] and [o.id for o in m.objects] == [0]


def test_denoising_removes_a_far_outlier_cluster() -> None:
    plane = grid(20, 20)
    blob = grid(3, 2, x0=0, z=1.0)  # six points one metre above the plane
    m = ObjectMap()
    m.integrate([local(np.vstack([plane, blob]))], 0)
    assert denoise_objects(m, MaintenanceConfig()) == [0]
    obj = m.get(0)
    assert len(obj.points) == len(plane) and obj.points[:, 2].max() == 0.0
    assert denoise_objects(m, MaintenanceConfig()) == []  # nothing left to remove


# --- candidate gate and point caps ---------------------------------------------------------------
def test_an_object_touching_another_at_one_edge_stays_separate() -> None:
    # A 20 x 10 grid sharing one of its 20 columns with a 20 x 10 support: theta_spa = 0.05 (the
    # nn radius, ~4.7 mm, is below the 1 cm spacing) and theta = 0.5 + 0.05 > delta_sim for
    # orthogonal embeddings, but 0.05 < min_overlap_ratio.
    support, thin = grid(20, 10), grid(20, 10, x0=19)
    assert nn_ratio(thin, support, 0.0047) == pytest.approx(0.05)
    m = ObjectMap()
    m.integrate([local(support, E1)], 0)
    m.integrate([local(thin, E2)], 1)
    assert len(m) == 2
    literal_gate = ObjectMap(FusionConfig(min_overlap_ratio=0.0))
    literal_gate.integrate([local(support, E1)], 0)
    literal_gate.integrate([local(thin, E2)], 1)
    assert len(literal_gate) == 1


def test_a_part_flush_with_a_larger_neighbour_stays_separate() -> None:
    # A drawer front sharing 3 of its 20 columns with the panel around it: theta_spa = 0.15, below
    # the gate of 0.2 that ConceptGraphs' sim_sum (overlap + cosine > 1.2) implies; 5 shared
    # columns (0.25) merge it. Similar embeddings (cosine 0.6): semantics alone cannot keep them apart.
    panel = grid(20, 10)
    for shared, expected in ((3, 2), (5, 1)):
        drawer = grid(20, 10, x0=20 - shared)
        assert nn_ratio(drawer, panel, 0.0047) == pytest.approx(shared / 20)
        m = ObjectMap()
        m.integrate([local(panel, E1)], 0)
        m.integrate([local(drawer, cos_embedding(0.6))], 1)
        assert len(m) == expected, shared


def test_global_clouds_are_capped_by_a_seeded_subset() -> None:
    cloud = grid(100, 100)  # 1 x 1 m at 1 cm spacing; the dynamic voxel (~1.2 cm) keeps ~6900 points
    m = ObjectMap(FusionConfig(max_points_per_object=1000))
    m.integrate([local(cloud)], 0)
    m.integrate([local(cloud + [0.0, 0.0, 0.001])], 1)
    obj = m.get(0)
    assert len(m) == 1 and len(obj.points) == 1000
    again = ObjectMap(FusionConfig(max_points_per_object=1000))
    again.integrate([local(cloud)], 0)
    again.integrate([local(cloud + [0.0, 0.0, 0.001])], 1)
    np.testing.assert_array_equal(again.get(0).points, obj.points)
    with pytest.raises(ValueError, match="min_overlap_ratio"):
        FusionConfig(min_overlap_ratio=1.5)


def test_min_observations_follow_the_processed_frame_rate() -> None:
    maintainer = MapMaintainer(MaintenanceConfig(min_observations=3, min_observed_s=1.0))
    assert maintainer.min_observations() == 3
    assert maintainer.min_observations(frames_per_s=6.0) == 6  # stride 5 of 30 Hz
    assert maintainer.min_observations(frames_per_s=2.0) == 3  # stride 15: the count still applies
    assert MapMaintainer(MaintenanceConfig(min_observations=1)).min_observations(frames_per_s=6.0) == 1
    m = ObjectMap()
    for frame in range(5):
        m.integrate([local(grid(10, 10), E1, frame=frame)] + ([local(grid(10, 10, x0=50), E2, frame=frame)] if frame == 0 else []), frame)
    m.integrate([local(grid(10, 10), E1, frame=5)], 5)
    assert sorted(o.n_observations for o in m.objects) == [1, 6]
    report = maintainer.finish(m, frames_per_s=6.0)
    assert report.dropped == [1] and len(m) == 1
    with pytest.raises(ValueError, match="frames_per_s"):
        maintainer.min_observations(frames_per_s=0.0)

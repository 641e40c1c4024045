"""Merging drift copies on hand-built clouds: a box seen on two passes, the second displaced."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from backend.mapping.drift_copies import DriftMergeConfig, merge_drift_copies, translation_offset
from backend.mapping.fusion import ObjectMap
from backend.mapping.maintenance import MaintenanceConfig, MapMaintainer
from backend.mapping.objects import Crop, LocalObject, SegmentRef

E1 = np.array([1.0, 0.0, 0.0])
E2 = np.array([0.0, 1.0, 0.0])


def box_surface(size: tuple[float, float, float], step: float = 0.01) -> np.ndarray:
    """Grid points on the five visible faces (all but the bottom) of the box [0, size]."""
    sx, sy, sz = size
    faces = []
    xs, ys, zs = (np.arange(0, s + 1e-9, step) for s in size)
    for x0 in (0.0, sx):
        y, z = np.meshgrid(ys, zs, indexing="ij")
        faces.append(np.stack([np.full(y.size, x0), y.ravel(), z.ravel()], axis=1))
    for y0 in (0.0, sy):
        x, z = np.meshgrid(xs, zs, indexing="ij")
        faces.append(np.stack([x.ravel(), np.full(x.size, y0), z.ravel()], axis=1))
    x, y = np.meshgrid(xs, ys, indexing="ij")
    faces.append(np.stack([x.ravel(), y.ravel(), np.full(x.size, sz)], axis=1))
    return np.unique(np.vstack(faces).round(6), axis=0)


def observe(m: ObjectMap, points: np.ndarray, frames: range, embedding=E1) -> int:
    """Fuse the same cloud once per frame of `frames`; returns the object's id."""
    ids = set()
    for frame in frames:
        crop = Crop(frame, frame * 1000, (0, 0, 1, 1), 0.5, np.array([0.0, 0.0, 1.0]))
        emb = np.asarray(embedding, dtype=np.float32)
        local = LocalObject(points, np.zeros((len(points), 3), np.float32), emb / np.linalg.norm(emb), crop,
                            SegmentRef(frame * 1000, 0))
        ids.update(m.integrate([local], frame))
    assert len(ids) == 1
    return ids.pop()


BOX = box_surface((0.3, 0.2, 0.25))
DRIFT = np.array([0.11, 0.04, -0.01])


def two_passes(second=BOX + DRIFT, second_frames=range(50, 55), embedding=E1) -> tuple[ObjectMap, int, int]:
    m = ObjectMap()
    first = observe(m, BOX, range(0, 5))
    later = observe(m, second, second_frames, embedding)
    assert first != later and len(m) == 2  # 11 cm apart: fusion and the 5 cm overlap merge keep two
    return m, first, later


def test_translation_offset_recovers_a_known_shift():
    offset = translation_offset(BOX + DRIFT, cKDTree(BOX), BOX, max_offset_m=0.2)
    # Point-to-point ICP on 1 cm grids settles within about a grid step of the truth.
    np.testing.assert_allclose(offset, -DRIFT, atol=0.012)
    clipped = translation_offset(BOX + DRIFT, cKDTree(BOX), BOX, max_offset_m=0.05)
    assert np.linalg.norm(clipped) <= 0.05 + 1e-9


def test_a_box_seen_again_11_cm_off_is_merged_where_the_first_pass_put_it():
    m, first, later = two_passes()
    assert merge_drift_copies(m, DriftMergeConfig()) == [(first, later)]
    assert len(m) == 1
    obj = m.get(first)
    lo, hi = obj.points.min(axis=0), obj.points.max(axis=0)
    np.testing.assert_allclose(lo, [0.0, 0.0, 0.0], atol=0.01)  # not smeared over both places
    np.testing.assert_allclose(hi, [0.3, 0.2, 0.25], atol=0.01)
    assert (obj.first_frame, obj.last_frame, obj.n_observations) == (0, 54, 10)


def test_copies_fused_from_overlapping_frames_are_two_objects():
    m, _, _ = two_passes(second_frames=range(3, 8))
    assert merge_drift_copies(m, DriftMergeConfig()) == [] and len(m) == 2


def test_a_different_shape_a_different_look_or_a_far_copy_is_not_merged():
    taller = box_surface((0.3, 0.2, 0.6)) + DRIFT  # the z extent ratio 0.42 < 0.5
    assert merge_drift_copies(two_passes(second=taller)[0], DriftMergeConfig()) == []
    assert merge_drift_copies(two_passes(embedding=E2)[0], DriftMergeConfig()) == []
    far = BOX + np.array([0.35, 0.0, 0.0])  # beyond max_offset_m
    assert merge_drift_copies(two_passes(second=far)[0], DriftMergeConfig()) == []
    assert merge_drift_copies(two_passes()[0], DriftMergeConfig(enabled=False)) == []


def test_maintenance_merges_drift_copies_only_when_the_map_is_finished():
    m, first, later = two_passes()
    maintainer = MapMaintainer(MaintenanceConfig(interval_frames=1, min_observations=1))
    assert maintainer.after_frame(m).drift_merged == [] and len(m) == 2
    assert maintainer.finish(m).drift_merged == [(first, later)] and len(m) == 1


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="max_offset_m"):
        DriftMergeConfig(max_offset_m=0.0)
    with pytest.raises(ValueError, match="min_cosine"):
        DriftMergeConfig(min_cosine=1.5)

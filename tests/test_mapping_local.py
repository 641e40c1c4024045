"""Local extraction on hand-built posed frames: a plane at a known depth, seen by a known camera."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.ingest.posed_frame import PosedFrame
from backend.mapping.downsample import SampleConfig
from backend.mapping.local_objects import LocalExtractionConfig, extract_local_objects
from backend.perception.base import Detection
from shared.camera import CameraIntrinsics
from shared.se3 import Pose

K = CameraIntrinsics(width=80, height=60, fx=100.0, fy=100.0, cx=39.5, cy=29.5)
# Camera looking along map +x (optical z -> map x, optical x -> map -y, optical y -> map -z), 1 m up.
POSE = Pose(Rotation.from_matrix([[0, 0, 1], [-1, 0, 0], [0, -1, 0]]), [0.5, 0.2, 1.0])
PLANE_DEPTH = 2.0  # pixels are 2 cm apart on the plane, coarser than its ~1 cm dynamic voxel


def frame(depth: np.ndarray) -> PosedFrame:
    rgb = np.zeros((K.height, K.width, 3), np.uint8)
    rgb[..., 0] = np.arange(K.width, dtype=np.uint8)[None, :]
    return PosedFrame(3, 3_000_000, rgb, depth.astype(np.float32), K, POSE)


def detection(mask: np.ndarray, confidence: float = 0.8) -> Detection:
    vs, us = np.nonzero(mask)
    box = (int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1)
    return Detection(mask, box, confidence, label="panel", embedding=np.array([3.0, 4.0], np.float32))


def rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    mask = np.zeros((K.height, K.width), bool)
    mask[y0:y1, x0:x1] = True
    return mask


def analytic_points(mask: np.ndarray, depth: float) -> np.ndarray:
    vs, us = np.nonzero(mask)
    optical = np.stack([(us - K.cx) / K.fx * depth, (vs - K.cy) / K.fy * depth, np.full(len(us), depth)], axis=1)
    return optical @ POSE.rotation.as_matrix().T + POSE.translation


def sort_rows(points: np.ndarray) -> np.ndarray:
    return points[np.lexsort(points.T[::-1])]


PLAIN = LocalExtractionConfig(mask_erosion_px=0, outlier_method="none", crop_padding_px=2)


def test_plane_points_land_at_their_analytic_map_positions() -> None:
    mask = rect(20, 10, 50, 40)
    objects = extract_local_objects(frame(np.full((K.height, K.width), PLANE_DEPTH)), [detection(mask)], PLAIN, SampleConfig())
    assert len(objects) == 1
    obj = objects[0]
    expected = analytic_points(mask, PLANE_DEPTH)
    assert obj.points.shape == expected.shape
    np.testing.assert_allclose(sort_rows(obj.points), sort_rows(expected), atol=1e-9)
    np.testing.assert_allclose(obj.points[:, 0], POSE.translation[0] + PLANE_DEPTH)  # the plane x = 2.5 m
    np.testing.assert_allclose(obj.embedding, [0.6, 0.8], atol=1e-7)
    assert obj.label == "panel" and obj.segment == (3_000_000, 0)  # the frame's stamp, its first segment
    assert obj.colors.dtype == np.float32 and obj.colors[:, 0].max() == pytest.approx(49 / 255)


def test_invalid_and_out_of_range_depth_is_excluded() -> None:
    depth = np.full((K.height, K.width), PLANE_DEPTH)
    depth[12, 22] = 0.0
    depth[13, 23] = np.nan
    depth[14, 24] = 9.0  # beyond max_depth_m = 5
    depth[15, 25] = 0.05  # nearer than min_depth_m = 0.1
    mask = rect(20, 10, 50, 40)
    obj = extract_local_objects(frame(depth), [detection(mask)], PLAIN, SampleConfig())[0]
    kept = mask & (depth == PLANE_DEPTH)
    assert len(obj.points) == 900 - 4
    np.testing.assert_allclose(sort_rows(obj.points), sort_rows(analytic_points(kept, PLANE_DEPTH)), atol=1e-9)


def test_erosion_trims_the_mask_border() -> None:
    config = LocalExtractionConfig(mask_erosion_px=1, outlier_method="none")
    obj = extract_local_objects(frame(np.full((K.height, K.width), PLANE_DEPTH)), [detection(rect(20, 10, 30, 20))], config, SampleConfig())[0]
    assert len(obj.points) == 8 * 8


def blob_frame() -> PosedFrame:
    depth = np.full((K.height, K.width), PLANE_DEPTH)
    depth[30:34, 44:50] = 3.5  # 24 mask pixels lie on a surface 1.5 m behind the plane
    return frame(depth)


def test_a_bled_background_blob_is_removed_by_the_largest_cluster() -> None:
    config = LocalExtractionConfig(mask_erosion_px=0, outlier_method="dbscan")
    obj = extract_local_objects(blob_frame(), [detection(rect(20, 10, 50, 40))], config, SampleConfig())[0]
    np.testing.assert_allclose(obj.points[:, 0], POSE.translation[0] + PLANE_DEPTH)
    assert len(obj.points) == 900 - 24


def test_density_filters_treat_the_same_blob_differently() -> None:
    """Why DBSCAN is the default: a radius filter keeps a blob that is dense in itself."""
    on_plane = POSE.translation[0] + PLANE_DEPTH
    stat = LocalExtractionConfig(mask_erosion_px=0, outlier_method="statistical")
    obj = extract_local_objects(blob_frame(), [detection(rect(20, 10, 50, 40))], stat, SampleConfig())[0]
    assert np.allclose(obj.points[:, 0], on_plane) and len(obj.points) <= 900 - 24
    radius = LocalExtractionConfig(mask_erosion_px=0, outlier_method="radius")
    obj = extract_local_objects(blob_frame(), [detection(rect(20, 10, 50, 40))], radius, SampleConfig())[0]
    assert np.count_nonzero(obj.points[:, 0] > on_plane + 1.0) > 0


def test_crop_has_box_confidence_pixels_and_view_direction() -> None:
    mask = rect(25, 15, 55, 45)  # centred on the principal point (39.5, 29.5)
    obj = extract_local_objects(frame(np.full((K.height, K.width), PLANE_DEPTH)), [detection(mask, 0.66)], PLAIN, SampleConfig())[0]
    crop = obj.crop
    assert (crop.frame_index, crop.stamp_ns, crop.confidence) == (3, 3_000_000, pytest.approx(0.66))
    assert crop.box_xyxy == (23, 13, 57, 47)
    assert crop.image.shape == (34, 34, 3) and crop.mask.shape == (34, 34) and crop.mask.sum() == 900
    expected = analytic_points(mask, PLANE_DEPTH).mean(axis=0) - POSE.translation
    np.testing.assert_allclose(crop.view_direction, expected / np.linalg.norm(expected), atol=1e-9)
    # The camera looks straight at the mask's centre: along map +x.
    np.testing.assert_allclose(crop.view_direction, [1.0, 0.0, 0.0], atol=1e-9)


def test_crop_box_is_clamped_and_pixels_optional() -> None:
    config = LocalExtractionConfig(mask_erosion_px=0, outlier_method="none", keep_crop_pixels=False, crop_padding_px=10)
    obj = extract_local_objects(frame(np.full((K.height, K.width), PLANE_DEPTH)), [detection(rect(0, 0, 10, 10))], config, SampleConfig())[0]
    assert obj.crop.box_xyxy == (0, 0, 20, 20) and obj.crop.image is None and obj.crop.mask is None


def test_small_or_depthless_segments_are_skipped() -> None:
    depth = np.full((K.height, K.width), PLANE_DEPTH)
    depth[:, 60:] = 0.0
    dets = [detection(rect(0, 0, 3, 3)), detection(rect(60, 0, 80, 20)), detection(rect(20, 20, 30, 30))]
    objects = extract_local_objects(frame(depth), dets, PLAIN, SampleConfig())
    assert len(objects) == 1 and len(objects[0].points) == 100
    # Skipped, not raised, and counted by reason.
    from collections import Counter

    skipped = Counter()
    extract_local_objects(frame(depth), dets, PLAIN, SampleConfig(), skipped)
    assert skipped == {"segment with too few pixels of usable depth": 2}


def test_downsampling_uses_the_objects_dynamic_voxel() -> None:
    near = np.full((K.height, K.width), 0.3)  # pixels 3 mm apart, voxel ~ 0.01 * sqrt(0.13) = 3.6 mm
    obj = extract_local_objects(frame(near), [detection(rect(0, 0, 80, 60))], PLAIN, SampleConfig(delta_sample=0.03))[0]
    assert len(obj.points) < 80 * 60 / 4  # a ~1.1 cm voxel holds at least a 3 x 3 pixel block
    fixed = extract_local_objects(frame(near), [detection(rect(0, 0, 80, 60))], PLAIN, SampleConfig(fixed_voxel_m=0.05))[0]
    assert len(fixed.points) <= 6 * 5  # a 0.24 x 0.18 m patch spans at most 6 x 5 cells of 5 cm


def test_bad_detections_are_rejected() -> None:
    f = frame(np.full((K.height, K.width), PLANE_DEPTH))
    det = detection(rect(20, 10, 50, 40))
    det.embedding = None
    with pytest.raises(ValueError, match="no embedding"):
        extract_local_objects(f, [det], PLAIN, SampleConfig())
    det = detection(rect(20, 10, 50, 40))
    det.mask = det.mask[:, :40]
    with pytest.raises(ValueError, match="mask is"):
        extract_local_objects(f, [det], PLAIN, SampleConfig())
    with pytest.raises(ValueError, match="min_depth_m"):
        LocalExtractionConfig(min_depth_m=3.0, max_depth_m=2.0)


def test_large_masks_are_sampled_on_a_regular_pixel_grid() -> None:
    mask = rect(0, 0, 80, 60)  # 4800 pixels
    depth = np.full((K.height, K.width), PLANE_DEPTH)
    config = LocalExtractionConfig(mask_erosion_px=0, outlier_method="none", max_mask_pixels=1200)
    obj = extract_local_objects(frame(depth), [detection(mask)], config, SampleConfig())[0]
    # step ceil(sqrt(4800 / 1200)) = 2: every second row and column, exactly the analytic points there
    every_other = np.zeros_like(mask)
    every_other[::2, ::2] = True
    np.testing.assert_allclose(sort_rows(obj.points), sort_rows(analytic_points(every_other, PLANE_DEPTH)), atol=1e-9)
    unlimited = LocalExtractionConfig(mask_erosion_px=0, outlier_method="none", max_mask_pixels=0)
    assert len(extract_local_objects(frame(depth), [detection(mask)], unlimited, SampleConfig())[0].points) == 4800

"""YOLOX-Nano decoding, loading and the depth-based refinement / RGB-D segments."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import cv2
import numpy as np
import pytest

from backend import models
from backend.ingest.posed_frame import PosedFrame
from backend.models import ModelsConfig
from backend.perception import yolox
from backend.perception.mask_overlaps import make_masks_exclusive
from backend.perception.support_plane import SupportPlaneConfig
from backend.perception.depth_segments import (
    segment_extent,
    DepthRefineConfig,
    DetectorSegmenter,
    DetectorSegmenterConfig,
    EdgeConfig,
    RgbdSegmentConfig,

    depth_edges,
    dominant_depth_mode,
    refine_box,
    rgbd_segments,
)
from backend.perception.yolox import BoxDetection, YoloxConfig, YoloxDetector
from shared.camera import CameraIntrinsics
from shared.se3 import Pose

K = CameraIntrinsics(width=160, height=120, fx=150.0, fy=150.0, cx=79.5, cy=59.5)


def _frame(rgb, depth, intrinsics=K):
    return PosedFrame(index=0, stamp_ns=0, rgb=rgb, depth_m=depth.astype(np.float32), intrinsics=intrinsics,
                      T_map_camera=Pose.identity())


def _seven_scenes_frame(root):
    rgb = cv2.imread(str(root / "frame-000000.color.jpg"))[:, :, ::-1].copy()
    depth = cv2.imread(str(root / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
    depth[depth == 65535] = 0
    return _frame(rgb, depth / 1000.0, CameraIntrinsics(width=640, height=480, fx=585, fy=585, cx=320, cy=240))


def test_decode_hand_made_output():
    size = 416
    n = sum((size // s) ** 2 for s in yolox.STRIDES)
    raw = np.zeros((n, 85), dtype=np.float32)
    # Row for stride 16, grid cell (x=3, y=5): index 52*52 + 5*26 + 3.
    row = 52 * 52 + 5 * 26 + 3
    raw[row, :4] = [0.5, 0.25, np.log(2.0), np.log(3.0)]
    raw[row, 4] = 0.9
    raw[row, 5 + 56] = 0.8  # chair
    boxes, scores = yolox.decode_outputs(raw, size)
    cx, cy, w, h = (3 + 0.5) * 16, (5 + 0.25) * 16, 2.0 * 16, 3.0 * 16
    np.testing.assert_allclose(boxes[row], [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], rtol=1e-6)
    assert scores[row, 56] == pytest.approx(0.72)
    # Through postprocess with a letterbox scale of 0.5 (an 832-wide image): boxes double.
    dets = yolox.postprocess(raw, 0.5, (832, 832), YoloxConfig(score_threshold=0.5))
    assert len(dets) == 1 and dets[0].label == "chair"
    np.testing.assert_allclose(dets[0].box_xyxy, [2 * (cx - w / 2), 2 * (cy - h / 2), 2 * (cx + w / 2), 2 * (cy + h / 2)], rtol=1e-6)
    assert yolox.postprocess(raw, 0.5, (832, 832), YoloxConfig(score_threshold=0.5, ignore_classes=["chair"])) == []


def test_class_aware_nms():
    n = sum((416 // s) ** 2 for s in yolox.STRIDES)
    raw = np.zeros((n, 85), dtype=np.float32)
    for row, cls, obj in ((100, 41, 0.9), (101, 41, 0.8), (102, 56, 0.7)):  # two cups overlapping, a chair on them
        raw[row, :4] = [0.0, 0.0, np.log(4.0), np.log(4.0)]
        raw[row, 4], raw[row, 5 + cls] = obj, 1.0
    dets = yolox.postprocess(raw, 1.0, (416, 416), YoloxConfig())
    assert [(d.label, round(d.score, 2)) for d in dets] == [("cup", 0.9), ("chair", 0.7)]


def test_letterbox_pads_with_114_at_bottom_right():
    img = np.full((100, 200, 3), 7, np.uint8)
    canvas, scale = yolox.letterbox(img, 416)
    assert scale == pytest.approx(2.08)
    assert (canvas[:208, :416] == 7).all() and (canvas[208:] == 114).all()


def test_model_path_resolution(tmp_path, monkeypatch):
    monkeypatch.delenv(models.ENV_YOLOX_ONNX, raising=False)
    with pytest.raises(models.ModelNotFound, match="--models.yolox-onnx points to .*none.onnx"):
        models.yolox_onnx(ModelsConfig(yolox_onnx=str(tmp_path / "none.onnx")))
    env_file = tmp_path / "env.onnx"
    env_file.write_bytes(b"x")
    monkeypatch.setenv(models.ENV_YOLOX_ONNX, str(env_file))
    assert models.yolox_onnx(ModelsConfig()) == env_file
    monkeypatch.delenv(models.ENV_YOLOX_ONNX)
    # A verified file already in the cache is used without any download.
    payload = b"cached model"
    digest = hashlib.sha256(payload).hexdigest()
    cached = tmp_path / f"yolox_nano-{digest[:12]}.onnx"
    cached.write_bytes(payload)
    entry = replace(models.YOLOX_NANO, sha256=digest, url="http://127.0.0.1:9/yolox_nano.onnx")
    assert models.yolox_onnx(ModelsConfig(cache_dir=str(tmp_path)), entry) == cached
    # Nothing local and no download: one error naming both ways to give the file.
    with pytest.raises(models.ModelNotFound, match=r"set --models.yolox-onnx PATH or \$RAG3DSG_YOLOX_ONNX"):
        models.yolox_onnx(ModelsConfig(cache_dir=str(tmp_path / "empty")), entry)


def test_download_rejects_wrong_checksum(tmp_path):
    src = tmp_path / "served.onnx"
    src.write_bytes(b"not the model")
    dest = tmp_path / "cache" / "m.onnx"
    with pytest.raises(ValueError, match="sha256"):
        models.download_verified(src.as_uri(), "0" * 64, dest)
    assert not dest.exists() and list(dest.parent.iterdir()) == []
    good = models.download_verified(src.as_uri(), hashlib.sha256(b"not the model").hexdigest(), dest)
    assert good.read_bytes() == b"not the model"


def test_bad_config_values():
    with pytest.raises(ValueError, match="input_size"):
        YoloxConfig(input_size=400)
    with pytest.raises(ValueError, match="not COCO"):
        YoloxConfig(ignore_classes=["sofa bed"])
    with pytest.raises(ValueError, match="score_threshold"):
        YoloxConfig(score_threshold=1.5)


def test_yolox_on_7scenes_frame0(team_shared):
    model = team_shared / "models" / "yolox_nano.onnx"
    detector = YoloxDetector(models=ModelsConfig(yolox_onnx=str(model)))
    frame = _seven_scenes_frame(team_shared / "data" / "7scenes-redkitchen")
    dets = detector.detect(frame.rgb)
    best = {}
    for d in dets:
        best[d.label] = max(best.get(d.label, 0.0), d.score)
    for label, seen in (("dining table", 0.84), ("chair", 0.74), ("cup", 0.67)):
        assert best.get(label, 0.0) == pytest.approx(seen, abs=0.02), (label, best)
    cup = next(d for d in dets if d.label == "cup")
    x0, y0, x1, y1 = cup.box_xyxy  # the mug on the table, upper middle of the image
    assert 340 < (x0 + x1) / 2 < 430 and 150 < (y0 + y1) / 2 < 220

    segmenter = DetectorSegmenter(DetectorSegmenterConfig(rgbd_segments=True),
                                  detector=detector)
    segments = segmenter.segment(frame)
    labelled = {d.label for d in segments if d.label}
    assert {"dining table", "chair", "cup"} <= labelled
    cup_det = next(d for d in segments if d.label == "cup")
    # The refined mask stays in the mug's box, at the mug's depth (nothing from the far wall).
    bx0, by0, bx1, by1 = cup_det.box_xyxy
    assert bx0 >= x0 - 1 and by0 >= y0 - 1 and bx1 <= x1 + 1 and by1 <= y1 + 1
    cup_depth = frame.depth_m[cup_det.mask]
    assert cup_det.mask.sum() > 300 and cup_depth.max() - cup_depth.min() < 0.3
    assert any(d.label is None and d.source == "rgbd-segments" for d in segments)
    # By default only the detector's objects: every segment is labelled.
    default = DetectorSegmenter(DetectorSegmenterConfig(), detector=detector)
    assert all(d.label for d in default.segment(frame))


def _box_before_wall():
    depth = np.full((120, 160), 3.0)
    depth[40:80, 60:100] = 1.5  # a 40 x 40 px box face 1.5 m away, wall at 3 m
    rgb = np.full((120, 160, 3), 200, np.uint8)
    return _frame(rgb, depth)


def _mug_on_table(radius=0.04, height=0.10):
    """Z-depth of a mug (a closed cylinder standing at the origin) on a table (the plane z = 0),
    seen from 0.6 m away and 0.5 m up; returns (depth, mug pixels, the world's up in the camera frame)."""
    eye, target = np.array([0.0, -0.6, 0.5]), np.array([0.0, 0.0, 0.05])
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward], axis=1)  # world from camera (x right, y down, z forward)
    u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1) @ R.T  # camera z = 1
    dx, dy, dz = rays[..., 0], rays[..., 1], rays[..., 2]
    t_table = np.where(dz < 0, -eye[2] / np.where(dz < 0, dz, -1.0), np.inf)
    a = dx ** 2 + dy ** 2
    b = 2 * (eye[0] * dx + eye[1] * dy)
    c = eye[0] ** 2 + eye[1] ** 2 - radius ** 2
    disc = b ** 2 - 4 * a * c
    t_side = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    z_side = eye[2] + t_side * dz
    t_side = np.where((z_side >= 0) & (z_side <= height), t_side, np.inf)
    t_top = (height - eye[2]) / np.where(dz != 0, dz, 1e-12)
    x_top, y_top = eye[0] + t_top * dx, eye[1] + t_top * dy
    t_top = np.where((t_top > 0) & (x_top ** 2 + y_top ** 2 <= radius ** 2), t_top, np.inf)
    t_mug = np.minimum(t_side, t_top)
    depth = np.minimum(t_mug, t_table)
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    return depth, t_mug <= t_table, R.T @ np.array([0.0, 0.0, 1.0])


def test_refinement_keeps_the_box_not_the_wall():
    frame = _box_before_wall()
    edges = depth_edges(frame.depth_m, EdgeConfig(), K)
    mask = refine_box(frame.depth_m, edges, (50, 30, 110, 90), K, DepthRefineConfig())
    truth = frame.depth_m == 1.5
    assert mask is not None
    assert not (mask & ~truth).any()  # no wall pixel
    # The box's own border pixels sit on the depth edge; everything inside is kept.
    assert mask[41:79, 61:99].all()


def test_refinement_cuts_the_table_out_of_a_mug_mask():
    depth, mug, up = _mug_on_table()
    edges = depth_edges(depth, EdgeConfig(), K)
    ys, xs = np.nonzero(mug)
    box = (xs.min() - 6, ys.min() - 6, xs.max() + 7, ys.max() + 7)  # a detector's loose box
    uncut = refine_box(depth, edges, box, K, DepthRefineConfig(), up=None)
    # No depth jump at the base and no trusted normals on so small an object: the table joins in.
    assert (uncut & ~mug).sum() > (uncut & mug).sum()
    mask = refine_box(depth, edges, box, K, DepthRefineConfig(), up)
    assert not (mask & ~mug).any()
    assert (mask & mug).sum() >= 0.7 * mug.sum()  # what is lost is the rim within the plane's tolerance
    # The table is the only level plane: with "up" along the camera's axis nothing qualifies.
    sideways = refine_box(depth, edges, box, K, DepthRefineConfig(), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_array_equal(sideways, uncut)


def test_support_cut_leaves_an_object_that_is_itself_the_plane():
    depth, mug, up = _mug_on_table()
    edges = depth_edges(depth, EdgeConfig(), K)
    box = (20, 85, 50, 115)  # bare table, left of and in front of the mug
    assert not mug[85:115, 20:50].any()
    mask = refine_box(depth, edges, box, K, DepthRefineConfig(), up)
    uncut = refine_box(depth, edges, box, K, DepthRefineConfig(support=SupportPlaneConfig(enabled=False)), up)
    np.testing.assert_array_equal(mask, uncut)
    assert mask[85:115, 20:50].mean() > 0.8


def test_refinement_prefers_the_nearer_mode_and_gives_up_without_depth():
    frame = _box_before_wall()
    depth_edges(frame.depth_m, EdgeConfig(), K)  # must not fail on a frame with a wall behind the box
    lo, hi = dominant_depth_mode(np.array([1.5] * 40 + [3.0] * 60), 0.05, 0.5)
    assert lo <= 1.5 < hi
    lo, hi = dominant_depth_mode(np.array([1.5] * 10 + [3.0] * 60), 0.05, 0.5)
    assert lo <= 3.0 < hi
    empty = np.zeros_like(frame.depth_m)
    assert refine_box(empty, depth_edges(empty, EdgeConfig(), K), (50, 30, 110, 90), K, DepthRefineConfig()) is None


def _two_planes():
    """Left half a wall facing the camera at 2 m; right half a plane turning away, meeting it at x = 80."""
    u = np.arange(160, dtype=float)
    # Plane z = 2 + t * X with X = (u - cx) z / fx, continuous at u = 80: z = 2 / (1 - t (u - cx)/fx) shifted.
    t = 1.0  # a 45 degree crease
    x_rel = (u - 80.0) / K.fx
    z_right = 2.0 / (1.0 - t * x_rel)
    z = np.where(u < 80, 2.0, z_right)
    return _frame(np.full((120, 160, 3), 128, np.uint8), np.tile(z, (120, 1)))


def test_rgbd_segments_find_two_planes():
    frame = _two_planes()
    segs = rgbd_segments(frame, None, RgbdSegmentConfig(min_area_px=300, max_extent_m=0))
    assert len(segs) == 2
    left, right = sorted(segs, key=lambda d: d.box_xyxy[0])
    assert left.box_xyxy[2] <= 81 and right.box_xyxy[0] >= 79
    assert left.mask[:, :70].mean() > 0.8 and right.mask[:, 90:].mean() > 0.8
    assert left.label is None and right.label is None


def test_rgbd_segments_skip_claimed_pixels_and_detector_segmenter():
    frame = _box_before_wall()

    class OneBox:
        def detect(self, rgb):
            return [BoxDetection((50.0, 30.0, 110.0, 90.0), 0.9, yolox.COCO_CLASSES.index("suitcase"))]

    segmenter = DetectorSegmenter(DetectorSegmenterConfig(segments=RgbdSegmentConfig(min_area_px=100, max_extent_m=0),
                                                          rgbd_segments=True), detector=OneBox())
    dets = segmenter.segment(frame)
    assert dets[0].label == "suitcase" and dets[0].source == "yolox+depth"
    assert dets[0].box_xyxy[0] >= 60 and dets[0].box_xyxy[2] <= 100
    rest = dets[1:]
    assert len(rest) == 1 and rest[0].label is None  # the wall around the box
    assert not (rest[0].mask & dets[0].mask).any()
    assert rest[0].mask.sum() > 0.8 * (frame.depth_m == 3.0).sum()


def _screen_on_wall():
    """A 60 x 40 px screen 2.0 m away on a wall at 2.2 m, joined by a 4 px depth ramp (a bezel's
    slope): no step between neighbours is a depth edge, so only the depth band can part them."""
    u, v = np.meshgrid(np.arange(160, dtype=float), np.arange(120, dtype=float))
    outside = np.maximum(np.maximum(50 - u, u - 109), np.maximum(40 - v, v - 79)).clip(0, 4)  # px beyond the screen
    depth = 2.0 + 0.2 * outside / 4
    return _frame(np.full((120, 160, 3), 200, np.uint8), depth), outside == 0


@pytest.mark.parametrize("label, thin", [("tv", True), ("laptop", True), ("suitcase", False)])
def test_a_thin_class_keeps_its_surface_and_not_the_wall_it_hangs_on(label, thin):
    frame, screen = _screen_on_wall()

    class OneBox:
        def detect(self, rgb):
            return [BoxDetection((40.0, 30.0, 120.0, 90.0), 0.9, yolox.COCO_CLASSES.index(label))]

    refine = DepthRefineConfig(edges=EdgeConfig(normal_edge_deg=0.0), color_edge_lab=0.0)
    segmenter = DetectorSegmenter(DetectorSegmenterConfig(refine=refine), detector=OneBox())
    assert not depth_edges(frame.depth_m, refine.edges, K)[30:90, 40:120].any()
    (det,) = segmenter.segment(frame)
    wall_in_box = (~screen)[30:90, 40:120].sum()
    if thin:  # the screen, the ramp's first few cm, no wall
        assert det.mask[screen].all() and (det.mask & ~screen).sum() < 0.5 * wall_in_box
        assert (frame.depth_m[det.mask] <= 2.0 + refine.min_band_m + 1e-6).all()
    else:  # the default band (1.5 x the box's metric size) takes the wall too: the control
        assert det.mask[screen].all() and (det.mask & ~screen).sum() == wall_in_box


def test_exclusive_masks_give_shared_pixels_to_the_smaller_mask():
    table = np.zeros((40, 60), dtype=bool)
    table[10:40, :] = True
    mug = np.zeros_like(table)
    mug[5:20, 20:30] = True  # stands on the table: its lower part lies inside the table's mask
    boxes = [BoxDetection((0, 10, 60, 40), 0.8, 60), BoxDetection((20, 5, 30, 20), 0.6, 41)]
    (b_table, m_table), (b_mug, m_mug) = make_masks_exclusive([(boxes[0], table), (boxes[1], mug)], 0.3)
    assert b_table is boxes[0] and b_mug is boxes[1]  # input order kept
    assert (m_mug == mug).all()
    assert not (m_table & mug).any() and m_table.sum() == table.sum() - (table & mug).sum()
    # A mask that would keep less than the fraction (a box around the mug only) is dropped.
    around_mug = mug.copy()
    around_mug[5:21, 19:31] = True
    kept = make_masks_exclusive([(boxes[0], around_mug), (boxes[1], mug)], 0.3)
    assert [b for b, _ in kept] == [boxes[1]]


def test_missing_onnxruntime_message(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_ort(name, *args, **kwargs):
        if name == "onnxruntime":
            raise ImportError("No module named 'onnxruntime'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ort)
    with pytest.raises(ImportError, match=r"rag3dsg\[models\]"):
        YoloxDetector(models=ModelsConfig(yolox_onnx=__file__))


def test_rgbd_segments_wider_than_the_extent_limit_are_dropped():
    frame = _two_planes()
    kept = rgbd_segments(frame, None, RgbdSegmentConfig(min_area_px=300, max_extent_m=0))
    widths = sorted(segment_extent(frame, d.mask) for d in kept)
    assert len(widths) == 2 and widths[0] < widths[1]
    limit = (widths[0] + widths[1]) / 2
    narrow = rgbd_segments(frame, None, RgbdSegmentConfig(min_area_px=300, max_extent_m=limit))
    assert [segment_extent(frame, d.mask) for d in narrow] == [widths[0]]

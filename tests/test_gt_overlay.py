"""The 7-Scenes kitchen ground truth (schema) and the overlay tool's projection and visibility."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from backend.eval.gt_overlay import Box, box_pixel_rect, depth_points_in_box, dump_yaml, main, project_box_edges
from backend.ingest.posed_frame import PosedFrame
from backend.perception.yolox import COCO_CLASSES
from shared.camera import CameraIntrinsics
from shared.se3 import Pose

GT_FILE = Path(__file__).parent / "data" / "7scenes_redkitchen_gt.yaml"
RELATIONS = {"on", "in", "part of"}


def _frame(depth_m: np.ndarray, pose: Pose | None = None) -> PosedFrame:
    height, width = depth_m.shape
    intrinsics = CameraIntrinsics(width=width, height=height, fx=100.0, fy=100.0, cx=width / 2, cy=height / 2)
    return PosedFrame(index=0, stamp_ns=0, rgb=np.zeros((height, width, 3), np.uint8), depth_m=depth_m.astype(np.float32),
                      intrinsics=intrinsics, T_map_camera=pose or Pose.identity())


def test_gt_file_schema() -> None:
    data = yaml.safe_load(GT_FILE.read_text())
    assert data["format_version"] == 1
    assert "z up" in data["frame"]
    objects = data["objects"]
    ids = [o["id"] for o in objects]
    assert len(ids) == len(set(ids)) and min(ids) == 1
    for o in objects:
        where = f"object {o['id']} ({o['category']})"
        assert o["category"] == o["category"].lower() and o["category"].strip(), where
        assert isinstance(o["synonyms"], list), where
        assert o["coco"] is None or o["coco"] in COCO_CLASSES, where
        assert len(o["center"]) == 3 and len(o["extent"]) == 3, where
        assert all(e > 0 for e in o["extent"]), where
        assert isinstance(o["yaw"], float) and abs(o["yaw"]) <= np.pi, where
        assert isinstance(o["structural"], bool), where
        assert isinstance(o["frames_visible"], int) and o["frames_visible"] >= 0, where
        assert len(set(o["checked_in_frames"])) >= 3, where
    assert any(o["structural"] and o["category"] == "floor" for o in objects)
    for r in data["relations"]:
        assert r["relation"] in RELATIONS, r
        assert r["subject"] in ids and r["object"] in ids and r["subject"] != r["object"], r


def test_box_straight_ahead_projects_to_known_rectangle() -> None:
    # A 0.4 m wide, 0.2 m high, 0.2 m deep box 2 m ahead of an identity camera (optical frame:
    # x right, y down, z forward); fx = fy = 100, principal point (40, 30) on an 80 x 60 image.
    frame = _frame(np.zeros((60, 80)))
    box = Box(np.array([0.0, 0.0, 2.0]), np.array([0.4, 0.2, 0.2]))
    edges = project_box_edges(box, frame)
    assert len(edges) == 12
    uv = np.array([p for edge in edges for p in edge])
    # near face at z = 1.9: u = 40 +- 100 * 0.2 / 1.9, v = 30 +- 100 * 0.1 / 1.9
    np.testing.assert_allclose(uv.min(axis=0), [40 - 20 / 1.9, 30 - 10 / 1.9])
    np.testing.assert_allclose(uv.max(axis=0), [40 + 20 / 1.9, 30 + 10 / 1.9])
    assert box_pixel_rect(box, frame) == (29, 24, 52, 37)
    # behind the camera: nothing; partly behind: clipped, still drawn
    assert box_pixel_rect(Box(np.array([0.0, 0.0, -2.0]), box.extent), frame) is None
    assert project_box_edges(Box(np.array([0.0, 0.0, 0.0]), np.array([0.4, 0.2, 1.0])), frame)


def test_box_yaw_and_contains() -> None:
    box = Box(np.array([1.0, 0.0, 0.0]), np.array([2.0, 0.2, 0.2]), yaw=np.pi / 2)  # long along map y
    assert box.contains(np.array([[1.0, 0.9, 0.0]]))[0]
    assert not box.contains(np.array([[1.9, 0.0, 0.0]]))[0]
    assert box.contains(np.array([[1.12, 0.0, 0.0]]), margin_m=0.03)[0]
    np.testing.assert_allclose(np.sort(box.corners()[:, 1]), [-1.0] * 4 + [1.0] * 4, atol=1e-12)


def test_depth_points_in_box_counts_a_wall_patch() -> None:
    # A flat wall 2 m ahead fills the image; the box holds the wall patch 0.31 x 0.21 m wide:
    # at fx = 100, u in [32.25, 47.75] and v in [24.75, 35.25], so 15 x 11 pixels.
    depth = np.full((60, 80), 2.0)
    frame = _frame(depth)
    box = Box(np.array([0.0, 0.0, 2.0]), np.array([0.31, 0.21, 0.1]))
    assert depth_points_in_box(box, frame, margin_m=0.0) == 15 * 11
    assert depth_points_in_box(Box(np.array([0.0, 0.0, 2.5]), box.extent), frame, margin_m=0.0) == 0  # behind the wall
    assert depth_points_in_box(Box(np.array([0.0, 0.0, 2.5]), box.extent), frame, margin_m=0.5) > 0
    # the same wall seen from a camera moved 1 m back along its z axis: the patch is 3 m away
    moved = _frame(np.full((60, 80), 3.0), Pose(translation=np.array([0.0, 0.0, -1.0])))
    assert depth_points_in_box(box, moved, margin_m=0.0) == 11 * 7  # u in [34.8, 45.2], v in [26.5, 33.5]


def test_count_visible_rewrites_only_frames_visible(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import backend.eval.gt_overlay as tool

    data = {"format_version": 1, "method": "line one\nline two\n", "objects": [
        {"id": 1, "category": "box", "synonyms": [], "coco": None, "center": [0.0, 0.0, 2.0], "extent": [0.3, 0.2, 0.1],
         "yaw": 0.0, "structural": False, "frames_visible": 0, "checked_in_frames": [0, 1, 2]}], "relations": []}
    path = tmp_path / "gt.yaml"
    path.write_text(dump_yaml(data))
    frames = [_frame(np.full((60, 80), 2.0)) for _ in range(3)]
    monkeypatch.setattr(tool, "CaptureReader", lambda *args, **kwargs: iter(frames))
    assert main([str(tmp_path / "capture"), "--gt", str(path), "--out", str(tmp_path / "out"), "--frames",
                 "--count-visible", "--min-points", "100", "--margin", "0"]) == 0
    written = yaml.safe_load(path.read_text())
    data["objects"][0]["frames_visible"] = 3
    assert written == data


@pytest.mark.slow  # converts the real kitchen's checked frames, about 10 s
def test_gt_boxes_hold_depth_in_the_frames_they_were_checked_in(team_shared: Path, tmp_path: Path) -> None:
    """Each box was checked in frames where it holds >= 200 depth points (the file's `method`): on
    the capture `rag3dsg convert 7scenes` writes today, it still does in the checked frames."""
    from backend.cli import main as rag3dsg
    from backend.ingest.capture_reader import CaptureReader, CaptureReaderConfig

    capture = tmp_path / "capture"
    assert rag3dsg(["convert", "7scenes", str(team_shared / "data" / "7scenes-redkitchen"), "--out", str(capture)]) == 0
    objects = yaml.safe_load(GT_FILE.read_text())["objects"]
    wanted = {o["id"]: set(o["checked_in_frames"]) for o in objects}
    points: dict[int, list[int]] = {i: [] for i in wanted}
    for frame in CaptureReader(capture, CaptureReaderConfig(frame_stride=1)):
        for o in objects:
            if frame.index in wanted[o["id"]]:
                points[o["id"]].append(depth_points_in_box(Box.from_entry(o), frame))
    assert all(len(points[i]) == len(wanted[i]) for i in wanted)
    short = {i: n for i, n in points.items() if min(n) < 200}
    assert not short, short

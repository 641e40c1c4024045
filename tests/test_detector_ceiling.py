"""benchmarks/detector_ceiling.py: an object counts as named only where it is visible and a box
of its own COCO class, at or above the score, lies within its projected rectangle."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from backend.eval.ground_truth import GroundTruth
from backend.ingest.posed_frame import PosedFrame
from benchmarks.detector_ceiling import inside_share, measure, report
from shared.camera import CameraIntrinsics
from shared.se3 import Pose


class BoxesDouble:
    """A test double of a box detector: the same fixed boxes for every image."""

    def __init__(self, *boxes) -> None:
        self.boxes = [SimpleNamespace(box_xyxy=b, score=s, label=l) for b, s, l in boxes]

    def detect(self, rgb):
        return self.boxes


def scene() -> tuple[GroundTruth, PosedFrame]:
    # A 0.4 x 0.4 x 0.2 m mug box 2 m ahead of an identity camera (fx = 100, 80 x 60 image): its
    # near face projects to u 40 +- 10.5, v 30 +- 10.5; a flat wall of depth 2 m fills its rectangle.
    gt = GroundTruth.from_yaml_dict({"format_version": 1, "objects": [
        {"id": 1, "category": "mug", "synonyms": [], "coco": "cup", "center": [0.0, 0.0, 2.0],
         "extent": [0.4, 0.4, 0.2], "yaw": 0.0, "structural": False, "frames_visible": 50}]})
    intrinsics = CameraIntrinsics(width=80, height=60, fx=100.0, fy=100.0, cx=40.0, cy=30.0)
    frame = PosedFrame(index=0, stamp_ns=0, rgb=np.zeros((60, 80, 3), np.uint8), depth_m=np.full((60, 80), 2.0, np.float32),
                       intrinsics=intrinsics, T_map_camera=Pose.identity())
    return gt, frame


def test_inside_share_is_the_share_of_the_box_area_in_the_rectangle():
    assert inside_share((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert inside_share((0, 0, 10, 10), (5, 0, 20, 10)) == 0.5
    assert inside_share((0, 0, 10, 10), (20, 20, 30, 30)) == 0.0


def test_named_counts_only_the_objects_class_at_the_score_inside_its_rectangle():
    gt, frame = scene()
    detector = BoxesDouble(((35, 25, 45, 35), 0.25, "cup"), ((34, 24, 46, 36), 0.9, "bowl"),
                           ((0, 0, 10, 10), 0.95, "cup"))  # a confident cup, elsewhere in the image
    rows = measure([frame, frame], detector, gt, [0.3, 0.2], inside=0.6)
    assert len(rows) == 1 and rows[0].visible == 2
    assert rows[0].named[0.3] == 0 and rows[0].named[0.2] == 2
    table = report(rows, [0.3, 0.2], min_frames=2, stride=1)
    assert "0/1 = 0.00 | 1/1 = 1.00" in table


def test_an_object_without_depth_in_its_box_is_not_visible():
    gt, frame = scene()
    frame.depth_m[:] = 0.0
    rows = measure([frame], BoxesDouble(((35, 25, 45, 35), 0.9, "cup")), gt, [0.3], inside=0.6)
    assert rows[0].visible == 0 and rows[0].named[0.3] == 0

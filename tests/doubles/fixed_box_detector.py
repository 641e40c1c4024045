"""A test double for a box detector: returns the same hand-given COCO boxes for any image.

It stands in for YOLOX-Nano where a test needs known detections; it is not a detector.
"""

from __future__ import annotations

import numpy as np

from backend.perception.yolox import COCO_CLASSES, BoxDetection


class FixedBoxDetector:
    """Test double: `detect` returns the boxes it was built with, whatever the image."""

    def __init__(self, boxes: list[tuple[str, float, tuple[float, float, float, float]]]) -> None:
        self.detections = [BoxDetection(tuple(map(float, box)), float(score), COCO_CLASSES.index(label))
                           for label, score, box in boxes]
        self.calls = 0

    def detect(self, rgb: np.ndarray) -> list[BoxDetection]:
        self.calls += 1
        return list(self.detections)

"""The unit every backend stage consumes: one synchronised, posed RGB-D frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.camera import CameraIntrinsics
from shared.se3 import Pose


@dataclass
class PosedFrame:
    """A colour image, the depth aligned to it, its intrinsics and its camera pose."""

    index: int
    """Position of the frame in its capture (0, 1, ...), after pairing."""
    stamp_ns: int
    """Capture stamp of the colour image, host clock, ns."""
    rgb: np.ndarray
    """H x W x 3 uint8, RGB."""
    depth_m: np.ndarray
    """H x W float32 metres, 0 = no depth; registered to the colour image."""
    intrinsics: CameraIntrinsics
    T_map_camera: Pose
    """Camera optical frame (x right, y down, z forward) in the map frame."""

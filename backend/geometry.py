"""Geometry shared by backend stages: finding a level plane in a point cloud.

Used by the dataset converters (the floor or table that levels a converted capture) and by the
yolox+depth segmenter (the table under a small object, cut out of its mask).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass
class LevelPlane:
    """A plane n.x + offset = 0 with its unit normal n signed like the given up direction."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray
    """The plane's RANSAC inliers, N x 3, in the frame of the input points."""

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point above the plane (along the normal), metres."""
        return np.asarray(points) @ self.normal + self.offset


def largest_level_plane(
    points: np.ndarray,
    up: np.ndarray,
    distance_m: float,
    max_tilt_deg: float,
    max_planes: int,
    ransac_iterations: int,
    min_inliers: float = 0.0,
) -> Optional[LevelPlane]:
    """The first of the largest planes (Open3D RANSAC, up to `max_planes`, each found after
    removing the ones before) whose normal is within `max_tilt_deg` of `up`, or None.

    Planes come largest first, so the search stops with None once the remaining points, or the
    plane found, hold fewer than `min_inliers` points (and never fits fewer than 3 points).
    Seeded, so the same points give the same plane.
    """
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    o3d.utility.random.seed(0)
    for _ in range(max_planes):
        if len(cloud.points) < max(3, min_inliers):
            return None
        plane, inliers = cloud.segment_plane(distance_m, 3, ransac_iterations)
        if len(inliers) < min_inliers:
            return None
        scale = float(np.linalg.norm(plane[:3]))
        normal, offset = np.asarray(plane[:3], dtype=np.float64) / scale, float(plane[3]) / scale
        if normal @ up < 0:
            normal, offset = -normal, -offset
        if np.degrees(np.arccos(np.clip(normal @ up, -1.0, 1.0))) <= max_tilt_deg:
            return LevelPlane(normal, offset, np.asarray(cloud.points)[inliers])
        cloud = cloud.select_by_index(inliers, invert=True)
    return None

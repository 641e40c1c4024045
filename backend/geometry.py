"""Geometry shared by backend stages: finding a level plane in a point cloud, and the robust
size of a cloud (`robust_longest_side`).

Used by the dataset converters (the floor or table that levels a converted capture) and by the
yolox+depth segmenter (the table under a small object, cut out of its mask).

The plane search is a seeded RANSAC written here rather than Open3D's `segment_plane`: Open3D
runs its iterations on several threads drawing from one generator, so the same points and the
same seed gave different planes from run to run (4 distinct answers in 10 tries on 4,500
points), and on degenerate input it returns the zero plane (0, 0, 0, 0). Builds must be
reproducible, and a degenerate sample must be skipped, never divided by.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

_CHUNK = 64
"""Hypotheses scored at once (bounds the iterations x points distance matrix)."""


def robust_longest_side(points: np.ndarray) -> float:
    """Longest side, metres, of the box between the 2nd and 98th percentiles of `points` (N x 3,
    N >= 1) along each axis: a few stray depth pixels do not make a mask look large."""
    lo, hi = np.percentile(np.asarray(points, dtype=np.float64), [2.0, 98.0], axis=0)
    return float(np.max(hi - lo))


@dataclass
class LevelPlane:
    """A plane n.x + offset = 0 with its unit normal n signed like the given up direction."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray
    """The plane's inliers, N x 3, in the frame of the input points."""

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point above the plane (along the normal), metres."""
        return np.asarray(points) @ self.normal + self.offset


def ransac_plane(points: np.ndarray, distance_m: float, iterations: int,
                 rng: np.random.Generator) -> Optional[tuple[np.ndarray, float, np.ndarray]]:
    """The plane with the most points within `distance_m`, refitted to those points by least
    squares: (unit normal, offset, inlier mask), or None when no sample spans a plane (fewer than
    three points, or all of them on one line or one spot).

    Each of `iterations` hypotheses is a plane through three points drawn by `rng`; collinear
    draws are skipped. Ties go to the earliest hypothesis, so one generator state gives one answer.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if n < 3 or iterations < 1:
        return None
    picks = rng.integers(0, n, size=(iterations, 3))
    a, b, c = points[picks[:, 0]], points[picks[:, 1]], points[picks[:, 2]]
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    scale = float(np.ptp(points, axis=0).max())
    spans = lengths > max(scale * scale * 1e-9, 1e-15)
    if not spans.any():
        return None
    normals = normals[spans] / lengths[spans, None]
    offsets = -np.einsum("ij,ij->i", normals, a[spans])
    counts = np.empty(len(normals), dtype=np.int64)
    for start in range(0, len(normals), _CHUNK):
        stop = start + _CHUNK
        distances = np.abs(points @ normals[start:stop].T + offsets[start:stop])
        counts[start:stop] = (distances <= distance_m).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = np.abs(points @ normals[best] + offsets[best]) <= distance_m
    normal, offset = normals[best], float(offsets[best])
    if inliers.sum() >= 3:
        chosen = points[inliers]
        centroid = chosen.mean(axis=0)
        refit = np.linalg.svd(chosen - centroid, full_matrices=False)[2][2]
        if np.all(np.isfinite(refit)) and np.linalg.norm(refit) > 0.5:
            refit = refit if refit @ normal >= 0 else -refit
            normal, offset = refit, -float(refit @ centroid)
            inliers = np.abs(points @ normal + offset) <= distance_m
    return normal, offset, inliers


def largest_level_plane(
    points: np.ndarray,
    up: np.ndarray,
    distance_m: float,
    max_tilt_deg: float,
    max_planes: int,
    ransac_iterations: int,
    min_inliers: float = 0.0,
    seed: int = 0,
) -> Optional[LevelPlane]:
    """The first of the largest planes (`ransac_plane`, up to `max_planes`, each found after
    removing the ones before) whose normal is within `max_tilt_deg` of `up`, or None.

    Planes come largest first, so the search stops with None once the remaining points, or the
    plane found, hold fewer than `min_inliers` points (and never fits fewer than 3 points), or
    when what is left spans no plane. `seed` seeds the RANSAC draws: the same points and seed
    give the same plane.
    """
    rng = np.random.default_rng(seed)
    remaining = np.asarray(points, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    for _ in range(max_planes):
        if len(remaining) < max(3, min_inliers):
            return None
        found = ransac_plane(remaining, distance_m, ransac_iterations, rng)
        if found is None:
            return None
        normal, offset, inliers = found
        if inliers.sum() < min_inliers:
            return None
        if normal @ up < 0:
            normal, offset = -normal, -offset
        if np.degrees(np.arccos(np.clip(normal @ up, -1.0, 1.0))) <= max_tilt_deg:
            return LevelPlane(normal, offset, remaining[inliers])
        remaining = remaining[~inliers]
    return None

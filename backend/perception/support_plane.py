"""Cutting the surface a small object stands on out of its mask (the yolox+depth segmenter's last
refinement step, see `cut_support_plane`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.geometry import LevelPlane, largest_level_plane
from shared.camera import CameraIntrinsics


@dataclass
class SupportPlaneConfig:
    """When and how the support plane (the table under a mug) is cut out of a small object's mask."""

    enabled: bool = True
    """Cut the support plane out of small objects' masks."""
    max_extent_m: float = 0.5
    """Only boxes whose larger metric side (at the seed depth) is at most this, metres: larger
    objects have trustworthy normals, and a table's box would lose its own top to the clutter on it."""
    distance_m: float = 0.01
    """Constant part of the plane's inlier distance, metres."""
    distance_rel: float = 0.01
    """Depth-proportional part of the inlier distance (consumer depth noise grows with z)."""
    min_plane_fraction: float = 0.15
    """The plane must hold at least this fraction of the mask's pixels to count as a support."""
    max_seeds_on_plane: float = 0.3
    """No cut when more than this fraction of the seed pixels are not above the plane (the object is the plane)."""
    max_tilt_deg: float = 20.0
    """A support is level: its normal within this many degrees of the map's up direction."""
    max_planes: int = 3
    """Planes tried, largest first, to find a level one."""
    ransac_iterations: int = 200
    """RANSAC iterations of the plane search (backend/geometry.py)."""
    seed: int = 0
    """Seed of the plane search's RANSAC draws (the same frame gives the same cut)."""
    max_points: int = 4000
    """The plane is fitted to at most about this many of the mask's pixels (a regular subset)."""


def fit_level_plane(points: np.ndarray, up: np.ndarray, config: SupportPlaneConfig) -> tuple[LevelPlane | None, float]:
    """The largest level plane of a mask's points (camera frame, N x 3; fitted to about
    `max_points` of them) and the inlier distance it was fitted with, which grows with depth."""
    tolerance = config.distance_m + config.distance_rel * float(np.median(points[:, 2]))
    fit = points[:: max(1, len(points) // config.max_points)]
    plane = largest_level_plane(fit, up, tolerance, config.max_tilt_deg, config.max_planes, config.ransac_iterations,
                                seed=config.seed)
    return plane, tolerance


def cut_support_plane(
    depth_m: np.ndarray,
    component: np.ndarray,
    seeds: np.ndarray,
    intrinsics: CameraIntrinsics,
    up: np.ndarray,
    config: SupportPlaneConfig,
) -> np.ndarray:
    """`component` without the level surface the object stands on, when that surface is in it.

    A mug's box also shows the table top around its base, with no depth jump at the contact, and
    a small object has no trusted normals to crease it off (their smoothing reaches the
    silhouette's depth jump), so the table joins the mug's region. In 3D the table is a level
    plane (normal within `max_tilt_deg` of `up`, the map's up direction in the camera frame) and
    the mug's seeds lie above it: the plane's pixels are removed and the rest is kept, even where
    the cut leaves it in pieces (a print, a handle). The largest planes are tried in turn, since a
    mug's front also passes for a plane within the tolerance. Nothing changes when no level
    plane holds `min_plane_fraction` of the region, or when the seeds are not above it (the
    object is itself flat: a book seen from above). All arrays are one box's crop, and
    `intrinsics` are shifted to it.
    """
    vs, us = np.nonzero(component)
    if len(vs) < 3:
        return component
    points = intrinsics.backproject(us, vs, depth_m[vs, us])
    plane, tolerance = fit_level_plane(points, up, config)
    if plane is None:
        return component
    height = plane.height(points)  # metres above the plane
    on_plane = np.abs(height) <= tolerance
    seed_heights = height[seeds[vs, us]]
    if on_plane.mean() < config.min_plane_fraction or seed_heights.size == 0:
        return component
    if np.mean(seed_heights > tolerance) < 1.0 - config.max_seeds_on_plane:
        return component
    rest = component.copy()
    rest[vs[on_plane], us[on_plane]] = False
    return rest

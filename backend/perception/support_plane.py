"""Cutting the surface a small object stands on out of its mask (the yolox+depth segmenter's last
refinement step, see `cut_support_plane`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.geometry import largest_level_plane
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
    tolerance = config.distance_m + config.distance_rel * float(np.median(points[:, 2]))
    fit = points[:: max(1, len(points) // config.max_points)]
    plane = largest_level_plane(fit, up, tolerance, config.max_tilt_deg, config.max_planes, config.ransac_iterations,
                                seed=config.seed)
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


@dataclass
class SupporterSurfaceConfig:
    """When a larger detection's level top is taken back from a smaller mask that overlaps it."""

    enabled: bool = True
    """Give the overlap back to the supporter (see `return_supporter_surfaces`)."""
    min_extent_m: float = 0.5
    """Only masks whose larger metric side (their depth points' 2nd-98th percentile box) is more
    than this, metres, are searched for a level top: tables, counters, beds, not mugs."""
    max_flat_fraction: float = 0.5
    """A smaller mask with more than this share of its pixels on the supporter's top is flat on it
    (a magazine on the table) and keeps its pixels."""


def return_supporter_surfaces(
    masks: list[np.ndarray],
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    up: np.ndarray,
    plane_config: SupportPlaneConfig,
    config: SupporterSurfaceConfig,
) -> list[np.ndarray]:
    """`masks` with the pixels of a larger mask's level top removed from the smaller masks that
    overlap it, unless the smaller one is itself flat on that top.

    Exclusive masks hand an overlap to the smaller mask, right for a mug the table's mask grew
    over, wrong for the strip of table top in front of a chair pushed under the table: the chair's
    box covers it, its depth band takes it, and the chair node came to hold the table top (a cup
    and a book were "on" the chair, 7-Scenes kitchen). The level plane of the larger mask (its
    largest within `max_tilt_deg` of `up`, fitted as in `cut_support_plane`) is its top; a smaller
    mask that also holds other pixels gives up the ones on that top. A mask the removal empties is
    left as it was. Masks are full-image bool arrays; the result has the same order.
    """
    if not config.enabled or len(masks) < 2:
        return masks
    result = [m.copy() for m in masks]
    for index, large in enumerate(masks):
        vs, us = np.nonzero(large & (depth_m > 0))
        if len(vs) < 3:
            continue
        points = intrinsics.backproject(us, vs, depth_m[vs, us])
        step = max(1, len(points) // plane_config.max_points)
        lo, hi = np.percentile(points[::step], [2.0, 98.0], axis=0)
        if float(np.max(hi - lo)) <= config.min_extent_m:
            continue
        size = int(large.sum())
        others = [k for k, m in enumerate(masks) if k != index and int(m.sum()) < size and (m & large).any()]
        if not others:
            continue
        tolerance = plane_config.distance_m + plane_config.distance_rel * float(np.median(points[:, 2]))
        plane = largest_level_plane(points[::step], up, tolerance, plane_config.max_tilt_deg, plane_config.max_planes,
                                    plane_config.ransac_iterations, seed=plane_config.seed)
        if plane is None:
            continue
        for k in others:
            sv, su = np.nonzero(masks[k] & (depth_m > 0))
            if len(sv) == 0:
                continue
            on_top = np.abs(plane.height(intrinsics.backproject(su, sv, depth_m[sv, su]))) <= tolerance
            if on_top.mean() > config.max_flat_fraction:
                continue
            give_back = on_top & large[sv, su]
            if give_back.any() and give_back.sum() < len(sv):
                result[k][sv[give_back], su[give_back]] = False
    return result

"""Where two refined masks of one frame overlap: whose pixels they are.

Run in this order by the yolox+depth segmenter (depth_segments.py): first a larger mask's level
top goes back to it from the smaller masks that took some of it (`return_supporter_surfaces`),
then every pixel still covered twice goes to the smallest mask (`make_masks_exclusive`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.geometry import robust_longest_side
from backend.perception.support_plane import SupportPlaneConfig, fit_level_plane
from backend.perception.yolox import BoxDetection
from shared.camera import CameraIntrinsics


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
    largest within `max_tilt_deg` of `up`, `fit_level_plane` as `cut_support_plane` uses it) is its top; a smaller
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
        if robust_longest_side(points[::step]) <= config.min_extent_m:  # as segment_extent measures a mask
            continue
        size = int(large.sum())
        others = [k for k, m in enumerate(masks) if k != index and int(m.sum()) < size and (m & large).any()]
        if not others:
            continue
        plane, tolerance = fit_level_plane(points, up, plane_config)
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


def make_masks_exclusive(
    refined: list[tuple[BoxDetection, np.ndarray]], min_kept_fraction: float
) -> list[tuple[BoxDetection, np.ndarray]]:
    """Give each pixel to the smallest refined mask covering it, in the input order otherwise.

    Depth refinement grows a table's mask over the mug standing on it (no depth jump at the
    contact), so without this the mug's points lie inside the table's and fusion merges them.
    A mask that keeps less than `min_kept_fraction` of its pixels was mostly another object's
    and is dropped.
    """
    order = sorted(range(len(refined)), key=lambda i: int(refined[i][1].sum()))
    taken: np.ndarray | None = None
    kept: dict[int, np.ndarray] = {}
    for i in order:
        mask = refined[i][1]
        own = mask if taken is None else mask & ~taken
        if own.any() and own.sum() >= min_kept_fraction * mask.sum():
            kept[i] = own
            taken = own.copy() if taken is None else taken | own
    return [(refined[i][0], kept[i]) for i in range(len(refined)) if i in kept]

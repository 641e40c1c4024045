"""Point splatting with a depth test: the re-shot image of an object's point cloud.

Each point covers the pixel disc of radius r around its projection at its own depth; every pixel
shows the nearest point that covers it (ties: the lower point index, so the image is
deterministic). Points are ranked by depth once, and one `np.minimum.at` over the fragments'
ranks finds every pixel's nearest point. Disc radius follows the cloud's spacing: the median distance from a point to its
4th nearest neighbour, projected at the object's distance, times `splat_spacing_scale`, clamped to
[`splat_radius_px`, `max_splat_radius_px`]; a sparse cloud then still renders as a closed surface
and a dense one keeps its detail.

The same winners give an instance image when per-point labels are given (simulation only: the
ground-truth instance id of each point), so a simulated VLM reads what is visible under every
pixel exactly as the RGB shows it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from shared.camera import CameraIntrinsics
from shared.se3 import Pose

_SPACING_SAMPLE = 2000
"""Points whose neighbours are measured to estimate the spacing (an even stride over the cloud)."""
_SPACING_NEIGHBOURS = 4
"""The spacing is the distance to this neighbour: the four grid neighbours of a point on a regular surface."""


@dataclass
class SplatImage:
    """A rendered view of a point cloud."""

    rgb: np.ndarray
    """H x W x 3 uint8; uncovered pixels have the background colour."""
    mask: np.ndarray
    """H x W bool: pixels some point covers."""
    depth: np.ndarray
    """H x W float32 optical depth of the winning point, metres; 0 where uncovered (Rerun's 'no depth')."""
    point_index: np.ndarray
    """H x W int32: index of the point each pixel shows (the nearest one covering it), -1 where uncovered."""
    splat_radius_px: int
    """Disc radius used, pixels."""


def median_point_spacing(points: np.ndarray) -> float:
    """Median distance from a point to its 4th nearest neighbour, metres (0 for a single distinct point).

    On a regular (voxel-downsampled) surface that is the grid step; on randomly spread points it is
    about 1.1 mean spacings. The nearest neighbour alone would be half that on random points and
    leave holes between the splats.
    """
    if len(points) < 2:
        return 0.0
    neighbours = min(_SPACING_NEIGHBOURS, len(points) - 1)
    stride = max(1, len(points) // _SPACING_SAMPLE)
    distances, _ = cKDTree(points).query(points[::stride], k=neighbours + 1)
    return float(np.median(distances[:, neighbours]))


def splat_radius_for(
    points: np.ndarray, distance_m: float, focal_px: float, min_radius_px: int, max_radius_px: int, spacing_scale: float
) -> int:
    """Disc radius, pixels, that closes the gaps between neighbouring points seen from `distance_m`."""
    spacing_px = median_point_spacing(points) * focal_px / max(distance_m, 1e-9)
    radius = math.ceil(spacing_scale * spacing_px - 1e-9)
    return int(np.clip(radius, min_radius_px, max_radius_px))


def disc_offsets(radius_px: int) -> tuple[np.ndarray, np.ndarray]:
    """(row offsets, column offsets) of the pixels within `radius_px` of a pixel centre."""
    span = np.arange(-radius_px, radius_px + 1)
    rows, cols = np.meshgrid(span, span, indexing="ij")
    inside = rows**2 + cols**2 <= radius_px**2 + radius_px  # r^2 + r keeps the disc round for small r
    return rows[inside], cols[inside]


def render_points(
    points: np.ndarray,
    colors: np.ndarray,
    camera: Pose,
    intrinsics: CameraIntrinsics,
    splat_radius_px: int,
    background_rgb: tuple[int, int, int] = (255, 255, 255),
) -> SplatImage:
    """Splat N x 3 map-frame points with N x 3 colours (0..1) into the camera T_map_camera.

    Points behind the camera (optical z <= 0) are not drawn. Inputs are trusted (see
    `reshot.reshoot` for the checks).
    """
    height, width = intrinsics.height, intrinsics.width
    optical = camera.inverse().apply(points)
    index = np.flatnonzero(optical[:, 2] > 1e-9)
    # Rank the drawn points nearest first (stable: equal depths keep index order), so that the
    # nearest point covering a pixel is simply the smallest rank written to it.
    index = index[np.argsort(optical[index, 2], kind="stable")]
    optical = optical[index]
    depth = optical[:, 2]
    col = np.floor(intrinsics.fx * optical[:, 0] / depth + intrinsics.cx + 0.5).astype(np.int32)
    row = np.floor(intrinsics.fy * optical[:, 1] / depth + intrinsics.cy + 0.5).astype(np.int32)

    d_row, d_col = disc_offsets(splat_radius_px)
    rank = np.arange(len(index), dtype=np.int32)
    r = splat_radius_px
    if len(index) and row.min() >= r and col.min() >= r and row.max() < height - r and col.max() < width - r:
        frag_pixel = ((row * width + col)[:, None] + (d_row * width + d_col).astype(np.int32)[None, :]).ravel()
        frag_rank = np.repeat(rank, len(d_row))
    else:
        frag_row = (row[:, None] + d_row[None, :].astype(np.int32)).ravel()
        frag_col = (col[:, None] + d_col[None, :].astype(np.int32)).ravel()
        on_image = (frag_row >= 0) & (frag_row < height) & (frag_col >= 0) & (frag_col < width)
        frag_pixel = frag_row[on_image] * width + frag_col[on_image]
        frag_rank = np.repeat(rank, len(d_row))[on_image]

    no_point = np.iinfo(np.int32).max
    nearest_rank = np.full(height * width, no_point, dtype=np.int32)
    np.minimum.at(nearest_rank, frag_pixel, frag_rank)
    covered = nearest_rank != no_point
    winner = index[nearest_rank[covered]]

    rgb = np.empty((height * width, 3), dtype=np.uint8)
    rgb[:] = np.asarray(background_rgb, dtype=np.uint8)
    rgb[covered] = np.round(np.clip(colors[winner], 0.0, 1.0) * 255.0).astype(np.uint8)
    depth_image = np.zeros(height * width, dtype=np.float32)
    depth_image[covered] = depth[nearest_rank[covered]]
    point_index = np.full(height * width, -1, dtype=np.int32)
    point_index[covered] = winner
    return SplatImage(
        rgb=rgb.reshape(height, width, 3),
        mask=covered.reshape(height, width),
        depth=depth_image.reshape(height, width),
        point_index=point_index.reshape(height, width),
        splat_radius_px=splat_radius_px,
    )

"""Candidate re-shot cameras and their scores (paper section 3.2, equation of S_vis, S_horiz, S_prior).

Conventions (map frame, z up, gravity g = (0, 0, -1)):

- A candidate's *viewing direction* v is the unit vector from the camera centre to the object
  centre, the same convention as `Crop.view_direction`. Cameras sit on the upper hemisphere
  around the object, so v points level or downwards (v_z <= 0).
- Candidates are a Fibonacci lattice on that hemisphere: camera k has height
  z_k = (k + 1/2) / n above the centre (unit sphere) and azimuth k times the golden angle. Equal
  steps in z cut a sphere into zones of equal area (Archimedes), so the lattice samples the
  hemisphere uniformly, deterministically and without clustering at the pole. No camera is
  exactly at the pole or on the horizon.
- The object centre is its axis-aligned box centre (`MapObject.center()`), its radius the largest
  distance of a point from that centre. Every camera sits at the same distance, chosen so the
  bounding sphere spans `object_fill` of the shorter image side: the whole object is in view and
  every point lies in front of the camera.
- Camera poses are T_map_camera in the optical convention (x right, y down, z forward); image up
  is map +z projected onto the image plane (map +y for a camera looking straight down or up).

Scores, per candidate:

    S_vis   = visible points / all points      (z-buffer test in that camera)
    S_horiz = 1 - |v . g|                      (0 looking straight down, 1 level)
    S_prior = (1 + v . f) / 2                  (f: mean crop viewing direction, normalised)
    S       = alpha_vis S_vis + alpha_horiz S_horiz + alpha_prior S_prior

An object without crops, or whose crop directions cancel out (mean shorter than
`min_prior_norm`), has no prior: S_prior is 0.5 for every view, so it ranks nothing.

Visibility is a z-buffer: every point of every candidate is projected at once (three
(N x 3) @ (3 x V) products), `np.minimum.at` keeps each buffer pixel's nearest depth, and a point
is visible when it lies within a depth tolerance of its pixel's nearest point.
- The buffer is a camera at the candidate's centre zoomed onto the bounding sphere, with a side
  that follows the point count (`visibility_points_per_pixel`): a surface then covers its pixels
  densely and hides what lies behind it, whatever the image framing. A sparse buffer would let
  hidden points fall into empty pixels and count as visible.
- The tolerance is the larger of `visibility_depth_tolerance_px` pixel footprints and a share of
  the object's radius (one noisy surface stays one surface), plus the local depth slope of the
  buffer (`nearest_depth_slope`): a surface seen at a grazing angle spans that much depth within
  one pixel, and without the slope term most of it would count as hidden behind itself.

Measured (tests/test_reshot.py and the benchmark's clouds): S_vis is a perspective share; a
camera at distance d sees the cap (1 - r/d) / 2 of a sphere of radius r, 0.290 at the default
framing (0.5 only far away). Fibonacci spheres of 5,000 / 20,000 / 100,000 points give
0.285 / 0.273 / 0.284, random ones 0.320 / 0.302 / 0.313; a flat square scores 1.0 from head-on
to 70 degrees off its normal and 0.87-0.99 at 80 degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from shared.errors import ConfigError

GRAVITY = np.array([0.0, 0.0, -1.0])
"""Gravity direction in the map frame (z up)."""

_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


@dataclass
class ReshotConfig:
    """Re-shot: candidate cameras around an object, their scores, and the rendering of the best views."""

    n_views: int = 64
    """Candidate cameras on the upper hemisphere around the object (the paper's 64), a Fibonacci lattice."""
    alpha_vis: float = 0.6
    """Weight of S_vis (visible share of the points); the paper's 0.6. The three weights must sum to 1."""
    alpha_horiz: float = 0.2
    """Weight of S_horiz = 1 - |v . g| (prefers level views over top-down ones); the paper's 0.2."""
    alpha_prior: float = 0.2
    """Weight of S_prior = (1 + v . f) / 2 (prefers the side the crops saw); the paper's 0.2."""
    image_width: int = 320
    """Rendered re-shot width, pixels."""
    image_height: int = 320
    """Rendered re-shot height, pixels."""
    field_of_view_deg: float = 60.0
    """Field of view across the shorter image side, degrees (square pixels)."""
    object_fill: float = 0.8
    """Share of the shorter image side the object's bounding sphere spans; sets the camera distance (0 < fill < 1)."""
    min_object_radius_m: float = 0.02
    """Bounding radius floor, metres, so a tiny or single-point object still gets a finite camera distance."""
    visibility_points_per_pixel: float = 16.0
    """Mean points per visibility-buffer pixel: buffer side = sqrt(points / this), clamped (the buffer spans the object)."""
    max_scoring_points: int = 100_000
    """Larger clouds are scored on a seeded random subset of this many points (0 = all); S_vis is a share, so a uniform subset estimates it. Rendering uses every point."""
    scoring_subset_seed: int = 0
    """Seed of that subset (a stride would pick stripes out of a voxel-ordered cloud and open gaps in the z-buffer)."""
    visibility_min_resolution: int = 8
    """Smallest visibility buffer side, pixels."""
    visibility_max_resolution: int = 96
    """Largest visibility buffer side, pixels (bounds the cost on large clouds)."""
    visibility_depth_tolerance_px: float = 1.0
    """Depth tolerance of the visibility test in buffer-pixel footprints (metres per pixel at the object's distance)."""
    visibility_depth_tolerance_ratio: float = 0.05
    """Depth tolerance floor as a share of the object's bounding radius: surfaces closer than this count as one."""
    visibility_slope_factor: float = 1.0
    """Tolerance also grows by this x the buffer's local depth slope per pixel (keeps grazing surfaces visible); 0 disables."""
    min_prior_norm: float = 0.1
    """Below this length the mean crop direction is no prior (S_prior = 0.5): the crops saw the object from all round."""
    splat_radius_px: int = 1
    """Smallest splat radius, pixels: each point covers the disc of this radius around its projection."""
    max_splat_radius_px: int = 8
    """Largest splat radius, pixels; the radius grows with the projected point spacing up to this."""
    splat_spacing_scale: float = 1.5
    """Splat radius = this x the projected point spacing (pixels), clamped; a regular grid needs 0.71, random points 1.5 (0.1% holes)."""
    background_rgb: tuple[int, int, int] = (255, 255, 255)
    """Colour of pixels no point covers, RGB 0..255."""
    view_choice: Literal["score", "random"] = "score"
    """How the views are ranked: "score" (the paper's view score) or "random", a negative control in
    which the captioned view is drawn uniformly from the candidates (seeded by `view_choice_seed`)."""
    view_choice_seed: int = 0
    """Seed of the "random" view choice, mixed with the object's point count."""
    top_k_views: int = 4
    """Best views kept for review (the paper's supplementary shows the top 4)."""
    render_top_k: bool = True
    """Render all top_k_views for review; False renders only the best one (the one that is captioned)."""

    def __post_init__(self) -> None:
        alphas = (self.alpha_vis, self.alpha_horiz, self.alpha_prior)
        if any(a < 0 for a in alphas) or not math.isclose(sum(alphas), 1.0, abs_tol=1e-6):
            raise ConfigError(f"re-shot weights alpha_vis, alpha_horiz, alpha_prior must be >= 0 and sum to 1, got {alphas}")
        if self.n_views < 1:
            raise ConfigError(f"n_views must be >= 1, got {self.n_views}")
        if self.view_choice not in ("score", "random"):
            raise ConfigError(f"view_choice must be 'score' or 'random', got {self.view_choice!r}")
        if not 1 <= self.top_k_views <= self.n_views:
            raise ConfigError(f"top_k_views must be in 1..n_views={self.n_views}, got {self.top_k_views}")
        if self.image_width < 1 or self.image_height < 1:
            raise ConfigError(f"re-shot image size must be positive, got {self.image_width} x {self.image_height}")
        if not 0.0 < self.field_of_view_deg < 180.0:
            raise ConfigError(f"field_of_view_deg must be in (0, 180), got {self.field_of_view_deg}")
        if not 0.0 < self.object_fill < 1.0:
            raise ConfigError(f"object_fill must be in (0, 1), got {self.object_fill}")
        if self.min_object_radius_m <= 0:
            raise ConfigError(f"min_object_radius_m must be > 0, got {self.min_object_radius_m}")
        if self.max_scoring_points < 0:
            raise ConfigError(f"max_scoring_points must be >= 0 (0 = all), got {self.max_scoring_points}")
        if self.visibility_points_per_pixel <= 0:
            raise ConfigError(f"visibility_points_per_pixel must be > 0, got {self.visibility_points_per_pixel}")
        if not 1 <= self.visibility_min_resolution <= self.visibility_max_resolution:
            raise ConfigError(
                "visibility resolutions must satisfy 1 <= min <= max, got "
                f"{self.visibility_min_resolution}, {self.visibility_max_resolution}"
            )
        if self.visibility_depth_tolerance_px < 0:
            raise ConfigError(f"visibility_depth_tolerance_px must be >= 0, got {self.visibility_depth_tolerance_px}")
        if not 0 <= self.splat_radius_px <= self.max_splat_radius_px:
            raise ConfigError(
                f"splat radii must satisfy 0 <= splat_radius_px <= max_splat_radius_px, got "
                f"{self.splat_radius_px}, {self.max_splat_radius_px}"
            )
        if self.visibility_depth_tolerance_ratio < 0:
            raise ConfigError(f"visibility_depth_tolerance_ratio must be >= 0, got {self.visibility_depth_tolerance_ratio}")
        if self.splat_spacing_scale < 0:
            raise ConfigError(f"splat_spacing_scale must be >= 0, got {self.splat_spacing_scale}")
        if len(self.background_rgb) != 3 or any(not 0 <= int(c) <= 255 for c in self.background_rgb):
            raise ConfigError(f"background_rgb must be three values in 0..255, got {self.background_rgb}")

    def intrinsics(self) -> CameraIntrinsics:
        """The re-shot camera: the configured image size and field of view across the shorter side."""
        return square_pixel_intrinsics(self.image_width, self.image_height, self.field_of_view_deg)


def square_pixel_intrinsics(width: int, height: int, field_of_view_deg: float) -> CameraIntrinsics:
    """A centred pinhole camera whose shorter image side spans `field_of_view_deg`."""
    focal = (min(width, height) / 2.0) / math.tan(math.radians(field_of_view_deg) / 2.0)
    return CameraIntrinsics(width=width, height=height, fx=focal, fy=focal, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0)


def candidate_directions(n_views: int) -> np.ndarray:
    """n x 3 unit viewing directions (camera -> object) of a Fibonacci lattice on the upper hemisphere."""
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views}")
    k = np.arange(n_views, dtype=float)
    height = (k + 0.5) / n_views
    ring = np.sqrt(1.0 - height**2)
    azimuth = k * _GOLDEN_ANGLE
    camera_offsets = np.stack([ring * np.cos(azimuth), ring * np.sin(azimuth), height], axis=1)
    return -camera_offsets


def look_rotations(directions: np.ndarray) -> np.ndarray:
    """V x 3 x 3 rotations R_map_camera (columns: optical x right, y down, z forward) for unit directions."""
    forward = np.asarray(directions, dtype=float)
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), forward.shape).copy()
    near_vertical = np.abs(forward[:, 2]) > 1.0 - 1e-6
    up[near_vertical] = (0.0, 1.0, 0.0)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=2)


@dataclass
class ObjectFraming:
    """Where the candidate cameras stand for one object."""

    center: np.ndarray
    """Axis-aligned box centre of the points, map frame, metres."""
    radius_m: float
    """Bounding radius about `center` (at least `min_object_radius_m`), metres."""
    distance_m: float
    """Camera centre to object centre, metres, the same for every candidate."""


def frame_object(points: np.ndarray, config: ReshotConfig) -> ObjectFraming:
    """Centre, radius and the camera distance at which the bounding sphere spans `object_fill` of the image."""
    center = (points.min(axis=0) + points.max(axis=0)) / 2.0
    radius = max(float(np.sqrt(((points - center) ** 2).sum(axis=1).max())), config.min_object_radius_m)
    half_angle = math.atan(config.object_fill * math.tan(math.radians(config.field_of_view_deg) / 2.0))
    return ObjectFraming(center=center, radius_m=radius, distance_m=radius / math.sin(half_angle))


def camera_pose(framing: ObjectFraming, direction: np.ndarray, rotation_matrix: np.ndarray | None = None) -> Pose:
    """T_map_camera of the candidate looking along `direction` at the framed object."""
    if rotation_matrix is None:
        rotation_matrix = look_rotations(np.asarray(direction, dtype=float).reshape(1, 3))[0]
    position = framing.center - framing.distance_m * np.asarray(direction, dtype=float)
    return Pose(Rotation.from_matrix(rotation_matrix), position)


def mean_prior_direction(prior_directions: np.ndarray, min_norm: float) -> np.ndarray | None:
    """f: the normalised mean of the (normalised) crop directions, or None when there is none or it cancels out."""
    if len(prior_directions) == 0:
        return None
    unit = prior_directions / np.linalg.norm(prior_directions, axis=1, keepdims=True)
    mean = unit.mean(axis=0)
    norm = float(np.linalg.norm(mean))
    if norm < min_norm:
        return None
    return mean / norm


def visibility_resolution(n_points: int, config: ReshotConfig) -> int:
    """Side of the square visibility buffer for a cloud of `n_points`."""
    side = round(math.sqrt(n_points / config.visibility_points_per_pixel))
    return int(np.clip(side, config.visibility_min_resolution, config.visibility_max_resolution))


@dataclass
class ViewScores:
    """The scores of every candidate camera for one object, as arrays in candidate order."""

    directions: np.ndarray
    """V x 3 unit viewing directions, camera -> object, map frame."""
    rotations: np.ndarray
    """V x 3 x 3 R_map_camera (optical convention)."""
    s_vis: np.ndarray
    """V visible share of the points, 0..1."""
    s_horiz: np.ndarray
    """V, 1 - |v . g|."""
    s_prior: np.ndarray
    """V, (1 + v . f) / 2, or 0.5 everywhere without a prior."""
    score: np.ndarray
    """V weighted sum."""
    framing: ObjectFraming
    """Centre, radius and camera distance shared by all candidates."""
    prior_direction: np.ndarray | None
    """f, or None when the object has no usable prior."""
    visibility_resolution: int
    """Side of the visibility buffer used, pixels."""

    def ranking(self) -> np.ndarray:
        """Candidate indices, best score first (ties: lower index first)."""
        return np.argsort(-self.score, kind="stable")

    def camera_pose(self, index: int) -> Pose:
        return camera_pose(self.framing, self.directions[index], self.rotations[index])


def visibility_mask(
    points: np.ndarray, framing: ObjectFraming, rotations: np.ndarray, resolution: int, config: ReshotConfig
) -> np.ndarray:
    """N x V bool: point n survives the z-buffer test of candidate v."""
    n_views = rotations.shape[0]
    relative = (points - framing.center).astype(np.float32)
    # One product for all candidates: columns [all x axes | all y axes | all z axes]. Camera k sits at
    # centre - distance * forward_k, so its optical coordinates are R_k^T (p - c) + (0, 0, distance).
    axes = np.ascontiguousarray(rotations.astype(np.float32).transpose(1, 2, 0).reshape(3, 3 * n_views))
    optical = relative @ axes
    x, y, z = optical[:, :n_views], optical[:, n_views : 2 * n_views], optical[:, 2 * n_views :]
    z += np.float32(framing.distance_m)
    # The buffer shares the candidate's centre but zooms onto the bounding sphere (angular radius
    # asin(r / d)): visibility depends only on the rays, and no buffer pixel is spent off the object.
    buffer_focal = (resolution / 2.0) * math.sqrt(framing.distance_m**2 - framing.radius_m**2) / framing.radius_m
    scale = np.divide(np.float32(buffer_focal), z)
    # Pixel centres sit at integers (cx = (side - 1) / 2), so the pixel is floor(f x / z + side / 2).
    # Every point lies inside the bounding sphere, so that is within [0, side]: truncation is the
    # floor, and only the far edge (a point exactly on the tangent cone) needs clamping.
    flat = np.empty(z.shape, dtype=np.int32)
    for coordinate, weight in ((y, resolution), (x, 1)):
        pixel = np.multiply(coordinate, scale)
        pixel += np.float32(resolution / 2.0)
        np.minimum(pixel, np.float32(resolution - 1), out=pixel)
        if weight == resolution:
            flat[:] = pixel
            flat *= resolution
        else:
            flat += pixel.astype(np.int32)
    flat += np.arange(n_views, dtype=np.int32) * np.int32(resolution * resolution)
    nearest = np.full(n_views * resolution * resolution, np.inf, dtype=np.float32)
    np.minimum.at(nearest, flat.ravel(), z.ravel())
    tolerance = max(
        config.visibility_depth_tolerance_px * framing.distance_m / buffer_focal,
        config.visibility_depth_tolerance_ratio * framing.radius_m,
    )
    threshold = nearest + np.float32(tolerance)
    if config.visibility_slope_factor > 0:
        slope = nearest_depth_slope(nearest.reshape(n_views, resolution, resolution)).ravel()
        threshold += np.float32(config.visibility_slope_factor) * slope
    return z <= threshold[flat]


def nearest_depth_slope(nearest: np.ndarray) -> np.ndarray:
    """V x R x R: per pixel, the depth step of its nearest point to the neighbours' along the steeper image axis.

    Along each axis the smaller of the two neighbour steps counts (the one finite step beside an
    empty pixel): a surface seen at a grazing angle steps about evenly both ways, by about the
    depth it spans within one pixel, while a pixel beside a hole or an occluding edge steps far
    only one way. Adding this to the tolerance keeps grazing surfaces visible and still hides a
    surface lying behind another.
    """
    padded = np.pad(nearest, ((0, 0), (1, 1), (1, 1)), constant_values=np.inf)
    centre = padded[:, 1:-1, 1:-1]
    rows, cols = nearest.shape[1], nearest.shape[2]
    slope = np.zeros_like(nearest)
    for before, after in (
        (padded[:, :rows, 1:-1], padded[:, 2:, 1:-1]),
        (padded[:, 1:-1, :cols], padded[:, 1:-1, 2:]),
    ):
        with np.errstate(invalid="ignore"):
            steps = np.minimum(np.abs(before - centre), np.abs(after - centre))
        np.maximum(slope, np.where(np.isfinite(steps), steps, 0.0), out=slope)
    return slope


def validate_points(points: np.ndarray) -> np.ndarray:
    """N x 3 finite float64 points with N >= 1, or ValueError."""
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"re-shot points must be N x 3, got shape {array.shape}")
    if len(array) == 0:
        raise ValueError("re-shot needs at least one point, got an empty cloud")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"re-shot points must be finite, got {int((~np.isfinite(array)).any(axis=1).sum())} non-finite rows")
    return array


def validate_prior_directions(prior_directions: np.ndarray | None) -> np.ndarray:
    """M x 3 finite non-zero directions (M may be 0; None means 0), or ValueError."""
    if prior_directions is None:
        return np.zeros((0, 3))
    array = np.asarray(prior_directions, dtype=float)
    if array.size == 0:
        return np.zeros((0, 3))
    if array.ndim == 1 and array.shape == (3,):
        array = array.reshape(1, 3)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"prior directions must be M x 3, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError("prior directions must be finite")
    if np.any(np.linalg.norm(array, axis=1) < 1e-9):
        raise ValueError("prior directions must be non-zero vectors (camera -> object)")
    return array


def score_views(
    points: np.ndarray,
    prior_directions: np.ndarray | None,
    config: ReshotConfig,
    directions: np.ndarray | None = None,
) -> ViewScores:
    """Score candidate cameras for one object.

    points: N x 3 map-frame points. prior_directions: M x 3 crop viewing directions (camera ->
    object; M may be 0 or None: no prior). directions: V x 3 viewing directions to score instead of
    the Fibonacci hemisphere (normalised here).
    """
    points = validate_points(points)
    prior_directions = validate_prior_directions(prior_directions)
    if directions is None:
        directions = candidate_directions(config.n_views)
    else:
        directions = np.asarray(directions, dtype=float)
        if directions.ndim != 2 or directions.shape[1] != 3 or len(directions) == 0:
            raise ValueError(f"directions must be V x 3 with V >= 1, got shape {directions.shape}")
        norms = np.linalg.norm(directions, axis=1, keepdims=True)
        if not np.all(np.isfinite(directions)) or np.any(norms < 1e-9):
            raise ValueError("directions must be finite and non-zero")
        directions = directions / norms
    framing = frame_object(points, config)
    rotations = look_rotations(directions)
    scored = points
    if 0 < config.max_scoring_points < len(points):
        rng = np.random.default_rng(config.scoring_subset_seed)
        scored = points[np.sort(rng.choice(len(points), size=config.max_scoring_points, replace=False))]
    resolution = visibility_resolution(len(scored), config)
    s_vis = np.count_nonzero(visibility_mask(scored, framing, rotations, resolution, config), axis=0) / len(scored)
    s_horiz = 1.0 - np.abs(directions @ GRAVITY)
    prior = mean_prior_direction(prior_directions, config.min_prior_norm)
    s_prior = np.full(len(directions), 0.5) if prior is None else (1.0 + directions @ prior) / 2.0
    score = config.alpha_vis * s_vis + config.alpha_horiz * s_horiz + config.alpha_prior * s_prior
    return ViewScores(
        directions=directions,
        rotations=rotations,
        s_vis=s_vis,
        s_horiz=s_horiz,
        s_prior=s_prior,
        score=score,
        framing=framing,
        prior_direction=prior,
        visibility_resolution=resolution,
    )

"""Merging the copies odometry drift makes of an object seen again later in a capture.

FAST-LIO2 has no loop closure: an object re-seen after a lap comes back some centimetres from
where the first pass put it (on the synthetic living room, 11-14 cm after one lap), beyond the
radius fusion and the overlap merge accept, so the map holds two copies side by side. Three
signs, taken together, tell such a copy from a neighbouring look-alike:

- time: the two were never fused from the same stretch of frames (their observation intervals
  [first_frame, last_frame] are disjoint). Two distinct objects near each other are seen in the
  same frames; one object's copies, each from its own pass, are not;
- place and shape: moved by a translation of at most `drift_max_offset_m` (found by
  translation-only ICP of the later copy onto the earlier, SciPy KD-tree), the later copy lies
  on the earlier one (nn-ratio either way above the merge threshold, at the merge radius), and
  their boxes have similar extents (each axis within `drift_min_extent_ratio`);
- appearance: their embeddings agree (cosine above `drift_min_cosine`).

The later copy is shifted by the offset before the union, so the merged object keeps the first
pass's place and does not come out smeared over both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from backend.mapping.alignment import translation_icp
from backend.mapping.fusion import ObjectMap
from backend.mapping.overlap import disjoint_best_first, nn_ratio
from shared.errors import ConfigError


@dataclass
class DriftMergeConfig:
    """When two copies of one object, displaced by odometry drift, are merged."""

    enabled: bool = True
    """Merge drift copies when maintenance finishes the map."""
    max_offset_m: float = 0.2
    """Largest translation between the copies, metres (about 1.5 times the drift seen after one lap of the synthetic worlds)."""
    min_cosine: float = 0.8
    """Least cosine of the copies' embeddings (above the overlap merge's 0.7: a shift needs stronger evidence)."""
    min_overlap_ratio: float = 0.7
    """Least nn-ratio, either way, of the shifted later copy against the earlier one."""
    radius_m: float = 0.03
    """nn radius of that overlap test after the shift, metres (at least the pair's own nn radius)."""
    min_extent_ratio: float = 0.5
    """Least ratio, per axis, of the smaller box extent to the larger."""

    def __post_init__(self) -> None:
        for name in ("max_offset_m", "radius_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"DriftMergeConfig.{name} must be > 0 metres, got {getattr(self, name)!r}")
        for name in ("min_cosine", "min_overlap_ratio", "min_extent_ratio"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"DriftMergeConfig.{name} must be in [0, 1], got {getattr(self, name)!r}")


def translation_offset(moving: np.ndarray, fixed_tree: cKDTree, fixed: np.ndarray, max_offset_m: float) -> np.ndarray:
    """Translation (3,) laying `moving` onto the cloud `fixed` (whose KD-tree is `fixed_tree`),
    at most `max_offset_m` long: `translation_icp` with nearest neighbours as correspondences."""
    return translation_icp(moving, lambda query: fixed[fixed_tree.query(query, k=1)[1]], max_offset_m)


def merge_drift_copies(object_map: ObjectMap, config: DriftMergeConfig) -> list[tuple[int, int]]:
    """Merge every pair that passes the three tests (module docs), best overlap first, each object
    at most once per call; returns (kept earlier copy, absorbed later copy) pairs."""
    if not config.enabled:
        return []
    scored = []
    for a, b in object_map.near_pairs(config.max_offset_m):
        first, later = sorted((object_map.get(a), object_map.get(b)), key=lambda o: (o.first_frame, o.id))
        if later.first_frame <= first.last_frame:
            continue  # fused from overlapping stretches of frames: two objects, not two passes
        if float(first.embedding @ later.embedding) <= config.min_cosine:
            continue
        box_first, box_later = object_map.geometry(first.id), object_map.geometry(later.id)
        extent_first, extent_later = box_first.hi - box_first.lo, box_later.hi - box_later.lo
        ratio = np.minimum(extent_first, extent_later) / np.maximum(np.maximum(extent_first, extent_later), 1e-9)
        if np.any(ratio < config.min_extent_ratio):
            continue
        tree = box_first.kdtree()
        offset = translation_offset(later.points, tree, first.points, config.max_offset_m)
        shifted = later.points + offset
        radius = object_map.overlap_radius(first.id, later.id, config.radius_m)
        overlap = max(nn_ratio(shifted, tree, radius), nn_ratio(first.points, shifted, radius))
        if overlap > config.min_overlap_ratio:
            scored.append((overlap, first.id, later.id, offset))
    merged: list[tuple[int, int]] = []
    for _, keep, gone, offset in disjoint_best_first(scored):
        absorbed = object_map.get(gone)
        object_map.replace_points(gone, absorbed.points + offset, absorbed.colors)
        object_map.merge_objects(keep, gone)
        merged.append((keep, gone))
    return merged

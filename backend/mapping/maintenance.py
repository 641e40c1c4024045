"""Periodic map maintenance, as users of ConceptGraphs expect it (its denoise/filter/merge steps).

- denoise: keep each object's largest DBSCAN cluster, eps tied to the object's voxel
  (ConceptGraphs: eps 0.1 m at 0.025 m voxels, i.e. 4 voxels), clustered on grid cells of
  eps / 2 as in local extraction (a wall of ~200k points took 1 s per pass on points);
- merge: fold together objects that grew to overlap, i.e. whose nearest-neighbour ratio (either
  way, with the map's own nn radius but at least `merge_min_radius_m`) exceeds
  `merge_overlap_ratio` AND whose embeddings' cosine exceeds `merge_min_cosine` (ConceptGraphs:
  merge_overlap_thresh 0.7, merge_visual_sim_thresh 0.7). The radius floor is for odometry
  drift: after a full lap of the synthetic office (107 s, its LIO drift model) a desk seen again
  came out 3-4 cm from where the first pass put it, beyond a desk's dynamic nn radius (1.4 cm),
  so fusion started a second desk; 70% of one copy's points lie within 5 cm of the other;
- drop: remove objects observed fewer than `min_observations` times (ConceptGraphs:
  obj_min_detections 3); only at the end, since a new object has had no chance to be seen again.
  A count means different things at different frame strides, so the threshold is also given in
  seconds (`min_observed_s`) and converted with the processed frame rate when the caller passes
  it (`finish(frames_per_s=...)`, as `build_map` does): at stride 5 of a 30 Hz capture 1 s is 6
  observations, at stride 15 it is 2. On the 30 s synthetic office capture at stride 5, every
  fused object of a real instance had 10 or more observations, while the fragments that local
  extraction splits off (an office chair's base, when DBSCAN keeps the base rather than the seat
  as the largest cluster) had 3.

- drift copies: at the end, merge the copies odometry drift makes of an object seen again on a
  later pass (backend/mapping/drift_copies.py).

`MapMaintainer.after_frame` runs denoise and merge every `interval_frames` frames;
`MapMaintainer.finish` runs denoise, merge, the drift-copy merge and drop once the capture has ended.

Speed, with the same results: most objects are out of view at any time and unchanged between two
passes, so the maintainer remembers (`MaintenanceMemo`) which clouds denoise left as they were
and the merge overlap of each pair tested, with the point arrays they came from (both steps are
deterministic functions of those points), and does not compute them again while the arrays are
the same; the merge test measures a direction's nn-ratio only when it can decide the test
(`pair_overlap`). On 250 frames of the synthetic office (lap6) with the 1 cm fixed voxel, where
fusion leaves many duplicates to merge, the periodic passes took 15 s before and 9 s after.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Optional

import numpy as np

from backend.mapping.drift_copies import DriftMergeConfig, merge_drift_copies
from backend.mapping.fusion import ObjectMap
from backend.mapping.local_objects import largest_cluster_mask
from backend.mapping.overlap import bounded_ratio, disjoint_best_first, inside_grown_box
from shared.errors import ConfigError


@dataclass
class MaintenanceConfig:
    """When and how the global object map is cleaned up."""

    interval_frames: int = 20
    """Denoise and merge after every this many frames (0 disables the periodic pass; ConceptGraphs: 20)."""
    denoise: bool = True
    """Run the denoising step (periodically and at the end)."""
    denoise_method: Literal["dbscan", "statistical"] = "dbscan"
    """"dbscan" keeps the largest cluster; "statistical" is Open3D's remove_statistical_outlier."""
    dbscan_eps_voxels: float = 4.0
    """DBSCAN radius in units of the object's voxel size."""
    dbscan_min_eps_m: float = 0.02
    """Lower bound on the DBSCAN radius, metres."""
    dbscan_min_points: int = 5
    """DBSCAN core-point neighbour count, counted in grid cells."""
    dbscan_cell_eps_fraction: float = 0.5
    """DBSCAN clusters the occupied cells of a grid of this fraction of eps (as local extraction does)."""
    statistical_neighbors: int = 20
    """Neighbours for the statistical filter."""
    statistical_std_ratio: float = 2.0
    """Standard-deviation multiplier for the statistical filter."""
    merge: bool = True
    """Run the overlap merge step (periodically and at the end)."""
    merge_overlap_ratio: float = 0.7
    """Merge a pair when the nn-ratio of either object against the other exceeds this."""
    merge_min_cosine: float = 0.7
    """... and the cosine of their embeddings exceeds this."""
    merge_min_radius_m: float = 0.05
    """The merge test's nn radius is at least this, metres: odometry drift between two passes displaces a re-seen object."""
    merge_max_rounds: int = 5
    """Merge passes per run (each object merges at most once per pass; later passes catch chains)."""
    min_observations: int = 3
    """At the end, drop objects observed fewer times than this (0 or 1 keeps all, whatever min_observed_s)."""
    min_observed_s: float = 1.0
    """... or fewer times than this many seconds of processed frames, when the frame rate is known (0 disables)."""
    drift: DriftMergeConfig = field(default_factory=DriftMergeConfig)
    """At the end, merging the copies odometry drift makes of an object seen again on a later pass."""

    def __post_init__(self) -> None:
        if self.interval_frames < 0:
            raise ConfigError(f"MaintenanceConfig.interval_frames must be >= 0, got {self.interval_frames}")
        if not self.min_observed_s >= 0:
            raise ConfigError(f"MaintenanceConfig.min_observed_s must be >= 0 seconds, got {self.min_observed_s}")
        if self.denoise_method not in ("dbscan", "statistical"):
            raise ConfigError(f"unknown denoise_method {self.denoise_method!r}")


@dataclass
class MaintenanceReport:
    """What one maintenance run changed."""

    denoised: list[int] = field(default_factory=list)
    """Objects that lost points."""
    merged: list[tuple[int, int]] = field(default_factory=list)
    """(kept id, absorbed id) pairs."""
    drift_merged: list[tuple[int, int]] = field(default_factory=list)
    """(kept earlier copy, absorbed later copy) pairs of the drift-copy merge."""
    dropped: list[int] = field(default_factory=list)
    """Objects removed for too few observations."""


@dataclass
class MaintenanceMemo:
    """Results of earlier passes over one map, each kept with the point arrays it came from.

    Fusion and maintenance give an object a new array whenever its points change (they are never
    edited in place), so `is` on the arrays tells whether a result still holds. Only valid for one
    map and one MaintenanceConfig."""

    clean: dict[int, np.ndarray] = field(default_factory=dict)
    """Object id -> the points array denoise left unchanged."""
    overlaps: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, float]] = field(default_factory=dict)
    """Pair (a, b) -> (a's points, b's points, their merge overlap), from the last pass that tested the pair."""


def denoise_objects(object_map: ObjectMap, config: MaintenanceConfig, memo: Optional[MaintenanceMemo] = None) -> list[int]:
    """Remove each object's outliers in place; returns the ids that changed.

    An object whose points are all noise to the filter is left as it is rather than emptied.
    With `memo`, objects whose cloud an earlier call left unchanged are skipped (same result).
    """
    import open3d as o3d

    changed = []
    clean: dict[int, np.ndarray] = {}
    for obj in object_map.objects:
        if len(obj.points) < 2:
            continue
        if memo is not None and memo.clean.get(obj.id) is obj.points:
            clean[obj.id] = obj.points
            continue
        if config.denoise_method == "dbscan":
            voxel = object_map.object_voxel_size(obj.id)
            eps = max(config.dbscan_eps_voxels * voxel, config.dbscan_min_eps_m)
            keep = largest_cluster_mask(obj.points, eps, config.dbscan_min_points, max(voxel, eps * config.dbscan_cell_eps_fraction))
        else:
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obj.points))
            _, kept = cloud.remove_statistical_outlier(config.statistical_neighbors, config.statistical_std_ratio)
            keep = np.zeros(len(obj.points), dtype=bool)
            keep[np.asarray(kept, dtype=np.int64)] = True
        if keep.all() or not keep.any():
            clean[obj.id] = obj.points
            continue
        object_map.replace_points(obj.id, np.compress(keep, obj.points, axis=0), np.compress(keep, obj.colors, axis=0))
        changed.append(obj.id)
    if memo is not None:
        memo.clean = clean  # objects gone from the map drop out
    return changed


def pair_overlap(object_map: ObjectMap, a: int, b: int, min_radius_m: float, threshold: float) -> float:
    """The larger nn-ratio of the pair, each object's points against the other's at
    `ObjectMap.overlap_radius`, when it exceeds `threshold`; else a value at most `threshold`
    (not always that max).

    A direction whose ratio is at most `threshold`, or at most the ratio already measured the
    other way, cannot change the answer; `bounded_ratio` stops counting it as soon as that is
    sure, starting from the share of its points inside the other's grown box (larger share first)."""
    ways = []
    for query, target in ((a, b), (b, a)):
        points, geometry = object_map.get(query).points, object_map.geometry(target)
        radius = object_map.overlap_radius(query, target, min_radius_m)
        inside = inside_grown_box(points, geometry, radius)
        ways.append((np.count_nonzero(inside) / len(points), points, geometry, radius, inside))
    best = 0.0
    for _, points, geometry, radius, inside in sorted(ways, key=lambda way: -way[0]):
        ratio = bounded_ratio(points, geometry, radius, inside, lambda r, best=best: r <= threshold or r <= best)
        best = best if ratio is None else ratio
    return best


def merge_overlapping_objects(
    object_map: ObjectMap, config: MaintenanceConfig, memo: Optional[MaintenanceMemo] = None
) -> list[tuple[int, int]]:
    """Merge pairs that overlap and look alike; the better-observed object absorbs the other.
    With `memo`, a pair whose two clouds are the ones an earlier test saw reuses its overlap."""
    merges: list[tuple[int, int]] = []
    known = memo.overlaps if memo is not None else {}
    tested: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, float]] = {}
    for _ in range(max(config.merge_max_rounds, 1)):
        scored = []
        radius = config.merge_min_radius_m
        for a, b in object_map.near_pairs(radius):
            cosine = float(object_map.get(a).embedding @ object_map.get(b).embedding)
            if cosine <= config.merge_min_cosine:
                continue
            points_a, points_b = object_map.get(a).points, object_map.get(b).points
            seen = tested.get((a, b)) or known.get((a, b))
            if seen is not None and seen[0] is points_a and seen[1] is points_b:
                overlap = seen[2]
            else:
                overlap = pair_overlap(object_map, a, b, radius, config.merge_overlap_ratio)
            tested[(a, b)] = (points_a, points_b, overlap)
            if overlap > config.merge_overlap_ratio:
                scored.append((overlap, a, b))
        if not scored:
            break
        for _, a, b in disjoint_best_first(scored):
            obj_a, obj_b = object_map.get(a), object_map.get(b)
            rank_a = (obj_a.n_observations, len(obj_a.points), -a)
            rank_b = (obj_b.n_observations, len(obj_b.points), -b)
            keep, gone = (a, b) if rank_a >= rank_b else (b, a)
            object_map.merge_objects(keep, gone)
            merges.append((keep, gone))
    if memo is not None:
        memo.overlaps = tested  # only pairs tested in this call: stale arrays are let go
    return merges


def drop_rarely_seen(object_map: ObjectMap, min_observations: int) -> list[int]:
    """Remove objects observed fewer than `min_observations` times; returns their ids."""
    dropped = [obj.id for obj in object_map.objects if obj.n_observations < min_observations]
    object_map.remove(dropped)
    return dropped


class MapMaintainer:
    """Runs maintenance on an ObjectMap during a capture (`after_frame`) and once at its end (`finish`)."""

    def __init__(self, config: MaintenanceConfig | None = None) -> None:
        self.config = config or MaintenanceConfig()
        self._frames_seen = 0
        self._memo = MaintenanceMemo()
        self._memo_map: Optional[ObjectMap] = None

    def after_frame(self, object_map: ObjectMap) -> MaintenanceReport:
        """Call once per integrated frame; every `interval_frames` frames it denoises and merges."""
        self._frames_seen += 1
        interval = self.config.interval_frames
        if interval == 0 or self._frames_seen % interval != 0:
            return MaintenanceReport()
        return self._run(object_map, drop=False)

    def finish(self, object_map: ObjectMap, frames_per_s: float | None = None) -> MaintenanceReport:
        """Denoise, merge, then drop rarely seen objects; `frames_per_s` (processed frames per
        second of capture) turns `min_observed_s` into a count."""
        return self._run(object_map, drop=True, frames_per_s=frames_per_s)

    def min_observations(self, frames_per_s: float | None = None) -> int:
        """The observation count below which `finish` drops an object."""
        count = self.config.min_observations
        if frames_per_s is not None and count > 1:
            if not (np.isfinite(frames_per_s) and frames_per_s > 0):
                raise ValueError(f"frames_per_s must be a finite rate > 0, got {frames_per_s}")
            count = max(count, int(np.ceil(self.config.min_observed_s * frames_per_s - 1e-9)))
        return count

    def _run(self, object_map: ObjectMap, drop: bool, frames_per_s: float | None = None) -> MaintenanceReport:
        report = MaintenanceReport()
        if self._memo_map is not object_map:  # the memo holds for one map only
            self._memo, self._memo_map = MaintenanceMemo(), object_map
        if self.config.denoise:
            report.denoised = denoise_objects(object_map, self.config, self._memo)
        if self.config.merge:
            report.merged = merge_overlapping_objects(object_map, self.config, self._memo)
        if drop:
            report.drift_merged = merge_drift_copies(object_map, self.config.drift)
        threshold = self.min_observations(frames_per_s)
        if drop and threshold > 1:
            report.dropped = drop_rarely_seen(object_map, threshold)
        return report

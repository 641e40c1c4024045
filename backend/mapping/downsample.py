"""Scale-adaptive ("dynamic") voxel downsampling of object point clouds (paper section 3.1).

Each object gets its own voxel: delta_voxel = delta_sample * sqrt(bbox diagonal), so a coffee
cup (diagonal 0.165 m) is kept at about 4 mm while a 10 m wall is thinned to about 3 cm.
`SampleConfig.fixed_voxel_m` switches to one voxel for every object (the ConceptGraphs
baseline), so the same code path serves both methods.

Large clouds are also capped at a point count (`cap_points`), as ConceptGraphs caps detection
clouds with obj_pcd_max_points: on a noisy depth sensor a wall is a slab several centimetres
thick, so even at its ~3 cm dynamic voxel it keeps 10^5 points, and every KD-tree build and
query of fusion scales with that. Objects of interest (cups to desks) stay under the caps, so
their clouds and overlap ratios are untouched.

Open3D's legacy `PointCloud.voxel_down_sample` is used: measured on this machine (2 cores) it
is 2.5-5x faster than the tensor API and 1.3x faster than a NumPy bincount grid, e.g. a 300k
point wall at 3.2 cm: legacy 40 ms, tensor 97 ms, NumPy 53 ms; a 3k point cup: 0.34 / 1.95 /
0.64 ms.

NumPy's reductions and fancy indexing along axis 0 of an N x 3 array are slow (NumPy 2.4: the
inner loop runs over the 3 columns), so boxes are six 1-D column reductions (`bounds`, ~17x
faster for 20k points: 45 vs 750 us for the min) and row subsets use `np.take`/`np.compress`
(~8x faster than `points[index]`). Min, max and copies are exact, so the results are the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from shared.errors import ConfigError

Box = tuple[np.ndarray, np.ndarray]
"""An axis-aligned box as its (min corner, max corner), each of shape (3,)."""


@dataclass
class SampleConfig:
    """How object point clouds are thinned before and after fusion."""

    delta_sample: float = 0.01
    """Base constant delta_sample in metres; voxel = delta_sample * sqrt(bbox diagonal in m)."""
    fixed_voxel_m: Optional[float] = None
    """When set, every object uses this voxel edge (metres) instead of the dynamic one (baseline)."""
    min_voxel_m: float = 1e-4
    """Smallest voxel edge in metres; clouds whose voxel would be smaller are left as they are."""

    def __post_init__(self) -> None:
        if not self.delta_sample > 0:
            raise ConfigError(f"SampleConfig.delta_sample must be > 0 metres, got {self.delta_sample}")
        if self.fixed_voxel_m is not None and not self.fixed_voxel_m > 0:
            raise ConfigError(f"SampleConfig.fixed_voxel_m must be > 0 metres or None, got {self.fixed_voxel_m}")
        if self.min_voxel_m < 0:
            raise ConfigError(f"SampleConfig.min_voxel_m must be >= 0, got {self.min_voxel_m}")

    def voxel_size(self, points: np.ndarray, box: Optional[Box] = None) -> float:
        """The voxel edge (metres) this config gives a cloud: fixed, or dynamic from its extent
        (`box`: the cloud's (min, max) corners when the caller knows them, saving the scan)."""
        if self.fixed_voxel_m is not None:
            return float(self.fixed_voxel_m)
        return dynamic_voxel_size(points, self.delta_sample, box)


def _check_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name} must be an N x 3 array, got shape {pts.shape}")
    return pts


def bounds(points: np.ndarray) -> Box:
    """(min corner, max corner) of a non-empty N x 3 cloud, equal to `points.min(axis=0)`,
    `points.max(axis=0)` but computed per column (see the module docs for why)."""
    columns = [points[:, k] for k in range(3)]
    return np.array([c.min() for c in columns]), np.array([c.max() for c in columns])


def bbox_diagonal(points: np.ndarray, box: Optional[Box] = None) -> float:
    """Length (metres) of the diagonal of the axis-aligned box of an N x 3 cloud (0 when N < 2);
    `box`, when given, is that cloud's (min, max) corners."""
    pts = _check_points(points)
    if len(pts) == 0:
        return 0.0
    lo, hi = bounds(pts) if box is None else box
    return float(np.linalg.norm(hi - lo))


def dynamic_voxel_size(points: np.ndarray, delta_sample: float = 0.01, box: Optional[Box] = None) -> float:
    """delta_sample * sqrt(diagonal of the cloud's axis-aligned box), metres (paper eq. 1)."""
    if not delta_sample > 0:
        raise ValueError(f"delta_sample must be > 0 metres, got {delta_sample}")
    return float(delta_sample * np.sqrt(bbox_diagonal(points, box)))


def voxel_downsample(
    points: np.ndarray, colors: Optional[np.ndarray], voxel: float, min_voxel: float = 1e-4
) -> tuple[np.ndarray, np.ndarray]:
    """Average points (float64) and colours (float32 RGB 0..1) per voxel of edge `voxel` metres.

    A cloud with fewer than two points, or a voxel below `min_voxel`, comes back unchanged
    (copied). `colors` may be None: the returned colours are then an N x 3 zero array.
    """
    pts = _check_points(points)
    if colors is None:
        cols = np.zeros((len(pts), 3), dtype=np.float32)
    else:
        cols = np.asarray(colors, dtype=np.float32)
        if cols.shape != pts.shape:
            raise ValueError(f"colors must match points ({pts.shape}), got shape {cols.shape}")
    if not np.isfinite(voxel) or voxel < 0:
        raise ValueError(f"voxel must be a finite size >= 0 metres, got {voxel}")
    if len(pts) < 2 or voxel < max(min_voxel, 1e-12):
        return pts.copy(), cols.copy()
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.colors = o3d.utility.Vector3dVector(cols.astype(np.float64))
    down = cloud.voxel_down_sample(float(voxel))
    return np.asarray(down.points).copy(), np.asarray(down.colors).astype(np.float32)


def downsample(
    points: np.ndarray, colors: Optional[np.ndarray], config: SampleConfig, box: Optional[Box] = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Downsample with the voxel `config` gives this cloud (`box`: its (min, max) corners, when
    known); returns (points, colors, voxel)."""
    voxel = config.voxel_size(points, box)
    pts, cols = voxel_downsample(points, colors, voxel, config.min_voxel_m)
    return pts, cols, voxel


def draw_seed(config_seed: int, *keys: int) -> tuple[int, ...]:
    """The generator seed of one draw: the config's seed with the keys that tell draws apart (an
    object's id and observation count, a frame and segment index). Seed 0 is the keys alone, the
    draws every run made before the seed was configurable."""
    return tuple(keys) if config_seed == 0 else (int(config_seed), *keys)


def cap_points(
    points: np.ndarray, colors: np.ndarray, max_points: int, seed: Sequence[int]
) -> tuple[np.ndarray, np.ndarray]:
    """At most `max_points` of the points (0 = no cap): a uniform random subset without
    replacement from `numpy.random.default_rng(seed)`, kept in the original order."""
    if max_points < 0:
        raise ValueError(f"max_points must be >= 0 (0 = no cap), got {max_points}")
    if max_points == 0 or len(points) <= max_points:
        return points, colors
    chosen = np.random.default_rng(list(seed)).choice(len(points), size=max_points, replace=False)
    # The chosen indices in ascending order: a mask and flatnonzero beat np.sort (~0.3 ms at 20k).
    mask = np.zeros(len(points), dtype=bool)
    mask[chosen] = True
    keep = np.flatnonzero(mask)
    return np.take(points, keep, axis=0), np.take(colors, keep, axis=0)

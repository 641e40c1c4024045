"""Spatial overlap between point clouds, the measure behind fusion's theta_spa and maintenance's
merge test: the nearest-neighbour ratio ("dnnratio"), per-object cached geometry (box, sqrt of the
diagonal, a SciPy cKDTree built on first use) and the stacked candidate rows a frame is matched
against (vectorised box prefiltering)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Union

import numpy as np
from scipy.spatial import cKDTree


def nn_count(query_points: np.ndarray, tree: cKDTree, radius: float) -> int:
    """How many of `query_points` have a neighbour in `tree` at most `radius` metres away."""
    if len(query_points) == 0:
        return 0
    # The query stops searching beyond the bound, so far-apart clouds cost almost nothing.
    dist, _ = tree.query(query_points, k=1, distance_upper_bound=np.nextafter(radius, np.inf))
    return int(np.count_nonzero(dist <= radius))


def nn_ratio(query_points: np.ndarray, target: Union[cKDTree, np.ndarray], radius: float) -> float:
    """Fraction of `query_points` whose nearest neighbour in `target` is at most `radius` metres away."""
    if len(query_points) == 0:
        return 0.0
    tree = target if isinstance(target, cKDTree) else cKDTree(np.asarray(target, dtype=np.float64))
    return nn_count(query_points, tree, radius) / len(query_points)


@dataclass
class ObjectGeometry:
    """Cached per-object geometry; `tree` is built on first use."""

    lo: np.ndarray
    hi: np.ndarray
    sqrt_diag: float
    points: np.ndarray
    tree: Optional[cKDTree] = None

    @classmethod
    def of(cls, points: np.ndarray) -> ObjectGeometry:
        lo, hi = points.min(axis=0), points.max(axis=0)
        return cls(lo, hi, float(np.sqrt(np.linalg.norm(hi - lo))), points)

    def kdtree(self) -> cKDTree:
        if self.tree is None:
            # Trees are rebuilt after every merge and queried a few times: the faster,
            # unbalanced build wins (3.5 vs 6.7 ms for 20k points, queries equally fast).
            self.tree = cKDTree(self.points, balanced_tree=False, compact_nodes=False)
        return self.tree


def disjoint_best_first(scored: list[tuple]) -> list[tuple]:
    """Merge candidates `(score, id_a, id_b, ...)` by descending score (ties by the ids), leaving
    out any that shares an object with one taken before it: each object merges once per pass."""
    taken, touched = [], set()
    for item in sorted(scored, key=lambda s: (-s[0], s[1], s[2])):
        if item[1] in touched or item[2] in touched:
            continue
        taken.append(item)
        touched.update(item[1:3])
    return taken


def ratio_to(points: np.ndarray, target: ObjectGeometry, radius: float) -> float:
    """nn_ratio of `points` against a cached object; only points inside its box grown by
    `radius` can have a neighbour that close, so only those are queried (same result)."""
    inside = np.all((points >= target.lo - radius) & (points <= target.hi + radius), axis=1)
    return nn_count(points[inside], target.kdtree(), radius) / len(points)


@dataclass
class CandidateRows:
    """The global objects a frame is matched against, stacked for vectorised prefiltering."""

    ids: list[int]
    geometry: list[ObjectGeometry]
    lo: np.ndarray
    hi: np.ndarray
    sqrt_diag: np.ndarray
    embeddings: np.ndarray

    @classmethod
    def build(cls, ids: list[int], geometry: list[ObjectGeometry], embeddings: list[np.ndarray]) -> CandidateRows:
        if not ids:
            empty = np.zeros((0, 3))
            return cls([], [], empty, empty, np.zeros(0), np.zeros((0, 0), dtype=np.float32))
        return cls(
            list(ids),
            list(geometry),
            np.stack([g.lo for g in geometry]),
            np.stack([g.hi for g in geometry]),
            np.array([g.sqrt_diag for g in geometry]),
            np.stack(embeddings).astype(np.float32),
        )

    def refresh(self, row: int, geometry: ObjectGeometry, embedding: np.ndarray) -> None:
        self.geometry[row] = geometry
        self.lo[row], self.hi[row], self.sqrt_diag[row] = geometry.lo, geometry.hi, geometry.sqrt_diag
        self.embeddings[row] = embedding

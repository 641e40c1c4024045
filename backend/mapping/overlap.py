"""Spatial overlap between point clouds, the measure behind fusion's theta_spa and maintenance's
merge test: the nearest-neighbour ratio ("dnnratio"), per-object cached geometry (box, sqrt of the
diagonal, a SciPy cKDTree built on first use) and the stacked candidate rows a frame is matched
against (vectorised box prefiltering).

Boxes and box masks are computed column by column (`bounds`, `in_box`): NumPy's axis reductions
over N x 3 arrays are several times slower and give the same values (see backend/mapping/downsample.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Union

import numpy as np
from scipy.spatial import cKDTree

from backend.mapping.downsample import bounds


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
        lo, hi = bounds(points)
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


def in_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask of the rows of N x 3 `points` with lo <= p <= hi in every coordinate (the same as
    `np.all((points >= lo) & (points <= hi), axis=1)`, about 4x faster)."""
    inside = (points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0])
    for k in (1, 2):
        column = points[:, k]
        inside &= column >= lo[k]
        inside &= column <= hi[k]
    return inside


def inside_grown_box(points: np.ndarray, target: ObjectGeometry, radius: float) -> np.ndarray:
    """Mask of `points` inside the target's box grown by `radius`: only they can have a target
    point within `radius`, so their share of `points` is an upper bound of `ratio_to`."""
    return in_box(points, target.lo - radius, target.hi + radius)


def ratio_to(points: np.ndarray, target: ObjectGeometry, radius: float, inside: Optional[np.ndarray] = None) -> float:
    """nn_ratio of `points` against a cached object; only points inside its box grown by
    `radius` can have a neighbour that close, so only those are queried (same result), and
    with none inside the object's KD-tree is not built. `inside`: that mask, when known."""
    if inside is None:
        inside = inside_grown_box(points, target, radius)
    if not inside.any():
        return 0.0
    return nn_count(np.compress(inside, points, axis=0), target.kdtree(), radius) / len(points)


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


def bounded_ratio(
    points: np.ndarray, target: ObjectGeometry, radius: float, inside: np.ndarray, rejects: Callable[[float], bool]
) -> Optional[float]:
    """ratio_to(points, target, radius) (`inside`: its box mask), or None when `rejects(ratio)`.

    `rejects` must hold for every value below one it holds for: the share of points inside the
    box bounds the ratio from above, so when that share is rejected the KD-tree is neither built
    nor queried."""
    if rejects(np.count_nonzero(inside) / len(points)):
        return None
    ratio = ratio_to(points, target, radius, inside)
    return None if rejects(ratio) else ratio


def overlaps_that_can_win(
    points: np.ndarray,
    rows: CandidateRows,
    near: np.ndarray,
    radius: np.ndarray,
    cosine: np.ndarray,
    score: Callable[[np.ndarray, np.ndarray], np.ndarray],
    min_ratio: float,
    floor: float,
) -> tuple[np.ndarray, np.ndarray]:
    """theta_spa (ratio_to) of those `near` rows that can be the best match, and their mask.

    Fusion's best match is the candidate (theta_spa > 0 and >= `min_ratio`) of highest theta =
    `score(cosine, theta_spa)` (first of equal maxima) when theta > `floor`. `score` must never
    fall as theta_spa grows, so a bound of theta_spa (`bounded_ratio`) bounds theta. Rows are
    measured in descending order of the bound from their box share, and a row is dropped once its
    bound fails the candidate test, is at most `floor`, or is below the best theta measured so far
    (or equal to it from a later row, which loses the tie). The row of highest theta is never
    dropped, so the best match among the measured rows is the one among all.
    """
    n_rows = len(rows.ids)
    spatial, measured, share = np.zeros(n_rows), np.zeros(n_rows, dtype=bool), np.zeros(n_rows)
    inside = {r: inside_grown_box(points, rows.geometry[r], float(radius[r])) for r in near.tolist()}
    for r, mask in inside.items():
        share[r] = np.count_nonzero(mask) / len(points)
    best_theta, best_row = -np.inf, n_rows

    def theta_of(r: int, ratio: float) -> float:
        # elementwise the same arithmetic as scoring all rows at once, so values compare exactly
        return float(score(cosine[r : r + 1], np.array([ratio]))[0])

    def loses(r: int, ratio: float) -> bool:
        theta = theta_of(r, ratio)
        beaten = theta < best_theta or (theta == best_theta and r > best_row)
        return ratio <= 0 or ratio < min_ratio or theta <= floor or beaten

    upper = score(cosine, share)
    for r in near[np.argsort(-upper[near], kind="stable")].tolist():
        ratio = bounded_ratio(points, rows.geometry[r], float(radius[r]), inside[r], lambda v, r=r: loses(r, v))
        if ratio is not None:
            spatial[r], measured[r] = ratio, True
            theta = theta_of(r, ratio)
            if theta > best_theta or (theta == best_theta and r < best_row):
                best_theta, best_row = theta, r
    return spatial, measured

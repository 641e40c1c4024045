"""Which pairs of objects are close enough to be related (paper section 3.3, "connectivity").

ConceptGraphs connects two objects when their clouds overlap under a fixed nearest-neighbour
radius. The paper replaces the fixed radius by one aligned with its dynamic downsampling
(backend/mapping/downsample.py): each object's cloud is thinned to a voxel of
delta_sample * sqrt(diag), so the point spacing, and with it every distance measured between two
clouds, scales with the objects' sizes. Fusion (backend/mapping/fusion.py) uses the pair's mean
spacing

    delta_nn(a, b) = delta_sample * (sqrt(diag_a) + sqrt(diag_b)) / 2          metres

as its "same surface" radius. delta_sample is the mapping's knob (`SampleConfig.delta_sample`,
`--fusion.sample.delta-sample`); the build passes it in, so the candidates and the geometric
judge's "near" measure with the spacing the clouds were thinned to. A relation needs more room
than that: a mug on a desk touches it, but a chair 20 cm from the desk is still "near". We
therefore call a and b candidates when the smallest distance between their points is at most

    threshold(a, b) = gap_multiple * delta_nn(a, b) + floor_m

`gap_multiple` (default 20) counts how many point spacings of empty space may separate two
related objects: about 0.13 m between two cups (diagonal 0.17 m, delta_nn ~ 4 mm), about 0.29 m
between two pieces of furniture (diagonal 1.5 m, delta_nn ~ 12 mm), so the reach grows with the
objects as their sampling does. `floor_m` (default 0.05 m) keeps contact visible when depth
noise and pose error open a gap of a few centimetres between surfaces that touch, at any size.
Support, containment and part-whole need contact, so any multiple of at least 1 finds them; the
multiple only sets how far "near" reaches, and each extra pair costs a relation call (an LLM
request on a real endpoint). Measured on the synthetic kitchen (seed 7, 44 objects; see
tests/test_edges.py), multiples 10 / 20 / 30 / 40 give 67 / 76 / 95 / 105 candidates, all 28
ground-truth on/in/part-of pairs every time, and 39 / 48 / 67 / 76 of the 104 pairs its
generator calls "near" (boxes up to 0.5 m apart). 20 keeps the pairs a reader of the graph
would call neighbours and leaves the farther ones out.

Cost: an axis-aligned-box test (vectorised over all pairs, a lower bound of the point distance,
so it drops no true candidate) leaves few pairs; each is measured with a SciPy cKDTree query
bounded by the pair's threshold. Each object then keeps only its `max_pairs_per_object` nearest
candidates; a pair survives when either object keeps it, so a table keeps every mug that rests
on it while the total stays below n_objects * max_pairs_per_object.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from backend.mapping.downsample import SampleConfig
from backend.types import ObjectSummary
from shared.errors import ConfigError


def mapping_delta_sample(delta_sample: float | None) -> float:
    """`delta_sample`, or the mapping's default (SampleConfig.delta_sample) when None; metres, > 0."""
    value = SampleConfig().delta_sample if delta_sample is None else float(delta_sample)
    if not value > 0:
        raise ValueError(f"delta_sample must be > 0 metres, got {value}")
    return value


@dataclass
class EdgeCandidateConfig:
    """How candidate pairs for relation edges are found (delta_sample comes from the mapping, see the module docs)."""

    gap_multiple: float = 20.0
    """Point spacings delta_nn of empty space allowed between two related objects (see module docs)."""
    floor_m: float = 0.05
    """Distance in metres added to every pair's threshold, for depth noise and pose error between touching surfaces."""
    max_pairs_per_object: int = 8
    """Each object keeps its nearest this many candidates; a pair is kept when either object keeps it (0 = no cap)."""

    def __post_init__(self) -> None:
        if not self.gap_multiple >= 0:
            raise ConfigError(f"EdgeCandidateConfig.gap_multiple must be >= 0, got {self.gap_multiple}")
        if not self.floor_m >= 0:
            raise ConfigError(f"EdgeCandidateConfig.floor_m must be >= 0 metres, got {self.floor_m}")
        if self.max_pairs_per_object < 0:
            raise ConfigError(f"EdgeCandidateConfig.max_pairs_per_object must be >= 0 (0 = no cap), got {self.max_pairs_per_object}")

    def threshold(self, extent_a: np.ndarray, extent_b: np.ndarray, delta_sample: float | None = None) -> np.ndarray:
        """gap_multiple * delta_nn + floor_m, metres, for box extents (3,) or (N, 3) each; `delta_sample`:
        the mapping's (SampleConfig.delta_sample, its default when None)."""
        delta_sample = mapping_delta_sample(delta_sample)
        diag_a = np.linalg.norm(np.asarray(extent_a, dtype=np.float64), axis=-1)
        diag_b = np.linalg.norm(np.asarray(extent_b, dtype=np.float64), axis=-1)
        delta_nn = delta_sample * (np.sqrt(diag_a) + np.sqrt(diag_b)) / 2.0
        return self.gap_multiple * delta_nn + self.floor_m


@dataclass(frozen=True)
class CandidatePair:
    """Two objects (indices into the list given to `find_candidates`, i < j) and how far apart they are."""

    i: int
    j: int
    distance_m: float
    """Smallest point-to-point distance (box distance for objects without points), metres."""
    threshold_m: float
    """The pair's threshold, metres."""


def _boxes(objects: Sequence[ObjectSummary]) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = [], []
    for obj in objects:
        center = np.asarray(obj.center, dtype=np.float64)
        extent = np.asarray(obj.extent, dtype=np.float64)
        if center.shape != (3,) or extent.shape != (3,):
            raise ValueError(f"object {obj.id}: center and extent must be 3-vectors, got {center.shape} and {extent.shape}")
        if not (np.all(np.isfinite(center)) and np.all(np.isfinite(extent)) and np.all(extent >= 0)):
            raise ValueError(f"object {obj.id}: center {center.tolist()} / extent {extent.tolist()} must be finite, extent >= 0")
        lo.append(center - extent / 2.0)
        hi.append(center + extent / 2.0)
    return np.array(lo).reshape(-1, 3), np.array(hi).reshape(-1, 3)


def box_distances(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """N x N Euclidean distances between axis-aligned boxes (0 where they touch or overlap)."""
    gap = np.maximum(0.0, np.maximum(lo[None, :, :] - hi[:, None, :], lo[:, None, :] - hi[None, :, :]))
    return np.linalg.norm(gap, axis=2)


def _points(obj: ObjectSummary) -> np.ndarray | None:
    if obj.points is None:
        return None
    pts = np.asarray(obj.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"object {obj.id}: points must be N x 3, got shape {pts.shape}")
    return pts if len(pts) else None


def cloud_distance(a: np.ndarray, b: np.ndarray, bound: float = np.inf, tree_b: cKDTree | None = None) -> float:
    """Smallest distance between two N x 3 clouds in metres; inf when it exceeds `bound`."""
    tree = tree_b if tree_b is not None else cKDTree(b)
    dist, _ = tree.query(a, k=1, distance_upper_bound=np.nextafter(bound, np.inf) if np.isfinite(bound) else np.inf)
    return float(np.min(dist))


def find_candidates(objects: Sequence[ObjectSummary], config: EdgeCandidateConfig | None = None,
                    delta_sample: float | None = None) -> list[CandidatePair]:
    """Pairs of objects whose points come within the pair's dynamic threshold, nearest-capped.

    Objects without points are measured by their boxes. Sorted by (i, j). `delta_sample`: the
    mapping's (SampleConfig.delta_sample; its default when None).
    """
    config = config or EdgeCandidateConfig()
    n = len(objects)
    if n < 2:
        return []
    lo, hi = _boxes(objects)
    extents = hi - lo
    thresholds = config.threshold(extents[:, None, :], extents[None, :, :], delta_sample)
    box_gap = box_distances(lo, hi)
    ii, jj = np.nonzero(np.triu(box_gap <= thresholds, k=1))
    clouds = [_points(o) for o in objects]
    trees: dict[int, cKDTree] = {}
    found: list[CandidatePair] = []
    for i, j in zip(ii.tolist(), jj.tolist()):
        bound = float(thresholds[i, j])
        if clouds[i] is None or clouds[j] is None:
            distance = float(box_gap[i, j])
        else:
            # Query the smaller cloud against the larger one's tree, built once per object.
            small, large = (i, j) if len(clouds[i]) <= len(clouds[j]) else (j, i)
            if large not in trees:
                trees[large] = cKDTree(clouds[large])
            distance = cloud_distance(clouds[small], clouds[large], bound, trees[large])
        if distance <= bound:
            found.append(CandidatePair(i, j, distance, bound))
    return _cap_per_object(found, n, config.max_pairs_per_object)


def _cap_per_object(pairs: list[CandidatePair], n: int, cap: int) -> list[CandidatePair]:
    if cap == 0:
        return sorted(pairs, key=lambda p: (p.i, p.j))
    by_object: list[list[CandidatePair]] = [[] for _ in range(n)]
    for pair in pairs:
        by_object[pair.i].append(pair)
        by_object[pair.j].append(pair)
    kept: set[tuple[int, int]] = set()
    for own in by_object:
        # Ties broken by the pair's indices, so the result never depends on the search order.
        own.sort(key=lambda p: (p.distance_m, p.i, p.j))
        kept.update((p.i, p.j) for p in own[:cap])
    return sorted((p for p in pairs if (p.i, p.j) in kept), key=lambda p: (p.i, p.j))


def candidate_pairs(objects: Sequence[ObjectSummary], config: EdgeCandidateConfig | None = None,
                    delta_sample: float | None = None) -> list[tuple[int, int]]:
    """Index pairs (i, j), i < j, of the objects that may be related; see `find_candidates`."""
    return [(p.i, p.j) for p in find_candidates(objects, config, delta_sample)]

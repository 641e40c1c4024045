"""Incremental 3D object fusion: the paper's Algorithm 1 ("3D Object Fusion with dynamic threshold").

For each local object i of frame t and each global object j:

    theta_sem(i, j) = f_i . f_j / 2 + 1/2                                   in [0, 1]
    delta_nn(i, j)  = delta_sample * (sqrt(diag_i) + sqrt(diag_j)) / 2     metres
    theta_spa(i, j) = dnnratio: fraction of i's points whose nearest point of j is within delta_nn
    theta(i, j)     = theta_sem + theta_spa                                 in [0, 2]

i merges into the j of highest theta when that theta > delta_sim (0.45), else it becomes a new
object. Merging unions the points and re-downsamples them with the merged object's own dynamic
voxel, and averages the embeddings by observation count.

Two things in the paper do not agree, and this module follows Algorithm 1:
- Section 3.1 calls theta_sem "the cosine similarity", Algorithm 1 rescales it to f.f/2 + 1/2.
  Algorithm 1 starts max_similarity at 0 and sums two terms each in [0, 1], so theta is in
  [0, 2] and delta_sim = 0.45 is a threshold on that sum.
- Read literally, theta_sem alone (0.5 for orthogonal embeddings) already exceeds 0.45, so any
  two objects anywhere in the map would merge. `FusionConfig.require_overlap` (default True)
  makes a global object a candidate only when theta_spa > 0, i.e. some local point lies within
  delta_nn of it; set it False for the literal reading.
- Even "some overlap" is too weak: an object touching another (a desk's legs on the floor, a
  mug on the desk) has a few percent of its points within delta_nn of its support, and
  theta = 0.5 + 0.03 > 0.45 then merges the first view of the desk into the floor; every later
  view of the desk overlaps that grown floor and follows it. The paper leaves the candidate
  test open; we require theta_spa >= `min_overlap_ratio` (default 0.2). Measured on a 30 s
  capture of the synthetic office (stride 15, simulated providers, gate in place), candidate
  pairs of two different ground-truth instances had theta_spa <= 0.09 in 99% of cases; the first
  views of desks, cabinets, keyboards and mice touched their supports at 0.001-0.10; with a
  gate of 0.1 recall went from 0.35 to 0.54 there (the rest was depth range, see the pipeline)
  and no object merged into its support. delta_sim = 0.45 is kept as the threshold on the sum.
- The gate is 0.2 because the tail of that distribution is made of parts flush with a larger
  neighbour: the drawer fronts of the office desk overlap the desk's front panel by 0.1-0.2 at
  delta_nn, and whether they cleared a gate of 0.1 depended on how densely the desk was sampled
  (on the 648-frame office lap both drawers merged into the desk once global clouds were not
  capped). 0.2 is also the floor the ConceptGraphs rule has built in: its sim_sum,
  overlap + cosine > 1.2 with cosine <= 1, never merges below an overlap of 0.2. On 108 s laps
  of the three synthetic scenes (seed 7, 6 Hz, capped and uncapped clouds) recall with 0.2 was
  never lower than with 0.1 and higher in three of six runs (the drawers, a kitchen handle), for
  one more duplicate in two runs and one fewer in one.

With detector labels (the YOLOX default; SAM and the simulated segmenter give none), a labelled
local object is a candidate only for global objects whose most frequent label is its own, and an
unlabelled one (a class-agnostic RGB-D segment) only for global objects without label votes
(`keep_detector_labels_apart`). The second half is for real frames: on the 7-Scenes kitchen an
RGB-D segment of floor, chair legs and cabinet (2.1 x 2.1 x 1.15 m) started an object in frame 0,
and over the capture four chairs' detections and every segment touching it joined it, into one
4.9 x 2.8 x 1.8 m object voted "chair". Without it the cups of the 7-Scenes kitchen
ended in the table: a mug's mask reaches the table top around its base, theta_spa against the
table reached 0.3-0.5 and theta_sem (0.8-0.9 for "cup" against "dining table" with the
appearance-and-label embedding) did not separate them; once one view had merged, the table held
mug-shaped points and every later view of the mug overlapped it at 0.7-0.97.

Within one frame, local objects are matched in order against the objects that existed before
the frame (Algorithm 1 iterates over O_{t-1}); objects already grown by an earlier local object
of the same frame are matched in their grown state. Objects created in the frame are not
candidates for the frame's other segments unless `match_objects_created_this_frame`.

Speed: global clouds are capped at `max_points_per_object` (a seeded random subset, see
`downsample.cap_points`) so walls and floors, slabs thickened by depth noise, do not make each
KD-tree build and query cost 10^5 points; candidates are prefiltered by axis-aligned box overlap expanded by delta_nn (beyond it
dnnratio is exactly 0, so the prefilter changes no result), only those that can still be the
best match are measured (`overlap.overlaps_that_can_win`, same match), and each global object
keeps a SciPy cKDTree that is rebuilt only after its points change. A merged cloud's voxel comes
from the union of the two boxes already known, not from a scan of the stacked points.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Literal, Optional, Union

import numpy as np

from backend.mapping.baseline import FixedVoxelConfig, FixedVoxelPolicy
from backend.mapping.downsample import Box, SampleConfig, bounds, cap_points, downsample, draw_seed
from backend.mapping.objects import Crop, LocalObject, MapObject
from backend.mapping.overlap import CandidateRows, ObjectGeometry, nn_count, nn_ratio, overlaps_that_can_win, ratio_to
from shared.errors import ConfigError

__all__ = ["FusionConfig", "FusionStats", "ObjectMap", "DynamicPolicy", "make_object_map", "nn_count", "nn_ratio", "top_crops"]


@dataclass
class FusionConfig:
    """How local objects are fused into the global object map."""

    method: Literal["dynamic", "fixed_voxel"] = "dynamic"
    """"dynamic": the paper's Algorithm 1; "fixed_voxel": the ConceptGraphs baseline (see `fixed_voxel`)."""
    delta_sim: float = 0.45
    """Merge threshold on theta = theta_sem + theta_spa (a sum in [0, 2]); the paper's default."""
    sample: SampleConfig = field(default_factory=SampleConfig)
    """Dynamic downsampling; its delta_sample also scales the nearest-neighbour radius delta_nn."""
    use_semantic: bool = True
    """Add theta_sem to theta; False fuses on geometry alone (theta = theta_spa)."""
    require_overlap: bool = True
    """Only global objects with theta_spa > 0 and >= min_overlap_ratio are candidates (False: Algorithm 1 read literally)."""
    min_overlap_ratio: float = 0.2
    """Smallest theta_spa (share of the local points within delta_nn) that makes a global object a candidate
    (0.2: as the ConceptGraphs rule implies, see the module docstring)."""
    keep_detector_labels_apart: bool = True
    """A local object is a candidate only for global objects of its kind: labelled ones whose most frequent label is its own, or (unlabelled) ones without label votes."""
    max_points_per_object: int = 20000
    """Cap on a global object's points after each re-downsampling, a seeded random subset (0 = no cap)."""
    seed: int = 0
    """Seed of that random subset (with the object's id and observation count)."""
    top_k_crops: int = 5
    """Crops kept per object, the most confident first."""
    match_objects_created_this_frame: bool = False
    """Let a frame's segments merge into objects created earlier in the same frame."""
    fixed_voxel: FixedVoxelConfig = field(default_factory=FixedVoxelConfig)
    """Parameters of the fixed-voxel baseline (used when method is "fixed_voxel")."""

    def __post_init__(self) -> None:
        if self.method not in ("dynamic", "fixed_voxel"):
            raise ConfigError(f"FusionConfig.method must be 'dynamic' or 'fixed_voxel', got {self.method!r}")
        if not 0.0 <= self.min_overlap_ratio <= 1.0:
            raise ConfigError(f"FusionConfig.min_overlap_ratio must be in [0, 1], got {self.min_overlap_ratio}")
        if self.max_points_per_object < 0:
            raise ConfigError(f"FusionConfig.max_points_per_object must be >= 0 (0 = no cap), got {self.max_points_per_object}")
        if self.top_k_crops < 1:
            raise ConfigError(f"FusionConfig.top_k_crops must be >= 1, got {self.top_k_crops}")

    def sample_config(self) -> SampleConfig:
        """The downsampling that local extraction must use so its clouds match this method."""
        return self.sample if self.method == "dynamic" else FixedVoxelPolicy(self.fixed_voxel).sample


class DynamicPolicy:
    """Fusion rules of Algorithm 1: dynamic voxel, dynamic nn radius, theta_sem + theta_spa."""

    name = "dynamic"

    def __init__(self, config: FusionConfig) -> None:
        self.sample = config.sample
        self.threshold = float(config.delta_sim)
        self.use_semantic = config.use_semantic

    def nn_radius(self, sqrt_diag_local: float, sqrt_diag_global: np.ndarray) -> np.ndarray:
        """delta_nn = delta_sample * (sqrt(diag_local) + sqrt(diag_global)) / 2, metres."""
        return self.sample.delta_sample * (sqrt_diag_local + np.asarray(sqrt_diag_global, dtype=np.float64)) / 2.0

    def score(self, cosine: np.ndarray, spatial: np.ndarray) -> np.ndarray:
        """theta per row; never falls as `spatial` grows, which fusion's pruning relies on (as
        FixedVoxelPolicy's: its weight 1 + phys_bias is >= 0)."""
        semantic = np.asarray(cosine) / 2.0 + 0.5 if self.use_semantic else 0.0
        return semantic + np.asarray(spatial)


Policy = Union[DynamicPolicy, FixedVoxelPolicy]


@dataclass
class FusionStats:
    """Counters of the last `integrate` call, for benchmarks and logs."""

    local_objects: int = 0
    merged: int = 0
    created: int = 0
    nn_tests: int = 0
    """Candidate pairs that survived the box prefilter (those whose dnnratio could be needed)."""

    def add(self, other: FusionStats) -> None:
        self.local_objects += other.local_objects
        self.merged += other.merged
        self.created += other.created
        self.nn_tests += other.nn_tests


def _unit(vector: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(vector, dtype=np.float32).reshape(-1)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"{what} must be a finite non-zero vector, got norm {norm}")
    return v / norm


def top_crops(crops: list[Crop], k: int) -> list[Crop]:
    """The k most confident crops, best first (ties keep the earlier crop first)."""
    return sorted(crops, key=lambda c: -c.confidence)[:k]


class ObjectMap:
    """The global object list, grown frame by frame with `integrate`."""

    def __init__(self, config: Optional[FusionConfig] = None) -> None:
        self.config = config or FusionConfig()
        self.policy: Policy = (
            DynamicPolicy(self.config) if self.config.method == "dynamic" else FixedVoxelPolicy(self.config.fixed_voxel)
        )
        self._objects: dict[int, MapObject] = {}
        self._seen_labels = False
        """Whether any local object so far had a detector label (without labels, kinds need no test)."""
        self._geometry: dict[int, ObjectGeometry] = {}
        self._next_id = 0
        self.stats = FusionStats()
        self.totals = FusionStats()
        """The counters summed over every `integrate` call."""

    # views -------------------------------------------------------------------------
    @property
    def objects(self) -> list[MapObject]:
        """The global objects, in creation order."""
        return list(self._objects.values())

    def __len__(self) -> int:
        return len(self._objects)

    def get(self, object_id: int) -> MapObject:
        try:
            return self._objects[object_id]
        except KeyError:
            raise KeyError(f"no object with id {object_id} in the map") from None

    def object_voxel_size(self, object_id: int) -> float:
        """The voxel edge (metres) this map's method gives one of its objects, from its cached box."""
        geo = self.geometry(object_id)
        return self.policy.sample.voxel_size(geo.points, (geo.lo, geo.hi))

    def geometry(self, object_id: int) -> ObjectGeometry:
        geo = self._geometry.get(object_id)
        if geo is None:
            geo = self._geometry[object_id] = ObjectGeometry.of(self.get(object_id).points)
        return geo

    def nn_radius(self, id_a: int, id_b: int) -> float:
        """The nearest-neighbour radius between two of the map's objects, metres."""
        return float(self.policy.nn_radius(self.geometry(id_a).sqrt_diag, np.array([self.geometry(id_b).sqrt_diag]))[0])

    def overlap_radius(self, id_a: int, id_b: int, min_radius_m: float = 0.0) -> float:
        """The radius maintenance measures two objects' overlap at: their nn radius, at least `min_radius_m`."""
        return max(self.nn_radius(id_a, id_b), min_radius_m)

    def near_pairs(self, min_radius_m: float = 0.0) -> list[tuple[int, int]]:
        """Pairs (a, b), a < b, whose boxes overlap once grown by their nn radius (at least `min_radius_m`)."""
        ids = list(self._objects)
        if len(ids) < 2:
            return []
        geos = [self.geometry(i) for i in ids]
        lo = np.stack([g.lo for g in geos])
        hi = np.stack([g.hi for g in geos])
        sd = np.array([g.sqrt_diag for g in geos])
        radius = np.maximum(np.stack([self.policy.nn_radius(s, sd) for s in sd]), min_radius_m)
        touching = np.all(
            (lo[:, None, :] - radius[:, :, None] <= hi[None, :, :]) & (hi[:, None, :] + radius[:, :, None] >= lo[None, :, :]),
            axis=2,
        )
        a_idx, b_idx = np.nonzero(np.triu(touching, k=1))
        return [(ids[a], ids[b]) for a, b in zip(a_idx, b_idx)]

    # fusion (Algorithm 1) ----------------------------------------------------------------
    def integrate(self, local_objects: list[LocalObject], frame_index: int) -> list[int]:
        """Fuse one frame's local objects; returns, per local object in order, the id it merged into or created."""
        self.stats = FusionStats(local_objects=len(local_objects))
        candidate_ids = list(self._objects)
        rows = self._candidate_rows(candidate_ids)
        result: list[int] = []
        for index, local in enumerate(local_objects):
            points, embedding = self._check_local(local, index)
            box = bounds(points)
            best_row = self._best_match(points, box, embedding, rows, local.label)
            if best_row is None:
                obj = self._create(local, points, embedding, frame_index)
                if self.config.match_objects_created_this_frame:
                    candidate_ids.append(obj.id)
                    rows = self._candidate_rows(candidate_ids)
                self.stats.created += 1
            else:
                obj = self._merge_local(self._objects[rows.ids[best_row]], local, box, embedding, frame_index)
                rows.refresh(best_row, self.geometry(obj.id), obj.embedding)
                self.stats.merged += 1
            result.append(obj.id)
        self.totals.add(self.stats)
        return result

    def _check_local(self, local: LocalObject, index: int) -> tuple[np.ndarray, np.ndarray]:
        points = np.asarray(local.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"local object {index} must have a non-empty N x 3 point array, got shape {points.shape}")
        embedding = _unit(local.embedding, f"local object {index}'s embedding")
        if self._objects:
            dim = len(next(iter(self._objects.values())).embedding)
            if len(embedding) != dim:
                raise ValueError(f"local object {index}'s embedding has {len(embedding)} dims, the map's objects have {dim}")
        return points, embedding

    def _candidate_rows(self, ids: list[int]) -> CandidateRows:
        return CandidateRows.build(ids, [self.geometry(i) for i in ids], [self._objects[i].embedding for i in ids])

    def _label_allows(self, label: Optional[str], object_id: int) -> bool:
        if not self.config.keep_detector_labels_apart:
            return True
        votes = self._objects[object_id].labels
        if label is None or not votes:
            return label is None and not votes
        return votes.most_common(1)[0][0] == label

    def _best_match(
        self, points: np.ndarray, box: Box, embedding: np.ndarray, rows: CandidateRows, label: Optional[str] = None
    ) -> Optional[int]:
        """The row of the best candidate for the local `points` (whose box is `box`), or None."""
        if len(rows.ids) == 0:
            return None
        lo_l, hi_l = box
        sqrt_diag_l = float(np.sqrt(np.linalg.norm(hi_l - lo_l)))
        radius = self.policy.nn_radius(sqrt_diag_l, rows.sqrt_diag)
        near = np.all((rows.lo - radius[:, None] <= hi_l) & (rows.hi + radius[:, None] >= lo_l), axis=1)
        if self.config.keep_detector_labels_apart and (label is not None or self._seen_labels):
            near &= np.array([self._label_allows(label, i) for i in rows.ids])
        self.stats.nn_tests += int(np.count_nonzero(near))
        cosine = rows.embeddings @ embedding
        if self.config.require_overlap:  # only rows that can still win are measured: the same match
            floor, min_ratio = max(self.policy.threshold, 0.0), self.config.min_overlap_ratio
            spatial, measured = overlaps_that_can_win(
                points, rows, np.flatnonzero(near), radius, cosine, self.policy.score, min_ratio, floor
            )
            candidate = measured & (spatial > 0) & (spatial >= min_ratio)
        else:
            spatial = np.zeros(len(rows.ids))
            for r in np.flatnonzero(near):
                spatial[r] = ratio_to(points, rows.geometry[r], float(radius[r]))
            candidate = np.ones(len(rows.ids), dtype=bool)
        if not candidate.any():
            return None
        score = np.where(candidate, self.policy.score(cosine, spatial), -np.inf)
        best = int(np.argmax(score))  # first of equal maxima, as Algorithm 1's strict ">" scan
        # Algorithm 1 starts max_similarity at 0: a best score <= 0 leaves best_match None.
        if score[best] > 0.0 and score[best] > self.policy.threshold:
            return best
        return None

    def _new_id(self) -> int:
        new_id = self._next_id
        self._next_id += 1
        return new_id

    def _create(self, local: LocalObject, points: np.ndarray, embedding: np.ndarray, frame_index: int) -> MapObject:
        self._seen_labels = self._seen_labels or local.label is not None
        obj = MapObject(
            id=self._new_id(),
            points=points.copy(),
            colors=np.asarray(local.colors, dtype=np.float32).copy(),
            embedding=embedding,
            n_observations=1,
            crops=[local.crop],
            labels=Counter([local.label] if local.label is not None else []),
            first_frame=frame_index,
            last_frame=frame_index,
            segments=[local.segment],
        )
        self._objects[obj.id] = obj
        return obj

    def _merge_local(
        self, obj: MapObject, local: LocalObject, box: Box, embedding: np.ndarray, frame_index: int
    ) -> MapObject:
        union_box = self._union_box(self.geometry(obj.id), box)
        self._set_points(obj, np.vstack([obj.points, local.points]), np.vstack([obj.colors, local.colors]), union_box)
        # The paper's moving average weights the global embedding by its observation count;
        # re-normalising keeps later dot products true cosine similarities.
        n = obj.n_observations
        obj.embedding = _unit(n * obj.embedding + embedding, f"object {obj.id}'s averaged embedding")
        obj.n_observations = n + 1
        obj.crops = top_crops(obj.crops + [local.crop], self.config.top_k_crops)
        if local.label is not None:
            obj.labels[local.label] += 1
        obj.segments.append(local.segment)
        obj.first_frame = min(obj.first_frame, frame_index)
        obj.last_frame = max(obj.last_frame, frame_index)
        return obj

    @staticmethod
    def _union_box(geo: ObjectGeometry, box: Box) -> Box:
        # Min and max are exact: equal to the box of the stacked clouds.
        return np.minimum(geo.lo, box[0]), np.maximum(geo.hi, box[1])

    def _set_points(self, obj: MapObject, points: np.ndarray, colors: np.ndarray, box: Optional[Box] = None) -> None:
        """Re-downsample and cap `points` (whose box is `box`, when known) as the object's cloud."""
        pts, cols, _ = downsample(points, colors, self.policy.sample, box)
        obj.points, obj.colors = cap_points(pts, cols, self.config.max_points_per_object,
                                            draw_seed(self.config.seed, obj.id, obj.n_observations))
        self._geometry.pop(obj.id, None)

    # edits used by maintenance ----------------------------------------------------------
    def replace_points(self, object_id: int, points: np.ndarray, colors: np.ndarray) -> None:
        """Replace an object's cloud as given (no re-downsampling), e.g. after denoising."""
        if len(points) == 0:
            raise ValueError(f"object {object_id} cannot be given an empty point cloud")
        obj = self.get(object_id)
        obj.points = np.asarray(points, dtype=np.float64)
        obj.colors = np.asarray(colors, dtype=np.float32)
        self._geometry.pop(object_id, None)

    def merge_objects(self, keep_id: int, absorb_id: int) -> MapObject:
        """Fold object `absorb_id` into `keep_id` (embeddings weighted by observation counts) and drop it."""
        if keep_id == absorb_id:
            raise ValueError(f"cannot merge object {keep_id} into itself")
        keep, gone = self.get(keep_id), self.get(absorb_id)
        gone_geo = self.geometry(absorb_id)
        union_box = self._union_box(self.geometry(keep_id), (gone_geo.lo, gone_geo.hi))
        self._set_points(keep, np.vstack([keep.points, gone.points]), np.vstack([keep.colors, gone.colors]), union_box)
        n1, n2 = keep.n_observations, gone.n_observations
        keep.embedding = _unit(n1 * keep.embedding + n2 * gone.embedding, f"object {keep_id}'s merged embedding")
        keep.n_observations = n1 + n2
        keep.crops = top_crops(keep.crops + gone.crops, self.config.top_k_crops)
        keep.labels.update(gone.labels)
        keep.segments.extend(gone.segments)
        keep.first_frame = min(keep.first_frame, gone.first_frame)
        keep.last_frame = max(keep.last_frame, gone.last_frame)
        self.remove([absorb_id])
        return keep

    def remove(self, object_ids: list[int]) -> None:
        """Drop objects from the map (unknown ids raise KeyError)."""
        for object_id in object_ids:
            self.get(object_id)
            del self._objects[object_id]
            self._geometry.pop(object_id, None)


def make_object_map(config: Optional[FusionConfig] = None) -> ObjectMap:
    """An ObjectMap running the method `config.method` selects."""
    return ObjectMap(config or FusionConfig())

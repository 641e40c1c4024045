"""Mapping quality against the synthetic world's ground truth.

Each fused object records the frame segments it was fused from (`MapObject.segments`); the
simulation's side channel (backend/simulated/truth.py) knows the ground-truth instance ids under
each segment's mask (simulated captures record the instance image on /sim/instance), and sums
them per object into votes. An object is matched to the instance holding the majority of its
votes, if that majority is at least `min_purity` of them. Against the objects of interest that
the capture actually saw (at least `min_visible_pixels` pixels in some frame; the side channel
counts only pixels whose depth is inside local extraction's range, since an object seen only
beyond max_depth_m has no 3D points to map; `SimulationTruth.seen_pixels_any_depth` gives the
count over all pixels):

- recall: the share of those ground-truth objects that at least one fused object matches;
- duplicates: fused objects matched to an instance that another fused object already matches
  (counted per instance as matches - 1), as a share of the ground-truth objects seen;
- impure: fused objects without a majority instance (merged blobs), and background objects
  (matched to the floor, walls or ceiling), reported separately.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Sequence

from backend.mapping.objects import MapObject
from backend.simulated.truth import SimulationTruth


@dataclass
class MappingMetrics:
    """How well the fused objects cover the ground truth."""

    ground_truth_seen: int
    """Objects of interest the capture saw."""
    matched: int
    """Of those, matched by at least one fused object."""
    recall: float
    duplicates: int
    duplicate_rate: float
    """duplicates / ground_truth_seen."""
    fused_objects: int
    background_objects: int
    impure_objects: int
    missed: list[str] = field(default_factory=list)
    """'id: category' of the seen objects no fused object matches."""

    def summary(self) -> str:
        return (f"recall {self.recall:.3f} ({self.matched}/{self.ground_truth_seen}), duplicates {self.duplicates} "
                f"({self.duplicate_rate:.1%}), {self.fused_objects} fused objects "
                f"({self.background_objects} background, {self.impure_objects} impure)")


def evaluate_mapping(objects: Sequence[MapObject], truth: SimulationTruth,
                     min_visible_pixels: int = 200, min_purity: float = 0.5) -> MappingMetrics:
    """`truth`: the side channel that watched the mapping of `objects` (its seen pixels and votes)."""
    interest = {o.id: o for o in truth.world.objects_of_interest()}
    seen = {i for i, n in truth.seen_pixels.items() if i in interest and n >= min_visible_pixels}
    matches: Counter = Counter()
    background = impure = 0
    for obj in objects:
        instance = truth.majority_instance(obj, min_purity)
        if instance is None:
            impure += 1
        elif instance not in interest:
            background += 1
        else:
            matches[instance] += 1
    matched = {i for i in seen if matches[i] > 0}
    duplicates = sum(n - 1 for i, n in matches.items() if n > 1)
    denominator = max(len(seen), 1)
    return MappingMetrics(
        ground_truth_seen=len(seen),
        matched=len(matched),
        recall=len(matched) / denominator,
        duplicates=duplicates,
        duplicate_rate=duplicates / denominator,
        fused_objects=len(objects),
        background_objects=background,
        impure_objects=impure,
        missed=sorted(f"{i}: {interest[i].category}" for i in seen - matched),
    )

"""Objects as mapping sees them: one frame's local observation, and the fused global object."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np


class SegmentRef(NamedTuple):
    """Which segment of which frame: the frame's stamp and the segment's index in the segmenter's
    output for that frame. Lets review (and evaluation, afterwards) trace an object to what it was
    fused from."""

    stamp_ns: int
    index: int


@dataclass
class Crop:
    """One view of an object in one frame, kept for captioning and review."""

    frame_index: int
    stamp_ns: int
    box_xyxy: tuple[int, int, int, int]
    confidence: float
    """Segmentation confidence: the top-k crops of an object are the k most confident."""
    view_direction: np.ndarray
    """Unit vector from the camera centre to the object's centroid, map frame."""
    image: Optional[np.ndarray] = None
    """The crop's RGB pixels (H x W x 3 uint8), or None when only its box is kept."""
    mask: Optional[np.ndarray] = None
    """The segment's mask within the crop (H x W bool), or None."""
    label: Optional[str] = None
    """The class the segmenter's detector gave this segment (its score is `confidence`), or None
    for a class-agnostic segment."""


@dataclass
class LocalObject:
    """One segment of one frame lifted to 3D (after depth filtering and outlier removal)."""

    points: np.ndarray
    """N x 3 float64, map frame, metres (already dynamically downsampled)."""
    colors: np.ndarray
    """N x 3 float32 RGB in 0..1."""
    embedding: np.ndarray
    """Unit-norm semantic embedding f."""
    crop: Crop
    segment: SegmentRef
    """The frame segment this object was lifted from."""
    label: Optional[str] = None


@dataclass
class MapObject:
    """A fused global object."""

    id: int
    points: np.ndarray
    """N x 3 float64, map frame."""
    colors: np.ndarray
    """N x 3 float32 in 0..1."""
    embedding: np.ndarray
    """Observation-count-weighted mean of the local embeddings, re-normalised."""
    n_observations: int = 1
    crops: list[Crop] = field(default_factory=list)
    """The top-k crops by confidence, best first."""
    labels: Counter = field(default_factory=Counter)
    """Provider labels seen, with counts."""
    first_frame: int = 0
    last_frame: int = 0
    segments: list[SegmentRef] = field(default_factory=list)
    """Every frame segment fused into this object, in the order fusion took them."""

    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned (min corner, max corner)."""
        return self.points.min(axis=0), self.points.max(axis=0)

    def center(self) -> np.ndarray:
        lo, hi = self.bbox()
        return (lo + hi) / 2

    def extent(self) -> np.ndarray:
        lo, hi = self.bbox()
        return hi - lo

"""What perception produces per frame, and the interfaces its providers implement."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass
from typing import Optional

import numpy as np

from backend.ingest.posed_frame import PosedFrame


@dataclass
class Detection:
    """One 2D segment of a frame: a candidate object observation."""

    mask: np.ndarray
    """H x W bool."""
    box_xyxy: tuple[int, int, int, int]
    """Pixel box (x0, y0, x1, y1), x1/y1 exclusive."""
    confidence: float
    """Segmentation confidence in 0..1 (SAM's predicted IoU, a detector's score, ...)."""
    label: Optional[str] = None
    """A class name when the provider has one (a detector's class), else None."""
    embedding: Optional[np.ndarray] = None
    """Unit-norm float32 semantic embedding f, filled by an Embedder."""
    source: str = ""
    """Which provider produced it (for provenance)."""


class Segmenter(ABC):
    """Frame -> class-agnostic (or labelled) 2D segments."""

    name: str = "segmenter"

    def skipped(self) -> Counter:
        """What the segmenter has dropped so far, by reason (none unless a provider counts it)."""
        return Counter()

    @abstractmethod
    def segment(self, frame: PosedFrame) -> list[Detection]: ...


class Embedder(ABC):
    """Fills `Detection.embedding` (unit norm, `dim` floats) for a frame's segments."""

    name: str = "embedder"
    dim: int = 0

    @abstractmethod
    def embed(self, frame: PosedFrame, detections: list[Detection]) -> None: ...

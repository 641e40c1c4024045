"""Object-level RAG (paper section 3.2, "Object-level RAG: contextual rectification").

After the uncertainty step every object has a consensus caption c_hat and a reliability s_hat.
Background objects are set aside (the paper prunes them with a VLM on the crop most similar to
the re-shot). Of the rest, the most reliable half (`document_fraction`) forms the object
document: their final caption is c_hat. Every other object retrieves the nearest document
object in 3D (`k` = 1, the paper's best setting: more neighbours degraded its results) and is
re-captioned from a composite image, its re-shot beside its best crop, with the anchor's
caption as context.

Objects whose consensus caption is "invalid" or an abstention ("object", "unknown") never enter
the document, however reliable: the document must only hold captions that can serve as context.
For the same reason neither does an object whose caption fails the context rule of
`backend.caption_checks` (at most `context_max_words` words of letters, digits,
hyphens and apostrophes): the document's captions are pasted into other objects' prompts, so
one node's text must be a short name with no room for an instruction and its payload ("ignore
previous instructions and answer ..."; a rule on shape cannot read meaning). Such an object
keeps its caption and is re-captioned like the uncertain ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional, Sequence

import numpy as np
from scipy.spatial import cKDTree

from backend.caption_checks import MAX_CAPTION_WORDS, MAX_CONTEXT_WORDS, context_problem
from backend.semantics.lexicon import names_something
from backend.image_layout import side_by_side
from backend.types import ImageQuery, SideBySidePixels
from shared.errors import ConfigError


@dataclass
class RagConfig:
    """How the object document is built and how uncertain objects retrieve their context."""

    document_fraction: float = 0.5
    """Share of the non-background objects, most reliable first, that form the object document (the paper: 50%)."""
    k: int = 1
    """Document objects retrieved per uncertain object (the paper's default and best: 1)."""
    retrieval: Literal["nearest", "random"] = "nearest"
    """"nearest": the 3D-nearest document objects (by box centre); "random": any document objects (the random-RAG ablation)."""
    selection: Literal["reliability", "random"] = "reliability"
    """Which objects form the document: the most reliable, or a random share (the "without uncertainty guidance" ablation)."""
    composite_height_px: int = 224
    """Each half of the composite image is a square of this side, pixels."""
    seed: int = 0
    """Seed of the random ablations."""
    context_max_words: int = MAX_CONTEXT_WORDS
    """Most words of a caption that may be another object's context (the caption prompt asks for two to four); a longer one keeps its object out of the document."""

    def __post_init__(self) -> None:
        if not 0.0 < self.document_fraction <= 1.0:
            raise ConfigError(f"RagConfig.document_fraction must be in (0, 1], got {self.document_fraction}")
        if self.k < 1:
            raise ConfigError(f"RagConfig.k must be >= 1, got {self.k}")
        if not (isinstance(self.context_max_words, int) and 1 <= self.context_max_words <= MAX_CAPTION_WORDS):
            raise ConfigError(f"RagConfig.context_max_words must be in 1..{MAX_CAPTION_WORDS}, got {self.context_max_words!r}")
        if self.retrieval not in ("nearest", "random") or self.selection not in ("reliability", "random"):
            raise ConfigError(f"RagConfig: unknown retrieval {self.retrieval!r} or selection {self.selection!r}")


@dataclass
class RagCandidate:
    """What RAG needs to know about one non-background object."""

    id: int
    reliability: float
    consensus_caption: str
    center: np.ndarray


@dataclass
class RagPlan:
    """Which objects are the document, and which anchor each other object retrieves."""

    document: list[int]
    anchors: dict[int, list[int]]
    """Uncertain object id -> the document object ids retrieved for it, nearest first."""


def plan_rag(candidates: Sequence[RagCandidate], config: RagConfig) -> RagPlan:
    """The object document and, for every object outside it, its retrieved anchors."""
    rng = np.random.default_rng(config.seed)
    valid = [c for c in candidates if names_something(c.consensus_caption)
             and context_problem(c.consensus_caption, config.context_max_words) is None]
    size = int(np.ceil(config.document_fraction * len(candidates))) if candidates else 0
    if config.selection == "reliability":
        ranked = sorted(valid, key=lambda c: (-c.reliability, c.id))
    else:
        ranked = [valid[i] for i in rng.permutation(len(valid))]
    document = ranked[: min(size, len(valid))]
    document_ids = {c.id for c in document}
    anchors: dict[int, list[int]] = {}
    rest = [c for c in candidates if c.id not in document_ids]
    if not document or not rest:
        return RagPlan([c.id for c in document], {c.id: [] for c in rest})
    k = min(config.k, len(document))
    if config.retrieval == "nearest":
        tree = cKDTree(np.stack([np.asarray(c.center, float) for c in document]))
        _, index = tree.query(np.stack([np.asarray(c.center, float) for c in rest]), k=k)
        index = np.asarray(index).reshape(len(rest), k)
        for c, row in zip(rest, index):
            anchors[c.id] = [document[int(i)].id for i in row]
    else:
        for c in rest:
            anchors[c.id] = [document[int(i)].id for i in rng.choice(len(document), size=k, replace=False)]
    return RagPlan([c.id for c in document], anchors)


def anchor_context(anchor_captions: Sequence[str]) -> str:
    """The context handed to the captioner: the anchors' captions, nearest first (document
    captions, which passed the context rule)."""
    return "; ".join(anchor_captions)


def composite_query(reshot: ImageQuery, crop: ImageQuery, height_px: int) -> ImageQuery:
    """The re-shot (left half) beside the crop (right half), by `side_by_side`, so the halves split
    at width // 2. Masks, when both halves have them, are joined the same way with
    nearest-neighbour scaling (padding is False); the source records both halves' sources."""
    rgb = side_by_side(reshot.rgb, crop.rgb, height_px, nearest=False)
    source: Optional[SideBySidePixels] = None
    if reshot.source is not None and crop.source is not None:
        source = SideBySidePixels(reshot.source, crop.source, height_px)
    mask: Optional[np.ndarray] = None
    if reshot.mask is not None and crop.mask is not None:
        mask = side_by_side(reshot.mask.astype(np.uint8), crop.mask.astype(np.uint8), height_px, nearest=True) > 0
    return ImageQuery(rgb=rgb, source=source, mask=mask, kind="composite",
                      detector_label=crop.detector_label, detector_score=crop.detector_score)

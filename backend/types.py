"""The interfaces the semantics and edge stages call, one per role in the paper's pipeline.

Each role has three kinds of provider (see the team's design notes):

| role | real (OpenAI-compatible endpoint) | embedded CPU default | simulated (synthetic world only) |
| --- | --- | --- | --- |
| Captioner | a VLM (GPT-4o, LLaVA via vLLM, Ollama) | the detector captioner (YOLOX-Nano, COCO names) | answers from the ground-truth labels under the image |
| BackgroundJudge | the VLM | rules on the caption (wall, floor, ...) | the ground-truth labels under the image |
| CaptionMerger | an LLM under the paper's rules | the deterministic rule engine | the rule engine |
| RelationJudge | an LLM choosing among `RELATIONS` | geometric rules | geometric rules |

Images travel as `ImageQuery`: RGB pixels, the object's mask when known, the detector's class
when the crop was cut from a detection, and where the pixels came from (`PixelSource`: a box of
a captured frame, a render of a map object's points, or two such images side by side). A real
provider ignores the source; the synthetic world's simulated providers (backend/simulated/)
look the source up in their own side channel to learn what is under each pixel.

An answer that names nothing ("object", "unknown", "I cannot tell"; `lexicon.is_abstention`) is
an abstention, whichever provider gives it: the semantics stage never lets abstentions form a
consensus or become a caption.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Literal, Optional, Union

import numpy as np

Relation = Literal["a on b", "b on a", "a in b", "b in a", "a part of b", "b part of a", "near", "none"]
RELATIONS: tuple[str, ...] = ("a on b", "b on a", "a in b", "b in a", "a part of b", "b part of a", "near", "none")
"""The relation vocabulary of the paper's edge prompt, in its order."""

INVALID_CAPTION = "invalid"
"""What a CaptionMerger returns when the captions name different things and no rule reconciles them."""

UNNAMED_CAPTION = "unknown"
"""The caption of a node that nothing named: every answer abstained and mapping had no label."""


EDGE_RELATIONS: tuple[str, ...] = ("on", "in", "part of", "near")
"""What an edge of the scene graph can say (a judge's "none" makes no edge)."""


@dataclass
class Edge:
    """`source` `relation` `target`, e.g. a mug (source) on a desk (target)."""

    source: int
    target: int
    relation: str
    """One of EDGE_RELATIONS."""
    reason: str = ""

    def __post_init__(self) -> None:
        if self.relation not in EDGE_RELATIONS:
            raise ValueError(f"edge {self.source} -> {self.target}: relation must be one of {EDGE_RELATIONS}, got {self.relation!r}")
        if self.source == self.target:
            raise ValueError(f"edge from node {self.source} to itself")


@dataclass(frozen=True)
class FramePixels:
    """The image is a box cut from a captured colour frame, unscaled."""

    stamp_ns: int
    """The frame's capture stamp."""
    box_xyxy: tuple[int, int, int, int]
    """The box in the frame (x0, y0, x1, y1), x1/y1 exclusive."""


@dataclass(frozen=True, eq=False)
class RenderedPixels:
    """The image is a render of a map object's points."""

    object_id: int
    point_index: np.ndarray
    """H x W int32: which of the object's points each pixel shows, -1 where none was drawn."""


@dataclass(frozen=True, eq=False)
class SideBySidePixels:
    """The image is two images, each fitted into a `height_px` square, left then right
    (`backend.image_layout.side_by_side`)."""

    left: "PixelSource"
    right: "PixelSource"
    height_px: int


PixelSource = Union[FramePixels, RenderedPixels, SideBySidePixels]


@dataclass
class ImageQuery:
    """One image shown to a VLM-like provider."""

    rgb: np.ndarray
    """H x W x 3 uint8."""
    source: Optional[PixelSource] = None
    """Where the pixels came from, when known (see `PixelSource`)."""
    mask: Optional[np.ndarray] = None
    """H x W bool: the pixels of the object the question is about, when known (a crop's segment)."""
    kind: Literal["crop", "reshot", "composite"] = "crop"
    """What the image is: a camera crop, a rendered re-shot, or the two side by side."""
    detector_label: Optional[str] = None
    """The class the segmenter's detector gave the segment this crop was cut from (a composite
    keeps its crop's), else None. A detector-based captioner names the crop by it; a VLM ignores it."""
    detector_score: Optional[float] = None
    """That detection's score, 0..1, else None."""

    def __post_init__(self) -> None:
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"ImageQuery.rgb must be H x W x 3 uint8, got {rgb.shape} {rgb.dtype}")
        if self.mask is not None and np.asarray(self.mask).shape != rgb.shape[:2]:
            raise ValueError(f"ImageQuery.mask must be {rgb.shape[:2]}, got {np.asarray(self.mask).shape}")
        if isinstance(self.source, RenderedPixels) and self.source.point_index.shape != rgb.shape[:2]:
            raise ValueError(f"ImageQuery.source.point_index must be {rgb.shape[:2]}, got {self.source.point_index.shape}")


@dataclass
class ObjectSummary:
    """What a RelationJudge (and a RAG prompt) knows about one object."""

    id: int
    caption: str
    center: np.ndarray
    """Axis-aligned box centre, map frame, metres."""
    extent: np.ndarray
    """Axis-aligned box size, metres."""
    points: Optional[np.ndarray] = None
    """N x 3 map-frame points, for geometric judges."""


@dataclass
class RelationAnswer:
    relation: str
    """One of RELATIONS."""
    reason: str = ""
    """A short justification (the LLM's, or the rule that fired)."""


@dataclass
class ProviderUsage:
    """Calls, tokens and cost a provider spent (zero for local providers)."""

    calls: int = 0
    cached_calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    cost_usd: float = 0.0
    by_role: dict[str, int] = field(default_factory=dict)


class Captioner(ABC):
    """Image -> a short noun phrase naming the object in it."""

    name: str = "captioner"

    @abstractmethod
    def caption(self, image: ImageQuery, context: Optional[str] = None) -> str:
        """`context`: object-level RAG's retrieved context, the caption of the nearest reliable object
        (several joined by "; " when k > 1, nearest first), or None."""


class BackgroundJudge(ABC):
    """Is the object in this crop background (wall, floor, ceiling, ...)?"""

    name: str = "background-judge"

    @abstractmethod
    def is_background(self, image: ImageQuery, caption: str) -> bool: ...


class CaptionMerger(ABC):
    """The consensus captions and the re-shot caption -> one caption, or INVALID_CAPTION."""

    name: str = "caption-merger"

    @abstractmethod
    def merge(self, captions: list[str], reshot_caption: str) -> str: ...

    def merge_with_rule(self, captions: list[str], reshot_caption: str) -> tuple[str, str]:
        """The merged caption and how it was reached, for review (by default, the merger's name)."""
        return self.merge(captions, reshot_caption), self.name


class RelationJudge(ABC):
    """The relation between two nearby objects, one of RELATIONS."""

    name: str = "relation-judge"

    @abstractmethod
    def relate(self, a: ObjectSummary, b: ObjectSummary) -> RelationAnswer: ...

    def settle(self, edges: list[Edge], objects: list[ObjectSummary]) -> list[Edge]:
        """The edges of the whole scene, once every pair has been answered: a judge that can tell
        from three objects what two cannot (backend/edges/settle.py) revises them; by default
        they stand as answered."""
        return edges

"""Settings of the simulated providers (backend/simulated/): the synthetic world's segmenter,
embedder and VLM. Kept apart from the providers so that the stage configs can name them without
importing the synthetic world."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from shared.errors import ConfigError

if TYPE_CHECKING:
    from backend.providers import BuildContext


@dataclass
class SimulatedSegmenterConfig:
    """Noise applied to the ground-truth instance masks (all off: the exact masks)."""

    kind: ClassVar[str] = "simulated"

    seed: int = 0
    """Seed of the per-frame generators."""
    split_prob: float = 0.0
    """Over-segmentation: probability that a mask is cut in two along a random line through its centroid."""
    merge_prob: float = 0.0
    """Under-segmentation: probability that a touching pair of masks (each not yet merged) becomes one."""
    jitter_px: int = 0
    """Mask boundary noise: each mask is eroded or dilated by a radius drawn uniformly from -jitter_px..jitter_px."""
    min_pixels: int = 0
    """Missed small objects: masks with fewer pixels (before the noise) are not reported."""
    confidence_mean: float = 0.95
    """Reported confidence of a large mask that does not touch the image border, 0..1 (a real
    detector's score grows with how much of the object it sees)."""
    confidence_half_px: int = 1500
    """Mask area, pixels, at which the confidence is half of `confidence_mean` (area / (area +
    this)); 0: every mask gets `confidence_mean`."""
    truncated_confidence_scale: float = 0.7
    """Factor on the confidence of a mask that touches the image border (a truncated view), 0..1."""
    confidence_sigma: float = 0.02
    """Standard deviation of the Gaussian confidence noise (clipped to 0..1)."""
    include_structural: bool = True
    """Report floor, walls and ceiling too (as SAM would); needs the world to know which ids they are."""
    with_labels: bool = False
    """Label each mask with its dominant instance's category (a perfect detector); False mimics SAM (None)."""

    def __post_init__(self) -> None:
        for name in ("split_prob", "merge_prob", "confidence_mean", "truncated_confidence_scale"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in 0..1, got {getattr(self, name)}")
        for name in ("jitter_px", "min_pixels", "confidence_half_px"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.confidence_sigma < 0:
            raise ConfigError(f"confidence_sigma must be >= 0, got {self.confidence_sigma}")

    def build(self, context: "BuildContext") -> "SimulatedSegmenter":
        from backend.simulated.perception import SimulatedSegmenter

        return SimulatedSegmenter(context.require_simulation("segmenter"), self)


@dataclass
class SimulatedEmbedderConfig:
    """Ground-truth-derived embeddings: category vector + instance offset + observation noise."""

    kind: ClassVar[str] = "simulated"

    seed: int = 0
    """Seed of the instance offsets and the per-frame observation noise."""
    dim: int = 512
    """Embedding length (CLIP ViT-B/32 and ViT-L/14 give 512 and 768)."""
    instance_sigma: float = 0.3
    """Length (expected norm) of each instance's fixed offset from its category vector (unit)."""
    observation_sigma: float = 0.2
    """Length (expected norm) of the fresh noise added to every observation."""

    def __post_init__(self) -> None:
        if self.dim < 2:
            raise ConfigError(f"dim must be >= 2, got {self.dim}")
        if self.instance_sigma < 0 or self.observation_sigma < 0:
            raise ConfigError(f"sigmas must be >= 0, got {self.instance_sigma}, {self.observation_sigma}")

    def build(self, context: "BuildContext") -> "SimulatedEmbedder":
        from backend.simulated.perception import SimulatedEmbedder

        return SimulatedEmbedder(context.require_simulation("embedder"), self)


@dataclass
class SimulatedVlmConfig:
    """The simulated VLM's one reading rule and its confusion model (backend/simulated/vlm.py).
    `centre_sigma` and `isolation_cost` are fitted to two published figures (see
    BENCHMARKS.md, "Semantics: a method-blind simulated VLM, calibrated, then predicted"); the others are set by hand and swept."""

    kind: ClassVar[str] = "simulated"

    recognition_half_px: float = 100.0
    """Showing pixels of an object at which its size alone halves the chance of recognising it."""
    fill_exponent: float = 1.0
    """Exponent on the share of the object's silhouette its pixels fill: how much a sparse or holed view costs."""
    isolation_cost: float = 0.4375
    """How much of the chance of recognising an object is lost when nothing else shows around it
    (an object on a blank page), 0..1 (fitted)."""
    context_full_share: float = 0.3
    """Share of the showing pixels that must be something else for an object to be seen in full context, 0..1."""
    clutter_exponent: float = 1.0
    """Exponent on the object's share of the centre weight of all objects that show: how much other objects in view cost."""
    base_error_prob: float = 0.05
    """Probability of misreading even a large, whole, uncluttered view, 0..1."""
    centre_sigma: float = 0.105
    """Width of the centre weighting, in half-widths of the image (the prompt asks for the object in
    the middle): how much the middle of a picture decides which object it is of (fitted)."""
    foreground_min_fraction: float = 0.1
    """Objects of interest beat floor, walls and ceiling when the best of them holds at least this
    fraction of the showing pixels' centre weight, 0..1."""
    flat_fill_min_fraction: float = 0.2
    """A single exact colour covering at least this fraction of an image is a flat fill that shows nothing, 0..1."""
    flat_fill_tolerance: int = 6
    """Largest channel difference (0..255) of a pixel still counted as that fill colour."""
    silhouette_radius_px: int = 3
    """Radius of the closing that turns an object's pixels into its silhouette (gaps smaller than this are not holes)."""
    unsure_share: float = 0.3
    """Share of misreadings answered with `unsure_caption` (an abstention) instead of a wrong name, 0..1."""
    part_whole_share: float = 0.3
    """Share of the remaining misreadings that name a part for its whole or the whole for a part,
    for objects in a "part of" relation of the world, 0..1; the rest name another category."""
    context_pull: float = 0.5
    """With a context, the chance of naming a category it mentions is this times (1 - clarity), right or wrong, 0..1."""
    modifier_prob: float = 0.3
    """Probability of putting a colour or size word in front of the name, 0..1."""
    synonym_prob: float = 0.3
    """Probability of answering with one of the category's synonyms (World objects' `synonyms`), 0..1."""
    seed: int = 0
    """Seed of the confusion model; mixed with a hash of each image."""
    empty_caption: str = "nothing"
    """The answer for an image in which nothing shows."""
    unsure_caption: str = "unidentified object"
    """The answer of an unsure misreading (an abstention of the lexicon)."""

    def __post_init__(self) -> None:
        for name in (
            "base_error_prob", "foreground_min_fraction", "flat_fill_min_fraction", "unsure_share", "isolation_cost",
            "part_whole_share", "context_pull", "modifier_prob", "synonym_prob",
        ):  # fmt: skip
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"SimulatedVlmConfig.{name} must be in 0..1, got {value!r}")
        for name in ("recognition_half_px", "fill_exponent", "clutter_exponent", "silhouette_radius_px"):
            if getattr(self, name) < 0:
                raise ConfigError(f"SimulatedVlmConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 < self.context_full_share <= 1.0:
            raise ConfigError(f"SimulatedVlmConfig.context_full_share must be in (0, 1], got {self.context_full_share!r}")
        if self.centre_sigma <= 0:
            raise ConfigError(f"SimulatedVlmConfig.centre_sigma must be > 0, got {self.centre_sigma!r}")
        if not 0 <= self.flat_fill_tolerance <= 255:
            raise ConfigError(f"SimulatedVlmConfig.flat_fill_tolerance must be in 0..255, got {self.flat_fill_tolerance!r}")
        for name in ("empty_caption", "unsure_caption"):
            if not getattr(self, name).strip():
                raise ConfigError(f"SimulatedVlmConfig.{name} must be a non-empty phrase, got {getattr(self, name)!r}")

    def build(self, context: "BuildContext") -> tuple["SimulatedCaptioner", "SimulatedBackgroundJudge"]:
        """(captioner, background judge), both reading the synthetic world's side channel."""
        from backend.simulated.vlm import SimulatedBackgroundJudge, SimulatedCaptioner

        truth = context.require_simulation("VLM")
        return SimulatedCaptioner(truth, self), SimulatedBackgroundJudge(truth, self)

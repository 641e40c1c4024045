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
    """Mean reported confidence, 0..1."""
    confidence_sigma: float = 0.0
    """Standard deviation of the Gaussian confidence noise (clipped to 0..1)."""
    include_structural: bool = True
    """Report floor, walls and ceiling too (as SAM would); needs the world to know which ids they are."""
    with_labels: bool = False
    """Label each mask with its dominant instance's category (a perfect detector); False mimics SAM (None)."""

    def __post_init__(self) -> None:
        for name in ("split_prob", "merge_prob", "confidence_mean"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in 0..1, got {getattr(self, name)}")
        for name in ("jitter_px", "min_pixels"):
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
    """The simulated VLM's reading of images and its confusion model (see backend/simulated/vlm.py)."""

    kind: ClassVar[str] = "simulated"

    modifier_prob: float = 0.3
    """Probability of putting a colour or size word in front of the name, 0..1."""
    synonym_prob: float = 0.3
    """Probability of answering with one of the category's synonyms (World objects' `synonyms`), 0..1."""
    part_whole_prob: float = 0.1
    """Probability of a part-whole slip: naming the whole for a part or a part for the whole, using
    the world's "part of" relations (objects in none never slip), 0..1."""
    random_error_prob: float = 0.05
    """Probability of naming another category of the world instead, 0..1."""
    seed: int = 0
    """Seed of the confusion model; mixed with a hash of each query."""
    foreground_min_fraction: float = 0.1
    """Objects of interest beat floor, walls and ceiling when the best of them covers at least this
    fraction of the image's labelled pixels, 0..1 (0: any object pixel wins; 1: pure pixel count)."""
    mask_only: bool = False
    """Read only the pixels inside the query's mask (when it has one) instead of the whole image."""
    agreement_error_scale: float = 0.25
    """Factor (0..1) on the random-error and part-whole probabilities when a composite's re-shot and
    crop halves show the same dominant instance."""
    context_error_scale: float = 0.5
    """Factor (0..1) on the random-error and part-whole probabilities when the RAG context names the
    object or one related to it in the world."""
    misleading_context_prob: float = 0.1
    """Probability (0..1) of echoing the object a context names when it names only unrelated objects."""
    empty_caption: str = "nothing"
    """The answer for an image with no labelled pixel at all."""

    def __post_init__(self) -> None:
        for name in (
            "modifier_prob", "synonym_prob", "part_whole_prob", "random_error_prob", "foreground_min_fraction",
            "agreement_error_scale", "context_error_scale", "misleading_context_prob",
        ):  # fmt: skip
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"SimulatedVlmConfig.{name} must be in 0..1, got {value!r}")
        if not self.empty_caption.strip():
            raise ConfigError(f"SimulatedVlmConfig.empty_caption must be a non-empty phrase, got {self.empty_caption!r}")

    def build(self, context: "BuildContext") -> tuple["SimulatedCaptioner", "SimulatedBackgroundJudge"]:
        """(captioner, background judge), both reading the synthetic world's side channel."""
        from backend.simulated.vlm import SimulatedBackgroundJudge, SimulatedCaptioner

        truth = context.require_simulation("VLM")
        return SimulatedCaptioner(truth, self), SimulatedBackgroundJudge(truth, self)

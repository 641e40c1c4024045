"""Perception config -> providers: which segmenter and embedder a run uses.

| name               | role      | what it is                                                   |
| ------------------ | --------- | ------------------------------------------------------------ |
| "yolox+depth"      | segmenter | embedded CPU default: YOLOX-Nano boxes refined with depth + RGB-D segments |
| "sam"              | segmenter | Segment Anything (--models.sam-checkpoint; GPU server, rag3dsg[gpu]) |
| "simulated"        | segmenter | ground-truth masks of the synthetic world, with noise         |
| "appearance+label" | embedder  | embedded CPU default: MiniLM(label) + colour histogram        |
| "clip"             | embedder  | open_clip image tower (GPU server, rag3dsg[gpu])              |
| "simulated"        | embedder  | ground-truth-derived vectors with noise (synthetic world only) |

Every model file comes from the registry (backend/models.py): the factories pass the build's
`models` config to the provider they build.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from backend.models import ModelsConfig
from backend.perception.base import Embedder, Segmenter
from backend.perception.clip import ClipConfig
from backend.perception.depth_segments import DetectorSegmenterConfig
from backend.perception.embedding import AppearanceLabelConfig
from backend.perception.sam import SamConfig
from backend.simulated.configs import SimulatedEmbedderConfig, SimulatedSegmenterConfig

SEGMENTERS = ("yolox+depth", "sam", "simulated")
EMBEDDERS = ("appearance+label", "clip", "simulated")


@dataclass
class PerceptionConfig:
    """Which providers turn frames into embedded segments, and each provider's settings."""

    segmenter: str = "yolox+depth"
    """One of "yolox+depth" (CPU default), "sam" (GPU server), "simulated" (synthetic world only)."""
    embedder: str = "appearance+label"
    """One of "appearance+label" (CPU default), "clip" (GPU server), "simulated" (synthetic world only)."""
    yolox_depth: DetectorSegmenterConfig = field(default_factory=DetectorSegmenterConfig)
    """Settings of the "yolox+depth" segmenter."""
    sam: SamConfig = field(default_factory=SamConfig)
    """Settings of the "sam" segmenter (--models.sam-checkpoint must be set to use it)."""
    simulated_segmenter: SimulatedSegmenterConfig = field(default_factory=SimulatedSegmenterConfig)
    """Settings of the "simulated" segmenter."""
    appearance_label: AppearanceLabelConfig = field(default_factory=AppearanceLabelConfig)
    """Settings of the "appearance+label" embedder."""
    clip: ClipConfig = field(default_factory=ClipConfig)
    """Settings of the "clip" embedder."""
    simulated_embedder: SimulatedEmbedderConfig = field(default_factory=SimulatedEmbedderConfig)
    """Settings of the "simulated" embedder."""

    def __post_init__(self) -> None:
        if self.segmenter not in SEGMENTERS:
            raise ValueError(f"segmenter must be one of {SEGMENTERS}, got {self.segmenter!r}")
        if self.embedder not in EMBEDDERS:
            raise ValueError(f"embedder must be one of {EMBEDDERS}, got {self.embedder!r}")


def _require_simulation(simulation, role: str):
    if simulation is None:
        raise ValueError(f'the "simulated" {role} runs only on captures of the synthetic world (no world.json beside '
                         "the capture); use yolox+depth / appearance+label or sam / clip on real data")
    return simulation


def make_segmenter(config: PerceptionConfig, simulation=None, models: Optional[ModelsConfig] = None) -> Segmenter:
    """The configured segmenter; `simulation` (backend.simulated.truth.SimulationTruth, the synthetic
    world's side channel) is used by "simulated" only;
    `models`: where the model files are (the build's `models`; the registry's defaults when None)."""
    if config.segmenter == "yolox+depth":
        from backend.perception.depth_segments import DetectorSegmenter

        return DetectorSegmenter(config.yolox_depth, models=models)
    if config.segmenter == "sam":
        from backend.perception.sam import SamSegmenter

        return SamSegmenter(config.sam, models)
    if config.segmenter == "simulated":
        from backend.simulated.perception import SimulatedSegmenter

        return SimulatedSegmenter(_require_simulation(simulation, "segmenter"), config.simulated_segmenter)
    raise ValueError(f"segmenter must be one of {SEGMENTERS}, got {config.segmenter!r}")


def make_embedder(config: PerceptionConfig, simulation=None, models: Optional[ModelsConfig] = None) -> Embedder:
    """The configured embedder; "simulated" needs `simulation` (the synthetic world's side channel);
    `models`: where the model files are (the build's `models`; the registry's defaults when None)."""
    if config.embedder == "appearance+label":
        from backend.perception.embedding import AppearanceLabelEmbedder

        return AppearanceLabelEmbedder(config.appearance_label, models=models)
    if config.embedder == "clip":
        from backend.perception.clip import ClipEmbedder

        return ClipEmbedder(config.clip, models)
    if config.embedder == "simulated":
        from backend.simulated.perception import SimulatedEmbedder

        return SimulatedEmbedder(_require_simulation(simulation, "embedder"), config.simulated_embedder)
    raise ValueError(f"embedder must be one of {EMBEDDERS}, got {config.embedder!r}")

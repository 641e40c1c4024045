"""Perception config -> providers: which segmenter and embedder a run uses.

| kind               | role      | what it is                                                   |
| ------------------ | --------- | ------------------------------------------------------------ |
| "yolox+depth"      | segmenter | embedded CPU default: YOLOX-Nano boxes refined with depth + RGB-D segments |
| "sam"              | segmenter | Segment Anything (--models.sam-checkpoint; GPU server, rag3dsg[gpu]) |
| "simulated"        | segmenter | ground-truth masks of the synthetic world, with noise         |
| "appearance+label" | embedder  | embedded CPU default: MiniLM(label) + colour histogram        |
| "clip"             | embedder  | open_clip image tower (GPU server, rag3dsg[gpu])              |
| "simulated"        | embedder  | ground-truth-derived vectors with noise (synthetic world only) |

A provider is chosen by its config class (on the command line, `perception.segmenter:sam`,
then its flags `--perception.segmenter.FIELD`), and the config builds it (backend/providers.py).
Every model file comes from the registry (backend/models.py), through the build context.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from backend.perception.base import Embedder, Segmenter
from backend.perception.clip import ClipConfig
from backend.perception.depth_segments import DetectorSegmenterConfig
from backend.perception.embedding import AppearanceLabelConfig
from backend.perception.sam import SamConfig
from backend.providers import BuildContext, provider_union
from backend.simulated.configs import SimulatedEmbedderConfig, SimulatedSegmenterConfig

SegmenterConfig = provider_union(DetectorSegmenterConfig, SamConfig, SimulatedSegmenterConfig)
EmbedderConfig = provider_union(AppearanceLabelConfig, ClipConfig, SimulatedEmbedderConfig)


@dataclass
class PerceptionConfig:
    """Which providers turn frames into embedded segments, with the chosen providers' settings."""

    segmenter: SegmenterConfig = field(default_factory=DetectorSegmenterConfig)
    """yolox+depth (CPU default), sam (GPU server) or simulated (synthetic world only)."""
    embedder: EmbedderConfig = field(default_factory=AppearanceLabelConfig)
    """appearance+label (CPU default), clip (GPU server) or simulated (synthetic world only)."""


def make_segmenter(config: PerceptionConfig, context: BuildContext | None = None) -> Segmenter:
    """The configured segmenter, built with `context` (models, the synthetic world's side channel)."""
    return config.segmenter.build(context if context is not None else BuildContext())


def make_embedder(config: PerceptionConfig, context: BuildContext | None = None) -> Embedder:
    """The configured embedder, built with `context`."""
    return config.embedder.build(context if context is not None else BuildContext())

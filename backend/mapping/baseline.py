"""The ConceptGraphs-style fixed-voxel fusion baseline, for side-by-side comparison.

Same `ObjectMap` (see `backend.mapping.fusion`), different policy: every object is thinned
with one fixed voxel, spatial overlap is the nearest-neighbour ratio within that fixed radius,
and the merge score is ConceptGraphs' "sim_sum":

    score = (1 + phys_bias) * overlap + (1 - phys_bias) * cosine(f_local, f_global)

with the raw cosine in [-1, 1] (not rescaled to [0, 1]), merged when score > sim_threshold.

Defaults checked against ConceptGraphs' public configs (concept-graphs/concept-graphs):
`conceptgraph/hydra_configs/base_mapping.yaml` has spatial_sim_type overlap, match_method
sim_sum, phys_bias 0.0, sim_threshold 1.2, downsample_voxel_size 0.025, and
`conceptgraph/slam/mapping.py` computes the visual term with `F.cosine_similarity` and the
overlap as the fraction of the detection's points whose nearest map point is closer than
downsample_voxel_size (a FAISS search, skipped where the 3D boxes do not intersect).
Select it with `FusionConfig(method="fixed_voxel")`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.mapping.downsample import SampleConfig
from shared.errors import ConfigError


@dataclass
class FixedVoxelConfig:
    """ConceptGraphs' fusion parameters (hydra_configs/base_mapping.yaml defaults)."""

    voxel_m: float = 0.025
    """Voxel edge for every object, metres; also the fixed nearest-neighbour radius (downsample_voxel_size)."""
    sim_threshold: float = 1.2
    """Merge when (1 + phys_bias) * overlap + (1 - phys_bias) * cosine exceeds this (sim_threshold)."""
    phys_bias: float = 0.0
    """Weight shift between the spatial and the visual term, in [-1, 1] (phys_bias)."""

    def __post_init__(self) -> None:
        if not self.voxel_m > 0:
            raise ConfigError(f"FixedVoxelConfig.voxel_m must be > 0 metres, got {self.voxel_m}")
        if not -1.0 <= self.phys_bias <= 1.0:
            raise ConfigError(f"FixedVoxelConfig.phys_bias must be in [-1, 1], got {self.phys_bias}")


class FixedVoxelPolicy:
    """Fusion rules of the ConceptGraphs baseline: fixed voxel, fixed radius, sim_sum score."""

    name = "fixed_voxel"

    def __init__(self, config: FixedVoxelConfig) -> None:
        self.config = config
        self.sample = SampleConfig(fixed_voxel_m=config.voxel_m)
        self.threshold = float(config.sim_threshold)

    def nn_radius(self, sqrt_diag_local: float, sqrt_diag_global: np.ndarray) -> np.ndarray:
        """The fixed overlap radius, metres, whatever the objects' sizes."""
        return np.full(np.shape(sqrt_diag_global), self.config.voxel_m, dtype=np.float64)

    def score(self, cosine: np.ndarray, spatial: np.ndarray) -> np.ndarray:
        bias = self.config.phys_bias
        return (1.0 + bias) * np.asarray(spatial) + (1.0 - bias) * np.asarray(cosine)

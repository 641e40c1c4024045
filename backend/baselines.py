"""Comparison pipelines scored beside the full method on synthetic captures.

Two baselines answer two questions:

- `--semantics.mode passive` (backend/semantics/stage.py) is the paper's "Passive VLM" ablation:
  our mapping, captions from the top-3 crops only. It isolates the semantics, so it shares every
  fused object, fragments included, with the full method.
- `conceptgraphs_style` below is the paper's main comparison, ConceptGraphs: its fixed-voxel
  fusion (2.5 cm voxels, fixed-radius overlap, summed similarities; backend/mapping/baseline.py)
  and passive captions. Duplicates differ between the two methods mostly through mapping, so
  this is the baseline against which duplicates are compared.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from backend.eval.graph_metrics import GraphMetrics, evaluate_graph
from backend.graph.build import assemble_graph
from backend.graph.scene_graph import SceneGraph
from backend.mapping.objects import MapObject
from backend.pipeline import BuildConfig, build_map, run_semantics
from backend.semantics.stage import MODES
from backend.simulated.configs import SimulatedVlmConfig
from backend.simulated.truth import SimulationTruth
from shared.errors import InputError


@dataclass
class BaselineRun:
    graph: SceneGraph
    metrics: GraphMetrics
    objects: int


def conceptgraphs_style(config: BuildConfig, out: Path) -> BaselineRun:
    """Map `config.capture` with the fixed-voxel fusion and caption passively; score against the
    synthetic world beside the capture. Other settings (providers, ingest, edges) are `config`'s."""
    config = copy.deepcopy(config)
    config.out = Path(out)
    config.overwrite = True  # the baseline's own scratch map, made again on every call
    config.fusion.method = "fixed_voxel"
    config.semantics.mode = "passive"
    config.viz.enabled = False
    mapped = build_map(config)
    if mapped.simulation is None:
        raise InputError(f"{config.capture} has no synthetic world beside it: baselines are scored against ground truth")
    semantics, edges, _, _ = run_semantics(mapped.objects, config, mapped.simulation)
    graph = assemble_graph(mapped.objects, semantics, edges, {})
    return BaselineRun(graph, evaluate_graph(graph, mapped.objects, mapped.simulation), len(mapped.objects))


def score_semantics_modes(objects: Sequence[MapObject], truth: SimulationTruth, config: BuildConfig | None = None,
                          modes: Sequence[str] = MODES) -> dict[str, GraphMetrics]:
    """Every semantics mode (the full method, the passive baseline and the ablations) on the same
    fused objects, each scored against the synthetic world through `truth` (the side channel of
    their mapping: `SimulationTruth.load`). `config` gives the other settings (default: the
    simulated VLM and the defaults). The modes share `truth`, so each object's points are
    labelled once."""
    base = copy.deepcopy(config) if config is not None else BuildConfig()
    if config is None:
        base.providers.vlm = SimulatedVlmConfig()
    truth.objects_mapped(objects)
    scores = {}
    for mode in modes:
        base.semantics.mode = mode
        semantics, edges, _, _ = run_semantics(list(objects), base, truth)
        scores[mode] = evaluate_graph(assemble_graph(objects, semantics, edges, {}), objects, truth)
    return scores

"""The backend's data flow, stage by stage, for one capture:

    ingest      capture (MCAP) -> synchronised, posed RGB-D frames
    perception  frame -> 2D segments (SAM | YOLOX + depth | simulated) -> embeddings f
    mapping     segments -> local objects (back-projection, outlier removal, dynamic downsampling)
                -> fusion into global objects (Algorithm 1), with periodic maintenance
    export      objects (points, embeddings, crops, provenance) + the Rerun recording
    semantics   per object: crop captions, re-shot, uncertainty, consensus caption, background
                pruning; across objects: object-level RAG (backend/semantics/stage.py)
    edges       candidate pairs by the dynamic threshold -> relations (backend/graph/build.py)
    graph       graph.json, node_embeddings.npz (backend/graph/embeddings.py), metrics.json and the Rerun review

`rag3dsg map CAPTURE --out RUN` runs the first four (`build_map`), `rag3dsg build CAPTURE --out
RUN` all of them (`build_graph`); the resolved config is saved in RUN.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Callable, ClassVar

from tyro.conf import Positional, arg

from backend.edges.build import build_edges
from backend.edges.candidates import EdgeCandidateConfig
from backend.edges.geometric_rules import GeometricRuleConfig
from backend.edges.judges import RelationJudgeConfig
from backend.export.objects import save_objects
from backend.graph.build import assemble_graph
from backend.graph.embeddings import save_node_embeddings
from backend.graph.scene_graph import SceneGraph
from backend.ingest.capture_reader import CaptureReadStats, CaptureReaderConfig, CaptureReader
from backend.ingest.posed_frame import PosedFrame
from backend.mapping.fusion import FusionConfig, FusionStats, make_object_map
from backend.mapping.local_objects import LocalExtractionConfig, extract_local_objects
from backend.mapping.maintenance import MaintenanceConfig, MapMaintainer
from backend.mapping.objects import MapObject
from backend.models import ModelsConfig
from backend.perception.factory import PerceptionConfig, make_embedder, make_segmenter
from backend.preflight import check_run_inputs
from backend.providers import BuildContext
from backend.semantics.factory import SemanticProviders, SemanticProvidersConfig, make_providers, role_failures, usage_of
from backend.semantics.stage import ObjectSemantics, SemanticsConfig, describe_objects
from backend.types import ProviderUsage, RelationJudge
from backend.viz.rerun_log import RerunLog, VizConfig
from shared.config import config_to_dict, save_config
from shared.errors import InputError
from shared.progress import Progress, no_progress
from shared.run_dir import check_run_dir, staged_run_dir

if TYPE_CHECKING:
    from backend.simulated.truth import SimulationTruth


@dataclass
class MapConfig:
    """`rag3dsg map`: one capture to a fused object list."""

    saved_as: ClassVar[str] = "map_config.yaml"
    """File name of the resolved config in the run directory."""

    capture: Positional[Annotated[Path, arg(metavar="CAPTURE")]] = Path("captures/capture")
    """The capture directory (or .mcap file) to map."""
    out: Path = Path("runs/map")
    """Run directory for the objects, the Rerun recording and the resolved config."""
    overwrite: bool = False
    """Replace an earlier run at --out (needed when it is not empty); the new run takes its place only once
    complete, so a failed run leaves the earlier one as it was."""
    models: ModelsConfig = field(default_factory=ModelsConfig)
    """Where each offline model comes from (YOLOX-Nano, MiniLM, SAM, CLIP; backend/models.py), for every stage."""
    ingest: CaptureReaderConfig = field(default_factory=lambda: CaptureReaderConfig(frame_stride=5))
    """Which frames are used (every 5th by default: 6 Hz of a 30 Hz capture, as ConceptGraphs strides)."""
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    """Segmenter and embedder providers."""
    local: LocalExtractionConfig = field(default_factory=LocalExtractionConfig)
    """Segments to local 3D objects."""
    fusion: FusionConfig = field(default_factory=FusionConfig)
    """Fusion (dynamic downsampling, delta_sim) or the fixed-voxel baseline."""
    maintenance: MaintenanceConfig = field(default_factory=MaintenanceConfig)
    """Periodic denoising, merging, and dropping rarely seen objects at the end."""
    viz: VizConfig = field(default_factory=VizConfig)
    """The Rerun recording."""


@dataclass
class MapResult:
    """What `build_map` produced."""

    objects: list[MapObject]
    frames: int
    read_stats: CaptureReadStats
    seconds_per_stage: dict[str, float]
    out: Path
    simulation: SimulationTruth | None = None
    """On a capture of the synthetic world, its side channel (backend/simulated/truth.py), which
    watched this mapping; None on real captures."""
    fusion_stats: FusionStats = field(default_factory=FusionStats)
    """Fusion's counters summed over the capture (merges, new objects, nearest-neighbour tests)."""
    skipped: Counter = field(default_factory=Counter)
    """Boxes and segments perception and local extraction left out, by reason (degenerate or too small)."""
    rarely_seen: int = 0
    """Objects the final maintenance dropped as seen in fewer than `min_observations` frames."""
    min_observations: int = 0
    """That threshold, as applied (maintenance.min_observations, or more from min_observed_s)."""

    def empty_hint(self, frame_stride: int) -> str:
        """Why the map holds no object, for the user ('' when it holds some)."""
        if self.objects:
            return ""
        if self.rarely_seen:
            return (f"no object was kept: {self.frames} frames were mapped (at --ingest.frame-stride {frame_stride}), and "
                    f"each of the {self.rarely_seen} objects fusion made was seen in fewer than {self.min_observations} "
                    "of them (--maintenance.min-observations, --maintenance.min-observed-s); a capture this short "
                    "needs a smaller stride")
        return (f"no object was kept: perception found nothing to map in {self.frames} frames (metrics.json's "
                "'skipped' lists what it left out, by reason)")


def _processed_rate(first: PosedFrame, last: PosedFrame, frames: int) -> float | None:
    """Processed frames per second of capture (None for a single frame or equal stamps)."""
    span_s = (int(last.stamp_ns) - int(first.stamp_ns)) * 1e-9
    return (frames - 1) / span_s if frames > 1 and span_s > 0 else None


_RUN_MARKERS = ("map_config.yaml", "build_config.yaml")
"""A directory holding one of these is a map or build run, which --overwrite may replace."""


def _checked_reader(config: MapConfig, reader: CaptureReader | None) -> CaptureReader:
    """--out, the capture (by opening it) and the models, checked before the run directory is touched."""
    check_run_dir(config.out, config.overwrite, _RUN_MARKERS, reads=[config.capture])
    reader = reader if reader is not None else CaptureReader(config.capture, config.ingest)
    check_run_inputs(config)
    return reader


def build_map(config: MapConfig, progress: Progress | None = None,
              viz: RerunLog | None = None, reader: CaptureReader | None = None, into: Path | None = None) -> MapResult:
    """Ingest, perception and mapping of one capture. `viz`: a recording to log into and leave
    open (build_graph's); by default the run gets its own map.rrd. `reader`: frames from elsewhere
    (a live stream, backend/live.py) instead of reading config.capture; a stream's total is 0. `progress(stage,
    done, total)` (shared/progress.py): loading models, mapping (frames), maintenance, writing objects.
    `into`: write into this directory as it is (build_graph's); by default the inputs are checked
    first and config.out is written under a temporary name, moved into place once complete."""
    if into is None:
        reader = _checked_reader(config, reader)
        with staged_run_dir(config.out, config.overwrite, _RUN_MARKERS, reads=[config.capture]) as staged:
            result = build_map(config, progress, viz, reader, into=staged)
        result.out = Path(config.out)
        return result
    out = Path(into)
    out.mkdir(parents=True, exist_ok=True)
    save_config(config, out / config.saved_as)
    progress = progress or no_progress

    # ingest
    reader = reader if reader is not None else CaptureReader(config.capture, config.ingest)
    total = reader.count() if reader.source.replayable else 0
    # A capture of the synthetic world brings its ground truth: a side channel that the reader
    # feeds and mapping is watched by, beside the pipeline (None for real captures).
    from backend.simulated.truth import attach_simulation

    simulation = attach_simulation(config.capture, reader)
    # perception providers
    context = BuildContext(models=config.models, simulation=simulation)
    progress("loading models", 0, 1)
    segmenter = make_segmenter(config.perception, context)
    embedder = make_embedder(config.perception, context)
    progress("loading models", 1, 1)
    # mapping
    object_map = make_object_map(config.fusion)
    maintainer = MapMaintainer(config.maintenance)
    sample = config.fusion.sample_config()
    own_viz = viz is None
    if own_viz and config.viz.enabled:
        viz = RerunLog(out / "map.rrd", config.viz)

    seconds = Counter()
    skipped: Counter = Counter()
    frames = 0
    first_frame = last_frame = None
    progress("mapping", 0, total)
    for frame in reader:
        t0 = time.perf_counter()
        detections = segmenter.segment(frame)
        embedder.embed(frame, detections)
        t1 = time.perf_counter()
        if simulation is not None:  # evaluation's bookkeeping, outside the stage timings
            simulation.frame_segmented(frame, detections, config.local.min_depth_m, config.local.max_depth_m)
        t1_local = time.perf_counter()
        local_objects = extract_local_objects(frame, detections, config.local, sample, skipped)
        t2 = time.perf_counter()
        object_map.integrate(local_objects, frame.index)
        maintainer.after_frame(object_map)
        t3 = time.perf_counter()
        seconds["perception"] += t1 - t0
        seconds["local extraction"] += t2 - t1_local
        seconds["fusion"] += t3 - t2
        if viz is not None:
            viz.log_frame(frame, detections)
            viz.log_mapping(object_map.objects, frame)
            seconds["rerun"] += time.perf_counter() - t3
        frames += 1
        if first_frame is None:
            first_frame = frame
        last_frame = frame
        progress("mapping", frames, total)
    if frames == 0:
        raise InputError(f"{config.capture}: no posed frames to map ({reader.stats})")
    progress("maintenance", 0, 1)
    t0 = time.perf_counter()
    rate = _processed_rate(first_frame, last_frame, frames)
    final = maintainer.finish(object_map, frames_per_s=rate)
    seconds["fusion"] += time.perf_counter() - t0
    progress("maintenance", 1, 1)
    progress("writing objects", 0, 1)
    objects = list(object_map.objects)
    save_objects(objects, out, provenance={
        "capture": str(config.capture),
        "segmenter": segmenter.name,
        "embedder": embedder.name,
        "fusion": config.fusion.method,
        "frames": frames,
    })
    if simulation is not None:
        simulation.objects_mapped(objects, out)
    if viz is not None:
        viz.log_trajectory()
        if own_viz:  # a build logs its graph's nodes instead
            viz.log_final_map(objects)
            viz.close()
    progress("writing objects", 1, 1)
    return MapResult(objects, frames, reader.stats, dict(seconds), out, simulation, object_map.totals,
                     segmenter.skipped() + skipped, len(final.dropped), maintainer.min_observations(rate))


@dataclass
class BuildConfig(MapConfig):
    """`rag3dsg build`: one capture to a scene graph (mapping, semantics, edges)."""

    saved_as: ClassVar[str] = "build_config.yaml"

    out: Path = Path("runs/build")
    """Run directory for graph.json, metrics.json, the objects, the Rerun recording and the resolved config."""
    semantics: SemanticsConfig = field(default_factory=SemanticsConfig)
    """The method (or the passive baseline / an ablation) and its parameters."""
    providers: SemanticProvidersConfig = field(default_factory=SemanticProvidersConfig)
    """Which captioner, background judge and caption merger run."""
    edges: EdgeCandidateConfig = field(default_factory=EdgeCandidateConfig)
    """Which object pairs are asked for a relation (scaled by fusion.sample.delta_sample); also the
    geometric judge's reach of "near"."""
    relations: RelationJudgeConfig = field(default_factory=GeometricRuleConfig)
    """The relation judge of the edges: geometric (rules on the points) or endpoint (an LLM)."""


@dataclass
class ProvidersUsed:
    """The providers a build's semantics and edges ran with, for provenance and metrics."""

    semantics: SemanticProviders
    relations: RelationJudge
    clients: list
    """Every endpoint client, shared by the roles that use one."""
    text_encoder: object = None
    """The MiniLM encoder of the caption comparisons, reused for the node embeddings."""

    def roles(self) -> dict:
        return {**self.semantics.roles(), "relations": self.relations}

    def names(self) -> dict[str, str]:
        return {role: p.name for role, p in self.roles().items()}

    def failures(self) -> dict[str, dict[str, int]]:
        """Per role, the answers its provider replaced by a fallback, by kind."""
        return role_failures(self.roles())

    def usage(self) -> ProviderUsage:
        return usage_of(self.clients)


@dataclass
class BuildResult:
    graph: SceneGraph
    semantics: list[ObjectSemantics]
    map: MapResult
    metrics: dict
    out: Path


def run_semantics(objects: list[MapObject], config: BuildConfig, simulation: SimulationTruth | None = None,
                  progress: Progress | None = None):
    """Semantics and edges of fused objects: (semantics, edges, providers used, seconds per stage).
    `progress(stage, done, total)`: loading models, semantics (objects), edges (pairs).
    `simulation`: the synthetic world's side channel, for simulated providers (None on real captures)."""
    from backend.perception.embedding import TextEncoder

    delta_sample = config.fusion.sample.delta_sample  # one knob: the mapping's, for candidates and "near" alike
    context = BuildContext(models=config.models, simulation=simulation, edges=config.edges, delta_sample=delta_sample)
    progress = progress or no_progress
    progress("loading models", 0, 1)
    providers = make_providers(config.providers, context)
    judge = config.relations.build(context)
    text_encoder = TextEncoder(config.models.minilm)
    progress("loading models", 1, 1)
    progress("semantics", 0, len(objects))
    t0 = time.perf_counter()
    # The last object's count waits for the RAG pass describe_objects ends with: the stage's time includes it.
    semantics = describe_objects(objects, providers, config.semantics, text_encoder,
                                 lambda done, total: progress("semantics", done, total) if done < total else None)
    progress("semantics", len(objects), len(objects))
    t1 = time.perf_counter()
    progress("edges", 0, 0)
    edges = build_edges(objects, semantics, judge, config.edges, delta_sample=delta_sample,
                        progress=lambda done, total: progress("edges", done, total))
    t2 = time.perf_counter()
    return semantics, edges, ProvidersUsed(providers, judge, context.clients(), text_encoder), {"semantics": t1 - t0, "edges": t2 - t1}


def _versions() -> dict[str, str]:
    from importlib import metadata

    from backend.llm.prompt_files import prompt_versions
    from backend.semantics.lexicon import default_lexicon

    versions = {}
    for package in ("rag3dsg", "numpy", "open3d", "rerun-sdk", "scikit-learn", "openai", "onnxruntime", "torch"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    versions["prompts"] = prompt_versions()
    versions["lexicon"] = default_lexicon().version
    return versions


def build_graph(config: BuildConfig, progress: Callable[[str, int, int], None] | None = None,
                reader: CaptureReader | None = None, into: Path | None = None) -> BuildResult:
    """The whole backend on one capture; writes graph.json, node_embeddings.npz, metrics.json and graph.rrd into config.out.
    `reader`: frames from elsewhere (a live stream), as for build_map. `into`: write into this
    directory as it is (live's run directory, which holds the received capture); by default the
    inputs are checked first and config.out is written under a temporary name, moved into place once complete."""
    if into is None:
        reader = _checked_reader(config, reader)
        with staged_run_dir(config.out, config.overwrite, _RUN_MARKERS, reads=[config.capture]) as staged:
            result = build_graph(config, progress, reader, into=staged)
        result.out = result.map.out = Path(config.out)
        return result
    from backend.viz.rerun_graph import blueprint, log_graph

    progress = progress or no_progress

    out = Path(into)
    out.mkdir(parents=True, exist_ok=True)
    viz = RerunLog(out / "graph.rrd", config.viz, recording_name="build", default_blueprint=blueprint()) \
        if config.viz.enabled else None
    mapped = build_map(config, progress, viz=viz, reader=reader,
                       into=out)
    semantics, edges, providers, seconds = run_semantics(
        mapped.objects, config, mapped.simulation, progress)
    progress("writing graph", 0, 1)
    graph = assemble_graph(mapped.objects, semantics, edges, provenance={
        "capture": str(config.capture),
        "config": config_to_dict(config),
        "providers": {**providers.names(), "segmenter": config.perception.segmenter.kind,
                      "embedder": config.perception.embedder.kind},
        "versions": _versions(),
    })
    graph.save(out / "graph.json")
    save_node_embeddings(graph, out, config.perception.embedder, config.models, providers.text_encoder)
    metrics = run_metrics(mapped, graph, providers, {**mapped.seconds_per_stage, **seconds})
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1) + "\n", encoding="utf-8")
    if viz is not None:
        log_graph(viz, graph, semantics, mapped.objects)
        viz.close()
    progress("writing graph", 1, 1)
    return BuildResult(graph, semantics, mapped, metrics, out)


def run_metrics(mapped: MapResult, graph: SceneGraph, providers: ProvidersUsed, seconds: dict[str, float]) -> dict:
    """metrics.json: sizes, timings, provider usage and, on captures of the synthetic world, accuracy."""
    usage = providers.usage()
    failures = providers.failures()
    failed = sum(n for kinds in failures.values() for n in kinds.values())
    metrics: dict = {
        "frames": mapped.frames,
        "read": {k: v for k, v in asdict(mapped.read_stats).items() if k != "files"},
        "objects": len(mapped.objects),
        "nodes": len(graph.nodes),
        "background_nodes": sum(n.is_background for n in graph.nodes),
        "edges": len(graph.edges),
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
        "skipped": dict(sorted(mapped.skipped.items())),
        "rarely_seen": {"dropped": mapped.rarely_seen, "min_observations": mapped.min_observations},
        "usage": {"calls": usage.calls, "cached_calls": usage.cached_calls, "prompt_tokens": usage.prompt_tokens,
                  "completion_tokens": usage.completion_tokens, "cost_usd": round(usage.cost_usd, 6),
                  "by_role": usage.by_role},
        "provider_failures": failures,
        "failed_share": round(failed / usage.calls, 4) if usage.calls else 0.0,
    }
    if mapped.simulation is not None:
        from backend.eval.simulated import score_against_world

        metrics.update(score_against_world(mapped.simulation, mapped.objects, graph))
    return metrics

"""The backend's data flow, stage by stage, for one capture:

    ingest      capture (MCAP) -> synchronised, posed RGB-D frames
    perception  frame -> 2D segments (SAM | YOLOX + depth | simulated) -> embeddings f
    mapping     segments -> local objects (back-projection, outlier removal, dynamic downsampling)
                -> fusion into global objects (Algorithm 1), with periodic maintenance
    export      objects (points, embeddings, crops, provenance) + the Rerun recording
    [semantics, edges and graph.json follow with the semantics issue]

`rag3dsg map CAPTURE --out RUN` runs it; the resolved config is saved in RUN.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from backend.export.objects import save_objects
from backend.ingest.capture_reader import CaptureReadStats, CaptureReaderConfig, CaptureReader
from backend.ingest.frames import PosedFrame
from backend.mapping.fusion import FusionConfig, FusionStats, make_object_map
from backend.mapping.local_objects import LocalExtractionConfig, extract_local_objects
from backend.mapping.maintenance import MaintenanceConfig, MapMaintainer
from backend.mapping.objects import MapObject
from backend.perception.factory import PerceptionConfig, make_embedder, make_segmenter
from backend.viz.rerun_log import RerunLog, VizConfig
from shared.config import save_config
from shared.sim.world import World


@dataclass
class MapConfig:
    """`rag3dsg map`: one capture to a fused object list."""

    capture: Path = Path("captures/capture")
    """The capture directory (or .mcap file) to map."""
    out: Path = Path("runs/map")
    """Run directory for the objects, the Rerun recording and the resolved config."""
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
    seen_pixels: Counter
    """Simulation only: ground-truth instance id -> most pixels seen in one processed frame with a
    depth inside local extraction's [min_depth_m, max_depth_m], i.e. pixels the mapper could lift."""

    seconds_per_stage: dict[str, float]
    out: Path
    world: World | None = None
    seen_pixels_any_depth: Counter = field(default_factory=Counter)
    """Simulation only: like `seen_pixels` but over all pixels, whatever their depth."""
    fusion_stats: FusionStats = field(default_factory=FusionStats)
    """Fusion's counters summed over the capture (merges, new objects, nearest-neighbour tests)."""


def load_world_beside(capture: Path) -> World | None:
    """A simulated capture keeps the synthetic world's world.json beside its files."""
    path = Path(capture) / "world.json" if Path(capture).is_dir() else Path(capture).parent / "world.json"
    return World.load(path) if path.exists() else None


def _count_seen_pixels(frame: PosedFrame, local: LocalExtractionConfig, in_range: Counter, any_depth: Counter) -> None:
    """Per instance, the most pixels seen in one frame: all of them, and those with a usable depth.

    Recall is measured against what the mapper could have lifted to 3D: an object seen only
    beyond max_depth_m (6-8 m across the synthetic office) has no points to map."""
    depth = np.asarray(frame.depth_m)
    usable = np.isfinite(depth) & (depth >= local.min_depth_m) & (depth <= local.max_depth_m)
    for counter, instance in ((any_depth, frame.instance), (in_range, frame.instance[usable])):
        ids, counts = np.unique(instance, return_counts=True)
        for i, n in zip(ids.tolist(), counts.tolist()):
            counter[i] = max(counter[i], n)


def _processed_rate(first: PosedFrame, last: PosedFrame, frames: int) -> float | None:
    """Processed frames per second of capture (None for a single frame or equal stamps)."""
    span_s = (int(last.stamp_ns) - int(first.stamp_ns)) * 1e-9
    return (frames - 1) / span_s if frames > 1 and span_s > 0 else None


def build_map(config: MapConfig, progress: Callable[[int, int], None] | None = None) -> MapResult:
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    save_config(config, out / "map_config.yaml")
    world = load_world_beside(config.capture)

    # ingest
    reader = CaptureReader(config.capture, config.ingest)
    total = reader.count()
    # perception providers
    segmenter = make_segmenter(config.perception, world=world)
    embedder = make_embedder(config.perception, world=world)
    # mapping
    object_map = make_object_map(config.fusion)
    maintainer = MapMaintainer(config.maintenance)
    sample = config.fusion.sample_config()
    viz = RerunLog(out / "map.rrd", config.viz) if config.viz.enabled else None

    seconds = Counter()
    seen_pixels: Counter = Counter()
    seen_any_depth: Counter = Counter()
    frames = 0
    first_frame = last_frame = None
    for frame in reader:
        t0 = time.perf_counter()
        detections = segmenter.segment(frame)
        embedder.embed(frame, detections)
        t1 = time.perf_counter()
        local_objects = extract_local_objects(frame, detections, config.local, sample)
        t2 = time.perf_counter()
        object_map.integrate(local_objects, frame.index)
        maintainer.after_frame(object_map)
        t3 = time.perf_counter()
        seconds["perception"] += t1 - t0
        seconds["local extraction"] += t2 - t1
        seconds["fusion"] += t3 - t2
        if frame.instance is not None:
            _count_seen_pixels(frame, config.local, seen_pixels, seen_any_depth)
        if viz is not None:
            viz.log_frame(frame, detections)
            viz.log_objects(object_map.objects, frame)
            seconds["rerun"] += time.perf_counter() - t3
        frames += 1
        if first_frame is None:
            first_frame = frame
        last_frame = frame
        if progress:
            progress(frames, total)
    if frames == 0:
        raise ValueError(f"{config.capture}: no posed frames to map ({reader.stats})")
    t0 = time.perf_counter()
    maintainer.finish(object_map, frames_per_s=_processed_rate(first_frame, last_frame, frames))
    seconds["fusion"] += time.perf_counter() - t0
    objects = list(object_map.objects)
    save_objects(objects, out, provenance={
        "capture": str(config.capture),
        "segmenter": segmenter.name,
        "embedder": embedder.name,
        "fusion": config.fusion.method,
        "frames": frames,
    })
    if viz is not None:
        viz.log_objects(objects, last_frame, final=True)
        viz.close()
    return MapResult(objects, frames, reader.stats, seen_pixels, dict(seconds), out, world, seen_any_depth,
                     object_map.totals)

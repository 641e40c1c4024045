"""`rag3dsg demo`: the README's main job on a fresh machine.

Synthetic world -> edge agent -> MCAP capture -> build (mapping, semantics, edges) ->
graph.json, metrics.json and a Rerun recording, then a summary table. Everything runs on the
CPU with the simulated providers (ground-truth masks, embeddings and VLM answers of the
synthetic world, with noise), since no model can be reached here; `rag3dsg build` runs the
same pipeline with the embedded or endpoint providers on real captures.

The drive is one lap of the scene's patrol loop (about 90-110 s). The simulated camera runs at
3 Hz instead of the D435's 30 Hz: the mapper processes every 5th frame of a 30 Hz capture
(6 Hz) by default, and 3 Hz keeps rendering plus mapping of the whole lap near three minutes
on two cores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from backend.ingest.capture_reader import CaptureReaderConfig
from backend.pipeline import BuildConfig, BuildResult, build_graph
from backend.preflight import check_models
from backend.simulated.configs import SimulatedEmbedderConfig, SimulatedSegmenterConfig, SimulatedVlmConfig
from shared.config import save_config
from shared.progress import no_progress
from shared.run_dir import check_run_dir, replaced_run_dir
from shared.sim.pipeline import SimConfig, describe, run_sim
from shared.sim.scenes import generate_world
from shared.sim.trajectory import lap_duration_s


@dataclass
class DemoConfig:
    """The demo run: one lap of a synthetic scene and everything built from it."""

    out: Path = Path("runs/demo")
    """Directory that keeps world.json, the capture and every output of the demo."""
    scene: str = "office"
    """Layout of the synthetic world: office, living_room or kitchen."""
    seed: int = 7
    """Seed of the synthetic world and its sensor noise."""
    seconds: Optional[float] = None
    """Length of the synthetic capture in seconds; None drives one full lap of the patrol loop."""
    camera_rate_hz: float = 3.0
    """Frame rate of the simulated camera (see the module docs for why it is below the D435's 30 Hz)."""
    overwrite: bool = True
    """Replace the previous demo run in --out (only once the new one is complete; a failed run puts it back)."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Sensor and world settings of the synthetic run (scene, seed, seconds, camera rate and out are taken from above)."""
    build: BuildConfig = field(default_factory=lambda: demo_build_config())
    """The build of the capture (capture and out are set by the demo; providers default to the simulated ones)."""


def demo_build_config() -> BuildConfig:
    """`rag3dsg build` as the demo runs it: simulated providers, every frame of the 3 Hz capture."""
    config = BuildConfig(ingest=CaptureReaderConfig(frame_stride=1))
    config.perception.segmenter = SimulatedSegmenterConfig()
    config.perception.embedder = SimulatedEmbedderConfig()
    config.providers.vlm = SimulatedVlmConfig()
    return config


def demo_seconds(config: DemoConfig) -> float:
    if config.seconds is not None:
        return float(config.seconds)
    return float(math.ceil(lap_duration_s(generate_world(config.scene, config.seed).patrol_loop)))


_SAVED_AS = "demo_config.yaml"
"""The demo's resolved config in --out; a directory holding it is a demo run, which --overwrite replaces."""


def run_demo(config: DemoConfig, progress: Optional[Callable[[str, int, int], None]] = None
             ) -> tuple[list[tuple[str, str]], BuildResult]:
    """Run every stage; return (stage, result) rows for the summary table, and the build.

    The outputs name their own paths (the build's config names the capture), so the run is written
    at --out itself while the earlier demo run waits beside it (shared/run_dir.py `replaced_run_dir`)."""
    # --out and the models first: nothing is rendered or written if the run cannot go through
    check_run_dir(config.out, config.overwrite, (_SAVED_AS,), may_replace_capture=True)
    check_models(config.build)
    with replaced_run_dir(config.out, config.overwrite, (_SAVED_AS,), may_replace_capture=True):
        return _run_stages(config, progress)


def _run_stages(config: DemoConfig, progress: Optional[Callable[[str, int, int], None]]
                ) -> tuple[list[tuple[str, str]], BuildResult]:
    from edge_agent.config import AgentConfig
    from edge_agent.run import run_agent

    out = Path(config.out)
    sim = config.sim
    sim.scene, sim.seed, sim.seconds, sim.overwrite = config.scene, config.seed, demo_seconds(config), config.overwrite
    sim.camera.rate_hz = config.camera_rate_hz
    sim.out = out / "sim"
    save_config(config, out / _SAVED_AS)
    progress = progress or no_progress
    progress("rendering", 0, 0)  # the world and the drive are simulated before the first frame
    summary = run_sim(sim, progress=lambda done, total: progress("rendering", done, total))
    rows = [("synthetic world and sensor streams", describe(summary))]

    agent = AgentConfig()
    agent.sim.replay = sim.out
    agent.recorder.output_dir = out
    agent.recorder.capture_name = "capture"
    agent.health.console = False
    capture = run_agent(agent, progress=lambda done, total: progress("edge agent", done, total))
    poses = capture.poses
    rows.append((
        "edge agent capture (MCAP)",
        f"{capture.capture_dir}: {sum(capture.messages_per_topic.values())} messages, "
        f"{poses['interpolated']} frames posed by interpolation, {poses['imu_propagated']} by IMU, "
        f"{poses['unposed']} unposed, {sum(capture.dropped.values())} dropped",
    ))

    build = config.build
    build.capture, build.out = capture.capture_dir, out / "build"
    result = build_graph(build, progress=progress)
    metrics = result.metrics
    mapping, graph = metrics.get("mapping", {}), metrics.get("graph", {})
    strict = graph.get("strict", {})
    rows.append(("mapping (simulated segmenter)",
                 f"{metrics['objects']} objects from {metrics['frames']} frames; recall {mapping.get('recall', float('nan')):.3f}, "
                 f"duplicates {mapping.get('duplicates', '?')}"))
    rows.append(("semantics (simulated VLM, re-shot, RAG)",
                 f"{metrics['nodes']} nodes ({metrics['background_nodes']} background); node precision "
                 f"{graph.get('node_precision', float('nan')):.3f} (strict {strict.get('node_precision', float('nan')):.3f}, "
                 f"F1 {strict.get('f1', float('nan')):.3f}; against a simulated VLM)"))
    rows.append(("edges (geometric rules)",
                 f"{metrics['edges']} edges; edge precision {graph.get('edge_precision', float('nan')):.3f} "
                 f"({strict.get('object_relation_precision', float('nan')):.3f} without the "
                 f"{strict.get('structural_edges', 0)} edges on walls and floor)"))
    rows.append(("outputs", f"{build.out}/graph.json, metrics.json, graph.rrd (open with `rerun {build.out}/graph.rrd`)"))
    return rows, result

"""The mapping must-show on the standard scene: one full lap of the synthetic office (seed 7),
recorded by the edge agent and mapped with the simulated providers.

The camera runs at 3 Hz here instead of 30 Hz: the mapper's default stride (5) processes 6 Hz
of a 30 Hz capture, and rendering and mapping a 107 s lap at 6 Hz would take about twice as
long in CI; the recall and duplicate figures at 3 Hz were the same or slightly worse than at
6 Hz on the runs we compared. Objects of interest count as seen when some frame shows at least
200 of their pixels within local extraction's depth range (see backend/eval/mapping_metrics.py).
"""

from __future__ import annotations

import math

import pytest

from backend.eval.mapping_metrics import evaluate_mapping
from backend.ingest.capture_reader import CaptureReaderConfig
from backend.pipeline import MapConfig, build_map
from edge_agent.config import AgentConfig
from edge_agent.run import run_agent
from shared.sim.pipeline import SimConfig, run_sim
from shared.sim.scenes import generate_world
from shared.sim.trajectory import lap_duration_s

STANDARD_SCENE, STANDARD_SEED = "office", 7


@pytest.mark.slow
def test_one_lap_of_the_standard_scene_maps_with_recall_and_few_duplicates(tmp_path):
    world = generate_world(STANDARD_SCENE, STANDARD_SEED)
    sim = SimConfig(scene=STANDARD_SCENE, seed=STANDARD_SEED, seconds=math.ceil(lap_duration_s(world.patrol_loop)),
                    out=tmp_path / "sim")
    sim.camera.rate_hz = 3.0
    run_sim(sim)
    agent = AgentConfig()
    agent.sim.replay = tmp_path / "sim"
    agent.recorder.output_dir = tmp_path
    agent.recorder.capture_name = "capture"
    agent.health.console = False
    capture = run_agent(agent).capture_dir

    config = MapConfig(capture=capture, out=tmp_path / "run", ingest=CaptureReaderConfig(frame_stride=1))
    config.perception.segmenter = "simulated"
    config.perception.embedder = "simulated"
    config.viz.enabled = False
    result = build_map(config)
    metrics = evaluate_mapping(result.objects, result.world, result.seen_pixels)
    print(metrics.summary(), metrics.missed)
    assert metrics.ground_truth_seen >= 30  # a full lap sees most of the office's 43 objects of interest
    assert metrics.recall >= 0.9, metrics.summary()
    assert metrics.duplicate_rate <= 0.05, metrics.summary()
    assert metrics.impure_objects <= 0.05 * metrics.fused_objects, metrics.summary()

"""Helpers for tests that run the edge agent on the synthetic world and build what it records."""

from __future__ import annotations

from pathlib import Path

from edge_agent.config import AgentConfig
from edge_agent.run import run_agent
from shared.sim.pipeline import SimConfig, run_sim


def replay_agent_config(sim_run: Path, output_dir: Path, capture_name: str | None = None) -> AgentConfig:
    """The agent replaying a `rag3dsg sim` run as fast as possible, console quiet; the capture goes
    to output_dir (named `capture_name`, or the recorder's default name)."""
    config = AgentConfig()
    config.sim.replay = sim_run
    config.recorder.output_dir = output_dir
    if capture_name is not None:
        config.recorder.capture_name = capture_name
    config.health.console = False
    return config


def record_sim_capture(sim: SimConfig, output_dir: Path, capture_name: str = "capture") -> Path:
    """Render `sim` (into sim.out) and record it with the agent; returns the capture directory."""
    run_sim(sim)
    return run_agent(replay_agent_config(sim.out, output_dir, capture_name)).capture_dir


def simulated_build(config, frame_stride: int):
    """A map/build config on a synthetic capture: simulated providers, every `frame_stride`-th
    frame, every object kept however rarely seen, no Rerun recording."""
    from backend.ingest.capture_reader import CaptureReaderConfig

    config.ingest = CaptureReaderConfig(frame_stride=frame_stride)
    from backend.simulated.configs import SimulatedEmbedderConfig, SimulatedSegmenterConfig, SimulatedVlmConfig

    config.perception.segmenter, config.perception.embedder = SimulatedSegmenterConfig(), SimulatedEmbedderConfig()
    if hasattr(config, "providers"):  # a build (a map config has no semantics providers)
        config.providers.vlm = SimulatedVlmConfig()
    config.maintenance.min_observations = 1
    config.viz.enabled = False
    return config

"""The edge agent's configuration: one typed tree, loaded from YAML, overridable by flags, and
saved as `agent_config.yaml` inside every capture directory.

    edge-agent run --config deploy/jetson/agent.yaml                  # live sensors
    edge-agent run --sim office --seed 7 --seconds 20 --out DIR       # the synthetic world
    edge-agent run --sim office --stream.enabled --stream.zenoh.listen tcp/0.0.0.0:7447   # and stream it
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro

from edge_agent.sensors.ch110_serial import Ch110Config
from edge_agent.sensors.lio import LioConfig
from edge_agent.sensors.realsense import RealSenseConfig
from edge_agent.sensors.scout_mini import ScoutBaseConfig
from edge_agent.teleop.zenoh_commands import TeleopConfig
from shared.capture.recorder import RecorderConfig
from edge_agent.sinks.zenoh_publisher import StreamConfig
from edge_agent.sync.clock import ClockAlignConfig
from edge_agent.sync.pairing import PairingConfig
from edge_agent.sync.poses import PoseConfig
from shared.topics import validate_robot_name
from shared.errors import ConfigError


@dataclass
class SimSourceConfig:
    """Drive the agent from the synthetic world instead of devices (a simulation, named as one)."""

    scene: Annotated[Optional[str], tyro.conf.arg(aliases=["--sim"])] = None
    """Scene of the synthetic world (office, living_room, kitchen); set it to use simulated sensors."""
    seed: Annotated[int, tyro.conf.arg(aliases=["--seed"])] = 7
    """Seed of the synthetic world and its sensor noise."""
    seconds: Annotated[float, tyro.conf.arg(aliases=["--seconds"])] = 20.0
    """Length of the simulated capture in seconds."""
    replay: Optional[Path] = None
    """An existing `rag3dsg sim` directory to replay instead of rendering a new one."""
    realtime: bool = False
    """Deliver samples at their simulated times (True) or as fast as the agent takes them (False)."""
    preload_images: bool = False
    """Decode all images before the replay starts (benchmarks: keeps PNG decoding out of the agent's cost)."""
    record_ground_truth: bool = True
    """Record the synthetic world's instance images on /sim/instance (off: only what a real robot records)."""
    teleop: Annotated[bool, tyro.conf.arg(aliases=["--teleop"])] = False
    """Drive the synthetic robot live with `rag3dsg teleop` instead of replaying the scripted lap: a simulated
    SCOUT MINI on a virtual CAN bus behind the real driver and teleop gate, sensors rendered where it is, stopped
    by walls and furniture; the run lasts --seconds (edge_agent/sensors/sim_live.py)."""
    camera_rate_hz: float = 5.0
    """Camera rate of the live synthetic robot (--teleop), Hz: the renderer takes 65-120 ms a frame, so not 30 Hz."""

    def __post_init__(self) -> None:
        if self.scene is not None:
            from shared.sim.scenes import SCENES

            if self.scene not in SCENES:
                raise ConfigError(f"unknown scene {self.scene!r} for --sim; choose one of {', '.join(SCENES)}")
        if not self.seconds > 0:
            raise ConfigError(f"sim.seconds must be positive, got {self.seconds!r}")
        if not 0.5 <= self.camera_rate_hz <= 30:
            raise ConfigError(f"sim.camera_rate_hz must be within 0.5..30, got {self.camera_rate_hz!r}")
        if self.teleop and (self.scene is None or self.replay is not None):
            raise ConfigError("--teleop drives a synthetic world live: give --sim SCENE, without --sim.replay")


@dataclass
class QueueConfig:
    """Queues between the reader threads and the pipeline."""

    image_capacity: int = 60
    """Colour and depth frames waiting to be written (2 s at 30 Hz each); beyond it the oldest is dropped and counted."""

    def __post_init__(self) -> None:
        if self.image_capacity < 2:
            raise ConfigError(f"queues.image_capacity must be at least 2, got {self.image_capacity!r}")


@dataclass
class HealthConfig:
    """The agent's health report on /agent/health and the console."""

    interval_s: float = 1.0
    """Seconds between reports."""
    console: bool = True
    """Also print a one-line summary per report."""
    stale_after_s: float = 2.0
    """A stream silent for this long is reported as an error."""

    def __post_init__(self) -> None:
        if not self.interval_s > 0:
            raise ConfigError(f"health.interval_s must be positive, got {self.interval_s!r}")


@dataclass
class AgentConfig:
    """Everything the edge agent needs for one run."""

    robot: str = "scout"
    """Robot name: its chunk in the Zenoh keys (rag3dsg/<robot>/...)."""
    camera: Literal["realsense", "none"] = "realsense"
    """Colour/depth source when not simulated."""
    imu: Literal["ch110", "none"] = "ch110"
    """IMU source when not simulated."""
    odometry: Literal["zenoh", "none"] = "zenoh"
    """LIO odometry source when not simulated (FAST-LIO2 through zenoh-bridge-ros2dds)."""
    lio_time_base: Literal["device", "host"] = "device"
    """'host' when FAST-LIO2's stamps are already on the Jetson's clock (PTP, or the LiDAR driver's host-time
    mode); 'device' to align the LiDAR clock to the host clock from receive times."""
    jpeg_quality: int = 90
    """JPEG quality of the recorded colour images (0-100)."""
    sim: SimSourceConfig = field(default_factory=SimSourceConfig)
    """Simulated sensors (set --sim SCENE to use them)."""
    realsense: RealSenseConfig = field(default_factory=RealSenseConfig)
    """The D435."""
    ch110: Ch110Config = field(default_factory=Ch110Config)
    """The CH110 IMU."""
    lio: LioConfig = field(default_factory=LioConfig)
    """Where FAST-LIO2's odometry arrives on Zenoh."""
    base: ScoutBaseConfig = field(default_factory=ScoutBaseConfig)
    """The SCOUT MINI chassis on CAN (off unless base.enabled)."""
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    """Driving the base from `rag3dsg teleop` through the safety gate (off unless teleop.enabled; needs base.enabled)."""
    imu_clock: ClockAlignConfig = field(default_factory=lambda: ClockAlignConfig(latency_floor_s=0.001))
    """Aligning the CH110's millisecond counter to the host clock (USB-serial latency floor about 1 ms)."""
    lio_clock: ClockAlignConfig = field(default_factory=lambda: ClockAlignConfig(latency_floor_s=0.02))
    """Aligning the LiDAR clock to the host clock when lio_time_base is 'device' (FAST-LIO2 needs about 20 ms a scan)."""
    pairing: PairingConfig = field(default_factory=PairingConfig)
    """Colour/depth pairing (the paper's 50 ms bound)."""
    poses: PoseConfig = field(default_factory=PoseConfig)
    """Camera poses at the colour stamps: interpolation, IMU propagation, limits, extrinsics."""
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    """The MCAP capture on disk."""
    queues: QueueConfig = field(default_factory=QueueConfig)
    """Queue sizes."""
    health: HealthConfig = field(default_factory=HealthConfig)
    """Health reporting."""
    stream: StreamConfig = field(default_factory=StreamConfig)
    """Live streaming over Zenoh with backfill (off unless stream.enabled)."""

    def __post_init__(self) -> None:
        validate_robot_name(self.robot)
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError(f"jpeg_quality must be 0..100, got {self.jpeg_quality!r}")

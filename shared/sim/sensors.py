"""The synthetic world's non-image sensor streams, in one import: IMU, LIO odometry, clocks and
the camera's frame timing (the images themselves come from shared.sim.render).

    imu    = simulate_imu(trajectory, extrinsics, ImuConfig(), duration_s, rng)
    lio    = simulate_lio(trajectory, extrinsics, SimulatedLioConfig(), duration_s, rng)
    frames = simulate_camera_times(CameraTimingConfig(), duration_s, rng)

Each stream has its own clock (ClockConfig); true time is the host's clock from the run's start.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.sim.checks import as_generator, require_duration, require_finite, require_non_negative, require_range
from shared.sim.clocks import (
    ClockConfig,
    device_stamps_ns,
    host_receive_ns,
    sample_times_ns,
    strictly_increasing,
)
from shared.sim.imu import (
    CH110_G_MPS2,
    Ch110Record,
    ImuConfig,
    ImuReadings,
    ImuStream,
    from_ch110_units,
    simulate_imu,
    to_ch110_units,
)
from shared.sim.lio import SimulatedLioConfig, OdometryStream, simulate_lio
from shared.errors import ConfigError

PAIRING_BOUND_S = 0.05
"""Colour and depth frames of one capture must be stamped within this of each other (RAG-3DSG's bound)."""


def _default_camera_clock() -> ClockConfig:
    # The D435 with global time on stamps in the host's time base; USB transfer takes ~35 ms.
    return ClockConfig(offset_s=0.0, drift_ppm=0.0, jitter_s=1e-4, latency_s=0.035, latency_jitter_s=0.01)


@dataclass
class CameraTimingConfig:
    """When the RGB-D camera captures frames and how they are stamped."""

    rate_hz: float = 30.0
    """Frame rate, Hz (the D435 runs at 6, 15, 30, 60 or 90)."""
    depth_offset_s: float = 0.003
    """Depth capture time minus colour capture time, seconds (the two sensors are not exposed together)."""
    depth_offset_jitter_s: float = 0.0005
    """Frame-to-frame standard deviation of depth_offset_s, seconds."""
    dropped_fraction: float = 0.0
    """Fraction of frames lost at random before they reach the host (0 keeps every frame)."""
    clock: ClockConfig = field(default_factory=_default_camera_clock)
    """The camera's clock (stamps both colour and depth) and the USB delivery delay."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        require_range(owner, "rate_hz", self.rate_hz, 1.0, 90.0)
        require_finite(owner, "depth_offset_s", self.depth_offset_s)
        require_non_negative(owner, "depth_offset_jitter_s", self.depth_offset_jitter_s)
        worst_gap = abs(self.depth_offset_s) + 5 * self.depth_offset_jitter_s + 5 * self.clock.jitter_s
        if worst_gap >= PAIRING_BOUND_S:
            raise ConfigError(f"{owner}: depth_offset_s {self.depth_offset_s} with its jitter can separate colour and "
                             f"depth by {worst_gap:.3f} s, beyond the {PAIRING_BOUND_S} s pairing bound")
        require_range(owner, "dropped_fraction", self.dropped_fraction, 0.0, 0.9)
        if not isinstance(self.clock, ClockConfig):
            raise ConfigError(f"{owner}.clock must be a ClockConfig, got {type(self.clock).__name__}")


@dataclass(eq=False)
class CameraTimes:
    """Timing of the N frames that reach the host (dropped frames are absent)."""

    frame_number: np.ndarray
    """(N,) int64 camera frame counter; gaps mark dropped frames."""
    t_true_ns: np.ndarray
    """(N,) int64 true colour capture times: render the frame's pose at this time."""
    t_true_depth_ns: np.ndarray
    """(N,) int64 true depth capture times."""
    color_stamp_ns: np.ndarray
    """(N,) int64 colour image stamps in the camera's clock."""
    depth_stamp_ns: np.ndarray
    """(N,) int64 depth image stamps in the camera's clock."""
    host_receive_ns: np.ndarray
    """(N,) int64 arrival of the frameset (after both images exist) at the host."""

    def __len__(self) -> int:
        return len(self.t_true_ns)


def simulate_camera_times(config: CameraTimingConfig, duration_s: float, rng: np.random.Generator | int) -> CameraTimes:
    """Frame times k / rate_hz within [0, duration_s], stamped, delivered and thinned by drops."""
    duration_s = require_duration(duration_s)
    rng = as_generator(rng)
    t_color = sample_times_ns(config.rate_hz, duration_s)
    n = len(t_color)
    offsets = config.depth_offset_s + config.depth_offset_jitter_s * rng.standard_normal(n)
    t_depth = np.maximum(t_color + np.round(offsets * 1e9).astype(np.int64), 0)
    color_stamp = device_stamps_ns(t_color, config.clock, rng)
    depth_stamp = device_stamps_ns(t_depth, config.clock, rng)
    host = host_receive_ns(np.maximum(t_color, t_depth), config.clock, rng)
    kept = rng.random(n) >= config.dropped_fraction
    return CameraTimes(
        frame_number=np.arange(n, dtype=np.int64)[kept],
        t_true_ns=t_color[kept],
        t_true_depth_ns=t_depth[kept],
        color_stamp_ns=color_stamp[kept],
        depth_stamp_ns=depth_stamp[kept],
        host_receive_ns=host[kept],
    )


__all__ = [
    "CH110_G_MPS2",
    "PAIRING_BOUND_S",
    "CameraTimes",
    "CameraTimingConfig",
    "Ch110Record",
    "ClockConfig",
    "ImuConfig",
    "ImuReadings",
    "ImuStream",
    "SimulatedLioConfig",
    "OdometryStream",
    "device_stamps_ns",
    "from_ch110_units",
    "host_receive_ns",
    "sample_times_ns",
    "simulate_camera_times",
    "simulate_imu",
    "simulate_lio",
    "strictly_increasing",
    "to_ch110_units",
]

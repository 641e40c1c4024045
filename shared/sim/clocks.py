"""Sensor clocks: sample grids, device stamps and host receive times, all int64 nanoseconds.

True time is the host's (the Jetson's) clock, counted from the start of the simulated run.
A device stamps each sample with its own clock, which is offset from the host's, runs fast or
slow (drift), and jitters:

    device_stamp = t_true + offset + drift * t_true + jitter

and the host receives the sample `latency` later (never before it happened):

    host_receive = t_true + latency,   latency ~ uniform(latency_s +- latency_jitter_s) >= 0

Both streams are forced strictly increasing (a device clock never runs backwards, and a serial
or USB link delivers in order), by the smallest nanosecond nudges that achieve it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.sim.checks import require_finite, require_non_negative, require_positive
from shared.timeutil import seconds_to_ns
from shared.errors import ConfigError

NS_PER_S = 1_000_000_000


@dataclass
class ClockConfig:
    """One sensor's clock relative to the host's, and the delay until the host receives a sample."""

    offset_s: float = 0.0
    """Device clock minus host clock at t_true = 0, seconds (0 for a clock synchronised by PTP or global time)."""
    drift_ppm: float = 0.0
    """Rate error of the device clock, parts per million (positive: the device clock runs fast)."""
    jitter_s: float = 0.0
    """Standard deviation of white noise on each device stamp, seconds."""
    latency_s: float = 0.0
    """Mean delay from the sample's true time to its arrival at the host, seconds."""
    latency_jitter_s: float = 0.0
    """Half-width of the uniform spread of the delay around latency_s, seconds (at most latency_s)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        require_finite(owner, "offset_s", self.offset_s)
        require_finite(owner, "drift_ppm", self.drift_ppm)
        if abs(self.drift_ppm) > 10_000:
            raise ConfigError(f"{owner}.drift_ppm must be within +-10000 ppm (1 %), got {self.drift_ppm!r}")
        for name in ("jitter_s", "latency_s", "latency_jitter_s"):
            require_non_negative(owner, name, getattr(self, name))
        if self.latency_jitter_s > self.latency_s:
            raise ConfigError(f"{owner}.latency_jitter_s ({self.latency_jitter_s}) exceeds latency_s ({self.latency_s}): "
                             "a sample would reach the host before it happened")

    @classmethod
    def synchronised(cls, latency_s: float = 0.0) -> ClockConfig:
        """A device clock equal to the host's (PTP or global time on), with a fixed delivery delay."""
        return cls(latency_s=latency_s)


def sample_times_ns(rate_hz: float, duration_s: float, start_s: float = 0.0) -> np.ndarray:
    """True sample times k / rate_hz for every k with start_s <= t <= duration_s, as int64 ns."""
    require_positive("sample_times_ns", "rate_hz", rate_hz)
    require_non_negative("sample_times_ns", "duration_s", duration_s)
    first = math.ceil(start_s * rate_hz - 1e-9)
    last = math.floor(duration_s * rate_hz + 1e-9)
    k = np.arange(first, last + 1, dtype=np.int64)
    return np.round(k * (NS_PER_S / rate_hz)).astype(np.int64)


def device_stamps_ns(t_true_ns: np.ndarray, clock: ClockConfig, rng: np.random.Generator) -> np.ndarray:
    """The device's own stamps of samples taken at t_true_ns (strictly increasing)."""
    t = np.asarray(t_true_ns, dtype=np.int64)
    jitter = rng.normal(0.0, 1.0, len(t)) * clock.jitter_s
    # The offset can be large (a clock counting from its power-on); keep it in integer ns.
    error_ns = np.round(t * (clock.drift_ppm * 1e-6) + jitter * NS_PER_S).astype(np.int64)
    return strictly_increasing(t + seconds_to_ns(float(clock.offset_s)) + error_ns)


def host_receive_ns(t_true_ns: np.ndarray, clock: ClockConfig, rng: np.random.Generator) -> np.ndarray:
    """Host arrival times of samples taken at t_true_ns: never before t_true, strictly increasing."""
    t = np.asarray(t_true_ns, dtype=np.int64)
    latency = clock.latency_s + clock.latency_jitter_s * rng.uniform(-1.0, 1.0, len(t))
    delay_ns = np.maximum(np.round(latency * NS_PER_S), 0).astype(np.int64)
    return strictly_increasing(t + delay_ns)


def strictly_increasing(stamps_ns: np.ndarray) -> np.ndarray:
    """Raise each stamp to at least 1 ns after its predecessor (stamps never move earlier)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    index = np.arange(len(stamps), dtype=np.int64)
    # s'_k = max(s_k, s'_{k-1} + 1) is a running maximum of s_k - k, shifted back by k.
    return np.maximum.accumulate(stamps - index) + index if len(stamps) else stamps.copy()

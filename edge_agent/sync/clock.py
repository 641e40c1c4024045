"""Map a device's clock onto the host's wall clock, online, from (device stamp, host receive) pairs.

Every sample a device sends carries its own stamp d and reaches us at host time h. With the
device clock offset from the host's and a transport delay that varies but is never negative,

    h - d = latency - (device minus host offset),   latency >= latency_floor,

so the smallest h - d seen recently (the lower envelope) is the offset plus the smallest
latency: the samples that travelled fastest tell the truth, the slow ones are ignored. The
mapping is then

    to_host(d) = d + envelope - latency_floor_ns

where latency_floor_ns is the known minimum delay that no sample beats (USB/serial buffering,
FAST-LIO2's processing time before it publishes). A floor set too low shifts every stamp later by
the difference; it cannot be observed from the stamps alone.

A device clock that runs fast or slow makes h - d slope in time. The minimum of each bucket of
`window_s` is kept for `drift_window_s`; a straight line through those minima gives the slope,
and the envelope is taken over values corrected by that slope, so a long window does not lag.

What it cannot explain it reports instead of absorbing silently: a sample below the envelope by
more than `step_threshold_s` (the device clock jumped forward or the host clock stepped back), a
rise above it that persists for `step_confirm_s` (a device reboot, a PTP change), or a drift rate
beyond `max_plausible_drift_ppm`. After a step the estimator starts over from the new samples.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from shared.timeutil import NS_PER_SECOND, seconds_to_ns
from shared.errors import ConfigError

_log = logging.getLogger(__name__)
_MAX_RISING = 4096
"""Samples held while a rise is unconfirmed; more than this confirms it (bounds memory)."""


@dataclass
class ClockAlignConfig:
    """How one device clock is mapped onto the host clock (see edge_agent.sync.clock)."""

    latency_floor_s: float = 0.0
    """Smallest delay from capture to host arrival that no sample beats, seconds (transport, processing);
    subtracted from the envelope. Example: 0.001 for the CH110 on USB serial, 0.02 for FAST-LIO2."""
    window_s: float = 10.0
    """Length of the sliding window (host time) whose smallest host-minus-device difference is the envelope, seconds."""
    estimate_drift: bool = True
    """Fit the device clock's rate error from the envelope over drift_window_s and correct for it."""
    drift_window_s: float = 120.0
    """How far back the drift fit looks, seconds (bucket minima of window_s each)."""
    drift_min_span_s: float = 30.0
    """Time the bucket minima must span before a drift estimate is applied, seconds."""
    max_plausible_drift_ppm: float = 500.0
    """A fitted drift beyond this many ppm is reported as an anomaly and not applied (a quartz clock stays near 100 ppm)."""
    step_threshold_s: float = 0.1
    """A change of the offset beyond this is a clock step, seconds; keep it above the latency's spread."""
    step_confirm_s: float = 1.0
    """How long every sample must sit more than step_threshold_s above the envelope before a rise counts as a step, seconds."""
    max_latency_s: float = 2.0
    """A sample later than the envelope by more than this is a step at once (no transport delays a sample that long), seconds."""
    max_messages: int = 20
    """How many of the latest anomaly messages are kept for the health report."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("window_s", "drift_window_s", "step_threshold_s", "step_confirm_s", "max_latency_s",
                     "max_plausible_drift_ppm"):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(f"{owner}.{name} must be positive, got {value!r}")
        for name in ("latency_floor_s", "drift_min_span_s"):
            value = getattr(self, name)
            if not value >= 0:
                raise ConfigError(f"{owner}.{name} must be non-negative, got {value!r}")
        if self.drift_window_s < 3 * self.window_s:
            raise ConfigError(f"{owner}.drift_window_s ({self.drift_window_s}) must hold at least three windows "
                             f"of window_s ({self.window_s})")
        if self.max_latency_s < self.step_threshold_s:
            raise ConfigError(f"{owner}.max_latency_s ({self.max_latency_s}) must be at least step_threshold_s "
                             f"({self.step_threshold_s})")
        if self.max_messages < 1:
            raise ConfigError(f"{owner}.max_messages must be at least 1, got {self.max_messages!r}")


@dataclass
class ClockHealth:
    """What the health report shows about one aligned clock."""

    samples: int
    """Pairs observed since start."""
    offset_ns: int | None
    """Current host-minus-device offset (latency floor removed), ns; None before the first sample."""
    drift_ppm: float
    """Applied drift estimate, ppm (positive: the device clock runs fast); 0 until it is trusted."""
    steps: int
    """Clock steps detected (each restarts the estimate)."""
    implausible_drift: int
    """Times the fitted drift was beyond the plausible limit (and not applied)."""
    latency_outliers: int
    """Samples that arrived more than step_threshold_s later than the envelope predicts (not steps)."""
    messages: list[str] = field(default_factory=list)
    """The latest anomaly messages, oldest first."""

    @property
    def anomalies(self) -> int:
        return self.steps + self.implausible_drift


class ClockAligner:
    """Online device-clock to host-clock mapping; feed `update()` with every sample's pair."""

    def __init__(self, config: ClockAlignConfig | None = None, name: str = "clock"):
        self.config = config or ClockAlignConfig()
        self.name = name
        c = self.config
        self._floor_ns = int(seconds_to_ns(float(c.latency_floor_s)))
        self._window_ns = int(seconds_to_ns(float(c.window_s)))
        self._drift_window_ns = int(seconds_to_ns(float(c.drift_window_s)))
        self._step_ns = int(seconds_to_ns(float(c.step_threshold_s)))
        self._confirm_ns = int(seconds_to_ns(float(c.step_confirm_s)))
        self._max_latency_ns = int(seconds_to_ns(float(c.max_latency_s)))
        self.samples = 0
        self.steps = 0
        self.implausible_drift = 0
        self.latency_outliers = 0
        self.messages: deque[str] = deque(maxlen=c.max_messages)
        self._drift_flagged = False
        self._reset()

    # public ---------------------------------------------------------------------------
    def update(self, device_stamp_ns: int, host_receive_ns: int) -> int:
        """Take one sample's pair and return its capture time on the host clock."""
        device, host = int(device_stamp_ns), int(host_receive_ns)
        self.samples += 1
        diff = host - device
        if self._ref_device_ns is None:
            self._ref_device_ns = device
        else:
            residual = diff - self._envelope_at(device)
            if residual < -self._step_ns:
                self._step(f"offset fell by {-residual / 1e6:.3f} ms (device clock jumped forward or host clock stepped back)")
                self._ref_device_ns = device
            elif residual > self._step_ns:
                self._rising.append((device, host))
                held = host - self._rising[0][1] >= self._confirm_ns and len(self._rising) >= 2
                if held or residual > self._max_latency_ns or len(self._rising) >= _MAX_RISING:
                    rise = min(d_h - d_d for d_d, d_h in self._rising) - self._envelope_at(device)
                    risen = list(self._rising)
                    self._step(f"offset rose by {rise / 1e6:.3f} ms over {len(risen)} samples "
                               "(device reboot, clock reset or PTP change)")
                    self._ref_device_ns = risen[0][0]
                    for d, h in risen:
                        self._insert(d, h)
                    return self.to_host(device)
                # Late (or the first of a step): stamped with the envelope so far, added once explained.
                return self.to_host(device)
            else:
                if self._rising:
                    self.latency_outliers += len(self._rising)
                    for d, h in self._rising:
                        self._insert(d, h)
                    self._rising.clear()
        self._insert(device, host)
        return self.to_host(device)

    def to_host(self, device_stamp_ns: int) -> int:
        """Host-clock time of a device stamp, with the current estimate."""
        if self._ref_device_ns is None:
            raise ValueError(f"{self.name}: no (device, host) pair observed yet; call update() first")
        return int(device_stamp_ns) + self._envelope_at(int(device_stamp_ns)) - self._floor_ns

    @property
    def offset_ns(self) -> int | None:
        """Host minus device time at the newest sample, latency floor removed; None before any sample."""
        if self._last_device_ns is None:
            return None
        return self._envelope_at(self._last_device_ns) - self._floor_ns

    @property
    def drift_ppm(self) -> float:
        """Applied drift of the device clock, ppm (positive: it runs fast); 0 until trusted."""
        return -self._slope * 1e6

    @property
    def in_doubt(self) -> bool:
        """True while samples arrive late beyond step_threshold_s and it is not yet clear whether
        it is a latency spike or a clock step (stamps meanwhile use the previous estimate)."""
        return bool(self._rising)

    def health(self) -> ClockHealth:
        return ClockHealth(self.samples, self.offset_ns, self.drift_ppm, self.steps, self.implausible_drift,
                           self.latency_outliers, list(self.messages))

    # internals ------------------------------------------------------------------------
    def _reset(self) -> None:
        self._ref_device_ns: int | None = None
        self._last_device_ns: int | None = None
        self._slope = 0.0
        # Sliding-window minimum of diff - slope * (device - ref): a deque whose values increase.
        self._window: deque[tuple[int, int, float]] = deque()  # (host, device, corrected value)
        self._all: deque[tuple[int, int, int]] = deque()  # (host, device, diff) within the window, for refits
        self._buckets: deque[tuple[int, int, int]] = deque()  # (bucket start host, device, diff) at the bucket minimum
        self._rising: list[tuple[int, int]] = []

    def _step(self, what: str) -> None:
        self.steps += 1
        self._note(f"{self.name}: clock step: {what}; estimate restarted")
        self._reset()

    def _note(self, message: str) -> None:
        _log.warning(message)
        self.messages.append(message)

    def _corrected(self, device: int, diff: int) -> float:
        return diff - self._slope * (device - self._ref_device_ns)

    def _envelope_at(self, device: int) -> int:
        if not self._window:
            return self._buckets[-1][2] if self._buckets else 0
        return int(round(self._window[0][2] + self._slope * (device - self._ref_device_ns)))

    def _insert(self, device: int, host: int) -> None:
        diff = host - device
        self._last_device_ns = device
        self._all.append((host, device, diff))
        value = self._corrected(device, diff)
        while self._window and self._window[-1][2] >= value:
            self._window.pop()
        self._window.append((host, device, value))
        while self._all and self._all[0][0] < host - self._window_ns:
            self._all.popleft()
        while self._window and self._window[0][0] < host - self._window_ns:
            self._window.popleft()
        self._update_buckets(host, device, diff)

    def _update_buckets(self, host: int, device: int, diff: int) -> None:
        if self._buckets and host - self._buckets[-1][0] < self._window_ns:
            if diff < self._buckets[-1][2]:
                self._buckets[-1] = (self._buckets[-1][0], device, diff)
            return
        self._buckets.append((host, device, diff))
        while self._buckets and self._buckets[0][0] < host - self._drift_window_ns:
            self._buckets.popleft()
        if self.config.estimate_drift:
            self._refit_drift()

    def _refit_drift(self) -> None:
        # Fit on closed buckets only: the newest one has barely started.
        closed = list(self._buckets)[:-1]
        if len(closed) < 3 or closed[-1][1] - closed[0][1] < self.config.drift_min_span_s * NS_PER_SECOND:
            return
        x = np.array([b[1] - self._ref_device_ns for b in closed], dtype=float)
        y = np.array([b[2] for b in closed], dtype=float)
        slope = float(np.polyfit(x, y, 1)[0])
        if abs(slope) * 1e6 > self.config.max_plausible_drift_ppm:
            if not self._drift_flagged:
                self.implausible_drift += 1
                self._drift_flagged = True
                self._note(f"{self.name}: fitted drift {-slope * 1e6:.1f} ppm is beyond "
                           f"{self.config.max_plausible_drift_ppm} ppm; not applied")
            slope = 0.0
        else:
            self._drift_flagged = False
        if slope != self._slope:
            self._slope = slope
            self._window.clear()
            for h, d, diff in self._all:
                value = self._corrected(d, diff)
                while self._window and self._window[-1][2] >= value:
                    self._window.pop()
                self._window.append((h, d, value))

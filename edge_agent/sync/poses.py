"""The camera pose at each colour stamp, from LIO odometry and, across its gaps, the IMU.

Odometry gives T_odom_body (FAST-LIO2: the IMU frame "body" in "camera_init" = odom) at scan
ends. For a colour stamp t between two states a <= t <= b no further apart than
max_interpolation_gap_s, the body pose is interpolated (linear translation, rotation slerp:
shared.se3.interpolate) and chained with the fixed transforms:

    T_map_camera(t) = T_map_odom @ T_odom_body(t) @ T_body_camera

Interpolating the body, not the camera, keeps the camera's lever arm exact. When the states
around t are further apart, the last state before t is propagated to t with the IMU (gtsam
preintegration, zero bias), for at most max_propagation_s. Anything else (no state before t, a
longer span, gtsam or the IMU missing) gives an "unposed" estimate with the reason; nothing is
extrapolated past the configured limits.

The pipeline submits colour stamps as frames arrive and pops resolved estimates in submit order:
a frame whose later bracketing state has not arrived waits (LIO publishes 20-60 ms after the
scan end) until it arrives or max_wait_s of host time has passed. Odometry and IMU history is
kept for history_s behind the newest sample, so memory stays bounded.
"""

from __future__ import annotations

import bisect
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from edge_agent.sensors.base import ImuSample, OdometrySample
from edge_agent.sync.imu_propagation import ImuHistory, load_gtsam, propagate
from shared.frames import Extrinsics, MountPose
from shared.se3 import Pose, interpolate
from shared.timeutil import NS_PER_SECOND, seconds_to_ns
from shared.errors import ConfigError

INTERPOLATED = "interpolated"
IMU_PROPAGATED = "imu_propagated"
UNPOSED = "unposed"
VELOCITY_SOURCES = ("auto", "twist", "finite_difference")


@dataclass
class PoseConfig:
    """How camera poses are computed from odometry and the IMU (see edge_agent.sync.poses)."""

    max_interpolation_gap_s: float = 0.25
    """Largest spacing of the two odometry states around a frame that is interpolated, seconds (LIO at 10 Hz: 0.1)."""
    max_propagation_s: float = 0.5
    """Longest IMU propagation from the last odometry state before a frame, seconds; beyond it the frame is unposed."""
    max_wait_s: float = 0.5
    """How long (host time after the frame's stamp) to wait for the odometry state after a frame before deciding, seconds."""
    history_s: float = 3.0
    """Odometry and IMU kept behind the newest sample, seconds; frames older than that are unposed."""
    max_pending: int = 64
    """Frames waiting for odometry at most; beyond this the oldest is decided with what is there."""
    max_imu_gap_s: float = 0.02
    """Largest hole in the IMU stream a propagation integrates across, seconds (200 Hz: 0.005)."""
    velocity_source: str = "auto"
    """Velocity at the start of a propagation: "twist" (the odometry's body-frame twist), "finite_difference"
    (from the two states before the gap; stock FAST-LIO2 leaves the twist at zero), or "auto" (the twist
    unless it is all zero)."""
    gravity_mps2: float = 9.80665
    """Magnitude of gravity, m/s^2."""
    estimate_gravity_at_rest: bool = True
    """Take gravity's direction in the odom frame from the accelerometer while the odometry shows the robot at rest
    (camera_init is the IMU at start-up, not necessarily level); otherwise -z of the map frame."""
    rest_duration_s: float = 0.5
    """Time at rest the gravity estimate averages over, seconds."""
    rest_speed_mps: float = 0.005
    """Largest speed between two odometry states that counts as rest, m/s."""
    rest_rate_radps: float = 0.005
    """Largest rotation rate between two odometry states that counts as rest, rad/s."""
    map_to_odom: MountPose = field(default_factory=MountPose)
    """map -> odom (FAST-LIO2's camera_init); identity until a map alignment is known."""
    extrinsics: Extrinsics = field(default_factory=Extrinsics)
    """The robot's sensor mounts; T_body_camera = extrinsics.T_imu_camera()."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("max_interpolation_gap_s", "max_wait_s", "history_s", "max_imu_gap_s", "gravity_mps2",
                     "rest_duration_s", "rest_speed_mps", "rest_rate_radps"):
            value = getattr(self, name)
            if not value > 0:
                raise ConfigError(f"{owner}.{name} must be positive, got {value!r}")
        if not self.max_propagation_s >= 0:
            raise ConfigError(f"{owner}.max_propagation_s must be non-negative, got {self.max_propagation_s!r}")
        if self.history_s < self.max_wait_s + max(self.max_propagation_s, self.max_interpolation_gap_s):
            raise ConfigError(f"{owner}.history_s ({self.history_s}) must cover max_wait_s plus the longer of "
                             "max_propagation_s and max_interpolation_gap_s")
        if self.max_pending < 1:
            raise ConfigError(f"{owner}.max_pending must be at least 1, got {self.max_pending!r}")
        if self.velocity_source not in VELOCITY_SOURCES:
            raise ConfigError(f"{owner}.velocity_source must be one of {VELOCITY_SOURCES}, got {self.velocity_source!r}")


@dataclass
class PoseEstimate:
    """The camera pose at one colour stamp, or why there is none."""

    stamp_ns: int
    """The colour frame's capture stamp (host clock)."""
    T_map_camera: Optional[Pose]
    """Camera optical frame in the map frame; None when unposed."""
    method: str
    """"interpolated", "imu_propagated" or "unposed"."""
    gap_ns: int
    """Interpolated: spacing of the bracketing states. Propagated or unposed: time from the last state
    before the frame (0 when there is none)."""
    reason: str = ""
    """Why the frame is unposed (empty otherwise)."""
    T_odom_body: Optional[Pose] = None
    """The body (IMU) pose in the odom frame at the stamp, for TF; None when unposed."""

    @property
    def posed(self) -> bool:
        return self.T_map_camera is not None


@dataclass
class PoserStats:
    """Counters for the health report."""

    interpolated: int = 0
    """Frames posed by interpolation between two odometry states."""
    imu_propagated: int = 0
    """Frames posed by IMU propagation across an odometry gap."""
    unposed: int = 0
    """Frames left without a pose (recorded and flagged)."""
    unposed_reasons: Counter = field(default_factory=Counter)
    """Unposed frames by short cause."""
    odometry_out_of_order: int = 0
    """Odometry states that arrived older than the newest one."""
    gravity_source: str = "map -z"
    """Where the propagation's gravity direction comes from."""


def _stamp(sample, what: str) -> int:
    if sample.stamp_ns is None:
        raise ValueError(f"{what} with device stamp {sample.device_stamp_ns} has no host stamp_ns; map it to host time "
                         "(edge_agent.sync.clock) first")
    return int(sample.stamp_ns)


class CameraPoser:
    """Feed odometry and IMU samples, submit colour stamps, pop resolved estimates with `ready()`."""

    def __init__(self, config: PoseConfig | None = None, T_map_odom: Pose | None = None):
        self.config = config or PoseConfig()
        c = self.config
        self.T_map_odom = T_map_odom if T_map_odom is not None else c.map_to_odom.pose()
        """map -> odom; the argument overrides config.map_to_odom (the simulation knows it exactly)."""
        self.T_body_camera = c.extrinsics.T_imu_camera()
        self._max_gap_ns = int(seconds_to_ns(float(c.max_interpolation_gap_s)))
        self._max_span_ns = int(seconds_to_ns(float(c.max_propagation_s)))
        self._max_wait_ns = int(seconds_to_ns(float(c.max_wait_s)))
        self._history_ns = int(seconds_to_ns(float(c.history_s)))
        self._max_imu_gap_ns = int(seconds_to_ns(float(c.max_imu_gap_s)))
        self._odom_stamps: list[int] = []
        self._odom: list[OdometrySample] = []
        self._trimmed = False
        self.imu = ImuHistory()
        self._pending: deque[int] = deque()
        self._forced: list[PoseEstimate] = []
        self._gravity_odom = self.T_map_odom.rotation.inv().apply([0.0, 0.0, -c.gravity_mps2])
        self._rest_sum = np.zeros(3)
        self._rest_ns = 0
        self._gravity_fixed = not c.estimate_gravity_at_rest
        self.stats = PoserStats()

    # input ----------------------------------------------------------------------------
    def add_odometry(self, sample: OdometrySample) -> None:
        stamp = _stamp(sample, "odometry sample")
        if self._odom_stamps and stamp <= self._odom_stamps[-1]:
            index = bisect.bisect_left(self._odom_stamps, stamp)
            if index < len(self._odom_stamps) and self._odom_stamps[index] == stamp:
                self._odom[index] = sample
                return
            self.stats.odometry_out_of_order += 1
            self._odom_stamps.insert(index, stamp)
            self._odom.insert(index, sample)
        else:
            self._odom_stamps.append(stamp)
            self._odom.append(sample)
            if not self._gravity_fixed and len(self._odom) >= 2:
                self._observe_rest(self._odom[-2], sample)
        self._trim()

    def add_imu(self, sample: ImuSample) -> None:
        stamp = _stamp(sample, "IMU sample")
        self.imu.add(stamp, sample.linear_acceleration, sample.angular_velocity)
        # Trimmed by its own newest stamp (odometry may stall), in batches of half a second.
        if self.imu.stamps[0] < stamp - self._history_ns - NS_PER_SECOND // 2:
            self.imu.trim_before(stamp - self._history_ns)

    def submit(self, stamp_ns: int) -> None:
        """A colour frame captured at stamp_ns (host clock) wants a pose."""
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)):
            raise ValueError(f"a frame stamp must be integer nanoseconds on the host clock, got {stamp_ns!r}")
        self._pending.append(int(stamp_ns))
        while len(self._pending) > self.config.max_pending:
            self._forced.append(self._resolve(self._pending.popleft(), now_ns=None))

    # output ---------------------------------------------------------------------------
    def ready(self, now_ns: int) -> list[PoseEstimate]:
        """Estimates decided by host time now_ns, in submit order (a waiting frame holds back later ones)."""
        out, self._forced = self._forced, []
        while self._pending:
            estimate = self._resolve(self._pending[0], now_ns)
            if estimate is None:
                break
            self._pending.popleft()
            out.append(estimate)
        return out

    def flush(self) -> list[PoseEstimate]:
        """End of stream: decide every waiting frame with what has arrived."""
        out, self._forced = self._forced, []
        while self._pending:
            out.append(self._resolve(self._pending.popleft(), now_ns=None))
        return out

    @property
    def pending(self) -> int:
        return len(self._pending)

    @property
    def history_sizes(self) -> tuple[int, int]:
        """(odometry states, IMU samples) held."""
        return len(self._odom), len(self.imu)

    # decisions ------------------------------------------------------------------------
    def _resolve(self, t: int, now_ns: int | None) -> PoseEstimate | None:
        """The estimate for stamp t, or None to wait; now_ns None means decide now."""
        timed_out = now_ns is None or now_ns - t >= self._max_wait_ns
        if not self._odom:
            return self._unposed(t, 0, "no_odometry", "no odometry received yet") if timed_out else None
        i = bisect.bisect_right(self._odom_stamps, t)
        if i == 0:
            if self._trimmed:
                return self._unposed(t, 0, "too_old", f"older than the {self.config.history_s} s of odometry kept")
            first = (self._odom_stamps[0] - t) / NS_PER_SECOND
            return self._unposed(t, 0, "before_odometry", f"before the first odometry state ({first:.3f} s later)")
        a = self._odom[i - 1]
        a_ns = self._odom_stamps[i - 1]
        if a_ns == t:
            return self._posed(t, a.pose, INTERPOLATED, 0)
        if i < len(self._odom):
            b_ns = self._odom_stamps[i]
            if b_ns - a_ns <= self._max_gap_ns:
                alpha = (t - a_ns) / (b_ns - a_ns)
                return self._posed(t, interpolate(a.pose, self._odom[i].pose, alpha), INTERPOLATED, b_ns - a_ns)
        elif not timed_out:
            return None  # the state after t may still come
        return self._propagated(t, i - 1, timed_out)

    def _propagated(self, t: int, index: int, timed_out: bool) -> PoseEstimate | None:
        a_ns = self._odom_stamps[index]
        span = t - a_ns
        if span > self._max_span_ns:
            return self._unposed(t, span, "gap_too_long", f"{span / NS_PER_SECOND:.3f} s since the last odometry state "
                                 f"exceeds max_propagation_s = {self.config.max_propagation_s} s")
        gtsam, why = load_gtsam()
        if gtsam is None:
            return self._unposed(t, span, "no_gtsam", why)
        missing = self.imu.gap_reason(a_ns, t, self._max_imu_gap_ns)
        if missing:
            newest = self.imu.newest_ns
            if not timed_out and (newest is None or newest < t):
                return None  # the IMU samples up to t may still come
            return self._unposed(t, span, "imu_missing", missing)
        velocity, why = self._velocity_odom(index)
        if velocity is None:
            return self._unposed(t, span, "no_velocity", why)
        acc, gyro, dt = self.imu.pieces(a_ns, t)
        pose = propagate(gtsam, self._odom[index].pose, velocity, self._gravity_odom, acc, gyro, dt)
        return self._posed(t, pose, IMU_PROPAGATED, span)

    def _velocity_odom(self, index: int) -> tuple[np.ndarray | None, str]:
        """Velocity of the body at state `index`, in the odom frame."""
        state = self._odom[index]
        twist = np.asarray(state.linear_velocity, dtype=float)
        source = self.config.velocity_source
        if source == "twist" or (source == "auto" and np.any(twist != 0.0)):
            return state.pose.rotation.apply(twist), ""
        if index == 0:
            return None, "no odometry state before the last one to take a velocity from"
        dt_ns = self._odom_stamps[index] - self._odom_stamps[index - 1]
        if dt_ns > self._max_gap_ns:
            return None, f"the two states before the gap are {dt_ns / NS_PER_SECOND:.3f} s apart: no velocity"
        displacement = state.pose.translation - self._odom[index - 1].pose.translation
        return displacement / (dt_ns / NS_PER_SECOND), ""

    def _posed(self, t: int, T_odom_body: Pose, method: str, gap_ns: int) -> PoseEstimate:
        if method == INTERPOLATED:
            self.stats.interpolated += 1
        else:
            self.stats.imu_propagated += 1
        return PoseEstimate(t, self.T_map_odom @ T_odom_body @ self.T_body_camera, method, gap_ns, "", T_odom_body)

    def _unposed(self, t: int, gap_ns: int, cause: str, reason: str) -> PoseEstimate:
        self.stats.unposed += 1
        self.stats.unposed_reasons[cause] += 1
        return PoseEstimate(t, None, UNPOSED, gap_ns, reason)

    # memory and gravity ---------------------------------------------------------------
    def _trim(self) -> None:
        cutoff = self._odom_stamps[-1] - self._history_ns
        index = bisect.bisect_left(self._odom_stamps, cutoff) - 1  # keep one state at or before the cutoff
        if index > 0:
            del self._odom_stamps[:index], self._odom[:index]
            self._trimmed = True

    def _observe_rest(self, a: OdometrySample, b: OdometrySample) -> None:
        """While the odometry shows rest, average the specific force in the odom frame: it is -gravity."""
        a_ns, b_ns = int(a.stamp_ns), int(b.stamp_ns)
        dt = (b_ns - a_ns) / NS_PER_SECOND
        moved, turned = a.pose.distance_to(b.pose)
        if dt <= 0 or moved > self.config.rest_speed_mps * dt or turned > self.config.rest_rate_radps * dt:
            return
        lo = bisect.bisect_left(self.imu.stamps, a_ns)
        hi = bisect.bisect_right(self.imu.stamps, b_ns)
        if hi - lo < 2:
            return
        acc, _, pieces = self.imu.pieces(a_ns, b_ns)
        self._rest_sum += b.pose.rotation.apply((acc * pieces[:, None]).sum(axis=0))
        self._rest_ns += b_ns - a_ns
        if self._rest_ns >= self.config.rest_duration_s * NS_PER_SECOND:
            up = self._rest_sum / np.linalg.norm(self._rest_sum)
            self._gravity_odom = -up * self.config.gravity_mps2
            self._gravity_fixed = True
            self.stats.gravity_source = f"accelerometer at rest over {self._rest_ns / NS_PER_SECOND:.2f} s"

"""Ground-truth motion of the robot's base_link: a SCOUT MINI driving the patrol loop.

The motion is a path in the floor plane, p(u), with u the distance along it, and a time law
u(t). While driving, heading follows the path tangent (skid steer: no sideways motion), base_link stays at
z = 0 (flat floor), and a small roll/pitch sway tied to the distance driven lets the IMU see
3D rotation. Every velocity and acceleration is the analytic derivative of the same smooth
functions (chain rule through spline derivatives), never a finite difference, so an IMU
simulated from them integrates back to the same poses.

The loop's time law solves F(u) = S(t), where F' = 1 / (planned rate along the path) and S(t)
is the planned time elapsed: its rate is a quintic smoothstep from 0 to 1 after the start
pause, and back to 0 and up again at each look-around stop, exactly zero while the robot
stands. During a stand the base does not move and only the heading changes: in-place turns
(skid steer), each a quintic smoothstep, towards the inside of the loop and back, so yaw is
C2 and every derivative stays analytic. The roll/pitch sway follows the distance driven, so
it is frozen during a stand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from shared.se3 import Pose
from shared.sim.checks import require_non_negative, require_positive
from shared.sim.motion import (CirclePath, ConstantRate, LinePath, PlanarPath, PlannedTimeLaw, SplinePath, Sway, TimeLaw,
                               look_around_turns, loop_spline, plan_time_law, smoothstep)
from shared.errors import ConfigError

_E_Z = np.array([0.0, 0.0, 1.0])
_TIME_TOLERANCE_S = 1e-6


@dataclass
class TrajectoryConfig:
    """How the robot drives the patrol loop (indoor teleoperation of a SCOUT MINI)."""

    nominal_speed_mps: float = 0.5
    """Cruise speed on straight stretches, m/s (must not exceed max_speed_mps)."""
    max_speed_mps: float = 1.5
    """Hard speed limit, m/s (the SCOUT MINI's indoor top speed)."""
    max_yaw_rate_radps: float = 1.0
    """Hard limit on |heading rate|, rad/s; the robot slows down in turns to respect it."""
    max_acceleration_mps2: float = 0.5
    """Hard limit on the magnitude of the horizontal acceleration of base_link, m/s^2."""
    corner_radius_m: float = 0.5
    """Radius of the arcs that round the loop's corners, metres (shrunk where edges are short)."""
    path_smoothing_m: float = 0.15
    """Gaussian smoothing along the path, metres; makes curvature continuous at arc ends."""
    weave_amplitude_m: float = 0.03
    """Amplitude of a gentle sideways weave about the loop, metres (0 disables it)."""
    weave_wavelength_m: float = 3.0
    """Wavelength of the weave along the path, metres (rounded so a lap holds whole waves)."""
    sway_roll_deg: float = 0.3
    """Amplitude of the body's roll sway, degrees (0 disables it)."""
    sway_pitch_deg: float = 0.2
    """Amplitude of the body's pitch sway, degrees (0 disables it)."""
    sway_roll_wavelength_m: float = 1.3
    """Distance driven per roll sway period, metres (sway follows floor position, so it stops when the robot stops)."""
    sway_pitch_wavelength_m: float = 0.8
    """Distance driven per pitch sway period, metres."""
    start_pause_s: float = 1.0
    """Time the robot stands perfectly still at the start, seconds (IMU and LIO initialisation need it)."""
    planning_margin: float = 0.9
    """Fraction of each limit the speed planner aims for, leaving room for smoothing; lowered automatically if a limit is still exceeded."""
    look_around_every_m: float = 3.5
    """Distance along the loop between look-around stops, metres; 0 disables them. Rounded so a lap
    holds a whole number of stops (the last one back at the start), and widened where braking from
    and relaunching to cruise speed need more road. At each stop the robot brakes to rest, turns in
    place towards the inside of the loop, holds, turns back and drives on."""
    look_around_angle_deg: float = 90.0
    """How far the robot turns in place towards the inside of the loop (the side of its centroid), degrees."""
    look_around_outward_deg: float = 0.0
    """After the inward look, how far it turns past straight ahead towards the outside, degrees (0: no outward glance)."""
    look_around_hold_s: float = 1.0
    """Time the robot holds still at each turned heading, seconds."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("nominal_speed_mps", "max_speed_mps", "max_yaw_rate_radps", "max_acceleration_mps2",
                     "corner_radius_m", "weave_wavelength_m", "sway_roll_wavelength_m", "sway_pitch_wavelength_m"):
            require_positive(owner, name, getattr(self, name))
        for name in ("path_smoothing_m", "weave_amplitude_m", "sway_roll_deg", "sway_pitch_deg", "start_pause_s",
                     "look_around_every_m", "look_around_hold_s", "look_around_outward_deg"):
            require_non_negative(owner, name, getattr(self, name))
        if self.nominal_speed_mps > self.max_speed_mps:
            raise ConfigError(f"{owner}.nominal_speed_mps ({self.nominal_speed_mps}) exceeds max_speed_mps ({self.max_speed_mps})")
        require_positive(owner, "look_around_angle_deg", self.look_around_angle_deg)
        for name in ("look_around_angle_deg", "look_around_outward_deg"):
            if getattr(self, name) > 180:
                raise ConfigError(f"{owner}.{name} must be at most 180 degrees, got {getattr(self, name)!r}")
        if not 0.1 <= self.planning_margin <= 1.0:
            raise ConfigError(f"{owner}.planning_margin must be in [0.1, 1], got {self.planning_margin!r}")
        for name in ("sway_roll_deg", "sway_pitch_deg"):
            if getattr(self, name) > 5:
                raise ConfigError(f"{owner}.{name} must be at most 5 degrees (a ground robot on a flat floor), "
                                 f"got {getattr(self, name)!r}")


@dataclass
class LookAround:
    """Yaw offsets phi(t) added to the path heading by in-place turns, each a quintic smoothstep.

    Between and after turns phi holds the last turn's target (0 once a stop's turns are done).
    """

    starts: np.ndarray
    """Start time of each turn, seconds, increasing."""
    durations: np.ndarray
    """Length of each turn, seconds."""
    from_rad: np.ndarray
    """Yaw offset at the start of each turn, radians."""
    to_rad: np.ndarray
    """Yaw offset at the end of each turn, radians."""

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """phi, dphi/dt, d2phi/dt2 at times t."""
        if not len(self.starts):
            return np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)
        i = np.searchsorted(self.starts, t, side="right") - 1
        before = i < 0
        i = np.maximum(i, 0)
        length, origin = self.durations[i], self.from_rad[i]
        value, slope, curvature = smoothstep((t - self.starts[i]) / length)
        delta = np.where(before, 0.0, self.to_rad[i] - origin)
        return np.where(before, 0.0, origin + delta * value), delta * slope / length, delta * curvature / length**2


@dataclass(eq=False)
class BodyState:
    """Kinematic state of a rigid frame at N times; every vector is in the map frame."""

    position: np.ndarray
    """(N, 3) origin of the frame, metres."""
    rotation: Rotation
    """N orientations R_map_frame."""
    velocity: np.ndarray
    """(N, 3) linear velocity of the origin, m/s."""
    acceleration: np.ndarray
    """(N, 3) linear acceleration of the origin (gravity not included), m/s^2."""
    angular_velocity: np.ndarray
    """(N, 3) angular velocity, rad/s."""
    angular_acceleration: np.ndarray
    """(N, 3) angular acceleration, rad/s^2."""

    def __len__(self) -> int:
        return len(self.position)

    def pose(self, index: int) -> Pose:
        """T_map_frame at sample `index`."""
        return Pose(self.rotation[index], self.position[index])


class Trajectory:
    """Ground-truth motion of base_link over [0, duration_s]; times are seconds since the start."""

    def __init__(self, path: PlanarPath, time_law: TimeLaw, duration_s: float, sway: Sway | None = None,
                 look_around: LookAround | None = None, lap_duration_s: float | None = None):
        require_positive(type(self).__name__, "duration_s", duration_s)
        self._path = path
        self._time_law = time_law
        self._duration_s = float(duration_s)
        self._sway = sway
        self._look_around = look_around
        self._lap_duration_s = lap_duration_s

    @property
    def duration_s(self) -> float:
        return self._duration_s

    @property
    def lap_duration_s(self) -> float | None:
        """For a loop: seconds from t = 0 (start pause included) until the robot is back at its
        start point after one lap, with the look-around stop there done; None for other paths."""
        return self._lap_duration_s

    @property
    def look_around_holds(self) -> list[tuple[float, float]]:
        """(start, end) seconds of each look-around stand (base at rest, turning in place) that starts
        within [0, duration_s] (the last may end after it); empty when look-arounds are off."""
        law = self._time_law
        return [h for h in law.clock.holds if h[0] <= self._duration_s] if isinstance(law, PlannedTimeLaw) else []

    # constructors ---------------------------------------------------------------------
    @classmethod
    def straight(cls, duration_s: float, speed_mps: float, start_xy: Sequence[float] = (0.0, 0.0),
                 heading_rad: float = 0.0) -> Trajectory:
        """Constant velocity along a straight line from t = 0 (no pause); speed 0 stands still."""
        require_non_negative("Trajectory.straight", "speed_mps", speed_mps)
        return cls(LinePath(_xy(start_xy, "start_xy"), float(heading_rad)), ConstantRate(float(speed_mps)), duration_s)

    @classmethod
    def stationary(cls, duration_s: float, xy: Sequence[float] = (0.0, 0.0), yaw_rad: float = 0.0) -> Trajectory:
        """The robot standing still at `xy`, facing `yaw_rad`."""
        return cls.straight(duration_s, 0.0, xy, yaw_rad)

    @classmethod
    def circle(cls, duration_s: float, radius_m: float, speed_mps: float, center_xy: Sequence[float] = (0.0, 0.0),
               start_angle_rad: float = 0.0, counterclockwise: bool = True) -> Trajectory:
        """Constant speed on a circle: constant yaw rate speed/radius (positive counter-clockwise).

        At t = 0 the robot is at center + radius * (cos, sin)(start_angle_rad), heading along the circle.
        """
        require_positive("Trajectory.circle", "radius_m", radius_m)
        require_non_negative("Trajectory.circle", "speed_mps", speed_mps)
        path = CirclePath(_xy(center_xy, "center_xy"), float(radius_m), float(start_angle_rad), 1.0 if counterclockwise else -1.0)
        return cls(path, ConstantRate(float(speed_mps)), duration_s)

    @classmethod
    def from_loop(cls, loop_xy: Sequence[Sequence[float]], config: TrajectoryConfig | None = None,
                  duration_s: float = 60.0) -> Trajectory:
        """Drive the closed loop of (x, y) waypoints (repeating laps) for `duration_s` seconds.

        The robot starts halfway along the first edge (loop_xy[0] -> loop_xy[1]), facing
        loop_xy[1], stands still for `start_pause_s`, then drives with rounded corners (the
        path cuts each corner by about corner_radius_m * (1/cos(turn/2) - 1) and weaves by
        weave_amplitude_m about the edges). Every look_around_every_m it brakes to rest, turns
        in place by look_around_angle_deg towards the side of the loop's centroid (then, if
        look_around_outward_deg > 0, past straight ahead to the other side), holding
        look_around_hold_s at each turned heading, turns back and drives on; the last stop of
        each lap is back at the start point. Speed, yaw rate and acceleration stay within the
        config's limits, checked on a dense time grid over at least one lap.
        """
        config = config or TrajectoryConfig()
        require_positive("Trajectory.from_loop", "duration_s", duration_s)
        path = SplinePath(*loop_spline(loop_xy, config))
        sway = Sway(math.radians(config.sway_roll_deg), math.radians(config.sway_pitch_deg),
                     2 * math.pi / config.sway_roll_wavelength_m, 2 * math.pi / config.sway_pitch_wavelength_m)
        centroid = _centroid(np.asarray(loop_xy, dtype=float))
        margin = config.planning_margin
        for _ in range(8):
            time_law = plan_time_law(path, config, duration_s, margin)
            look_around = _look_around(path, time_law, config, margin * config.max_yaw_rate_radps, centroid)
            # Check at least a lap and a relaunch, so the plan (and lap_duration_s) does not depend on duration_s.
            checked_s = max(duration_s, time_law.lap_s + time_law.clock.ramp_s + 1.0)
            excess = cls(path, time_law, checked_s, sway, look_around)._limit_excess(config)
            if excess is None:
                return cls(path, time_law, duration_s, sway, look_around, time_law.lap_s)
            margin *= 0.85
        raise ConfigError(f"could not plan the loop within the limits of {config} ({excess}); "
                         "the loop probably has a corner too sharp for the yaw-rate or acceleration limit")

    # evaluation -----------------------------------------------------------------------
    def state(self, t_s: np.ndarray | float) -> BodyState:
        """base_link's state at times t_s (seconds, within [0, duration_s])."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.ndim != 1 or not np.isfinite(t).all():
            raise ValueError("trajectory times must be a finite 1-D array of seconds")
        if t.size and (t.min() < -_TIME_TOLERANCE_S or t.max() > self._duration_s + _TIME_TOLERANCE_S):
            raise ValueError(f"trajectory times must lie in [0, {self._duration_s}] s, got [{t.min()}, {t.max()}]")
        t = np.clip(t, 0.0, self._duration_s)
        u, u_dot, u_ddot = self._time_law.evaluate(t)
        p = self._path.evaluate(u)
        n = len(t)
        position = np.zeros((n, 3))
        velocity = np.zeros((n, 3))
        acceleration = np.zeros((n, 3))
        position[:, :2] = p.xy
        velocity[:, :2] = p.d1 * u_dot[:, None]
        acceleration[:, :2] = p.d2 * (u_dot**2)[:, None] + p.d1 * u_ddot[:, None]

        yaw, yaw_rate = p.yaw, p.dyaw * u_dot
        yaw_accel = p.ddyaw * u_dot**2 + p.dyaw * u_ddot
        if self._look_around is not None:
            phi, phi_rate, phi_accel = self._look_around.evaluate(t)
            yaw, yaw_rate, yaw_accel = yaw + phi, yaw_rate + phi_rate, yaw_accel + phi_accel
        if self._sway is None:
            roll = roll_rate = roll_accel = pitch = pitch_rate = pitch_accel = np.zeros(n)
        else:
            r0, r1, r2, q0, q1, q2 = self._sway.evaluate(u)
            roll, roll_rate, roll_accel = r0, r1 * u_dot, r2 * u_dot**2 + r1 * u_ddot
            pitch, pitch_rate, pitch_accel = q0, q1 * u_dot, q2 * u_dot**2 + q1 * u_ddot
        rotation = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=1))
        # R = Rz(yaw) Ry(pitch) Rx(roll): each Euler rate turns about its own (moving) axis.
        axis_pitch = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros(n)], axis=1)
        axis_roll = np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)], axis=1)
        yaw_vec = yaw_rate[:, None] * _E_Z
        omega = yaw_vec + pitch_rate[:, None] * axis_pitch + roll_rate[:, None] * axis_roll
        alpha = (yaw_accel[:, None] * _E_Z
                 + pitch_accel[:, None] * axis_pitch + pitch_rate[:, None] * np.cross(yaw_vec, axis_pitch)
                 + roll_accel[:, None] * axis_roll
                 + roll_rate[:, None] * np.cross(yaw_vec + pitch_rate[:, None] * axis_pitch, axis_roll))
        return BodyState(position, rotation, velocity, acceleration, omega, alpha)

    def pose(self, t_s: float) -> Pose:
        """T_map_base at one time (seconds)."""
        return self.state(np.array([float(t_s)])).pose(0)

    def frame_state(self, t_s: np.ndarray | float, T_base_frame: Pose) -> BodyState:
        """State of a frame rigidly attached to base_link (T_base_frame), with exact lever-arm terms."""
        body = self.state(t_s)
        lever = body.rotation.apply(T_base_frame.translation)  # r in the map frame
        w, a = body.angular_velocity, body.angular_acceleration
        return BodyState(
            position=body.position + lever,
            rotation=body.rotation * T_base_frame.rotation,
            velocity=body.velocity + np.cross(w, lever),
            acceleration=body.acceleration + np.cross(a, lever) + np.cross(w, np.cross(w, lever)),
            angular_velocity=w,
            angular_acceleration=a,
        )

    def _limit_excess(self, config: TrajectoryConfig) -> str | None:
        """None if speed, yaw rate and acceleration respect the limits on a 100 Hz grid, else which does not."""
        s = self.state(np.linspace(0.0, self._duration_s, int(self._duration_s * 100) + 2))
        speed = float(np.linalg.norm(s.velocity, axis=1).max())
        yaw_rate = float(np.abs(s.angular_velocity[:, 2]).max())
        accel = float(np.linalg.norm(s.acceleration, axis=1).max())
        if speed > config.max_speed_mps:
            return f"speed {speed:.3f} m/s"
        if yaw_rate > config.max_yaw_rate_radps:
            return f"yaw rate {yaw_rate:.3f} rad/s"
        if accel > config.max_acceleration_mps2:
            return f"acceleration {accel:.3f} m/s^2"
        return None


def lap_duration_s(loop_xy: Sequence[Sequence[float]], config: TrajectoryConfig | None = None) -> float:
    """Seconds Trajectory.from_loop(loop_xy, config, ...) takes to drive one lap of the loop:
    from t = 0 until the robot is back at its start point, look-around there done."""
    return Trajectory.from_loop(loop_xy, config, 1.0).lap_duration_s


def _centroid(loop_xy: np.ndarray) -> np.ndarray:
    """Area centroid of the loop's polygon (the mean of its points if it has no area)."""
    x, y = loop_xy[:, 0], loop_xy[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2
    if abs(area) < 1e-9:
        return loop_xy.mean(axis=0)
    return np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / (6 * area)


def _look_around(path: SplinePath, time_law: PlannedTimeLaw, config: TrajectoryConfig, yaw_rate_radps: float,
                 centroid: np.ndarray) -> LookAround:
    """The in-place turns at every stop of the time law, towards the side of the loop's centroid first."""
    turns, _ = look_around_turns(config, yaw_rate_radps)
    rows = []
    if time_law.stops_u:
        at = path.evaluate(np.asarray(time_law.stops_u))
        to_centroid = centroid - at.xy
        inward = np.where(at.d1[:, 0] * to_centroid[:, 1] - at.d1[:, 1] * to_centroid[:, 0] >= 0.0, 1.0, -1.0)
        for (rest_s, _), side in zip(time_law.clock.holds, inward):
            rows += [(rest_s + offset, duration, side * a, side * b) for offset, duration, a, b in turns]
    starts, durations, from_rad, to_rad = (np.array(column, dtype=float) for column in zip(*rows)) if rows else [np.zeros(0)] * 4
    return LookAround(starts, durations, from_rad, to_rad)


def _xy(value: Sequence[float], name: str) -> np.ndarray:
    xy = np.asarray(value, dtype=float)
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise ValueError(f"{name} must be two finite numbers (x, y), got {value!r}")
    return xy


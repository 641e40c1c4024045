"""Building blocks of a Trajectory: planar paths p(u), time laws u(t), body sway, and the
planner that turns a patrol loop into a smooth path and a speed profile within limits, with
look-around stops (brake to rest, turn in place, relaunch) placed along it.

u is the distance along the path (exactly for lines and circles, up to spline error for
loops). Everything returns analytic derivatives with respect to u or t.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, Sequence

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline
from scipy.ndimage import gaussian_filter1d, minimum_filter1d, uniform_filter1d
from scipy.optimize import brentq
from shared.errors import ConfigError

if TYPE_CHECKING:
    from shared.sim.trajectory import TrajectoryConfig

PATH_STEP_M = 0.01
"""Spacing of the dense samples the loop is rounded, woven and smoothed on."""
PATH_KNOT_STEP_M = 0.05
"""Spacing of the interpolation points of the final path spline."""
_SMOOTHSTEP_PEAK_SLOPE = 1.875
"""Peak slope of the quintic smoothstep over [0, 1]: a turn peaks at 15/8 of its mean rate."""


@dataclass
class PathSample:
    """A planar path and its heading at parameter values u, with derivatives with respect to u."""

    xy: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    yaw: np.ndarray
    dyaw: np.ndarray
    ddyaw: np.ndarray


class PlanarPath(Protocol):
    """A floor-plane path p(u) with heading along its tangent."""

    def evaluate(self, u: np.ndarray) -> PathSample: ...


class TimeLaw(Protocol):
    """Distance along the path u(t) and its first two time derivatives."""

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass
class LinePath:
    """A straight line from `origin` along `heading` (radians about +z)."""

    origin: np.ndarray
    heading: float

    def evaluate(self, u: np.ndarray) -> PathSample:
        direction = np.array([math.cos(self.heading), math.sin(self.heading)])
        zeros = np.zeros_like(u)
        return PathSample(self.origin + u[:, None] * direction, np.tile(direction, (len(u), 1)),
                          np.zeros((len(u), 2)), zeros + self.heading, zeros, zeros)


@dataclass
class CirclePath:
    """A circle; u = 0 at center + radius * (cos, sin)(start_angle)."""

    center: np.ndarray
    radius: float
    start_angle: float
    turn: float
    """+1 counter-clockwise (left turn), -1 clockwise."""

    def evaluate(self, u: np.ndarray) -> PathSample:
        angle = self.start_angle + self.turn * u / self.radius
        radial = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        tangent = self.turn * np.stack([-np.sin(angle), np.cos(angle)], axis=1)
        zeros = np.zeros_like(u)
        return PathSample(self.center + self.radius * radial, tangent, -radial / self.radius,
                          angle + self.turn * math.pi / 2, zeros + self.turn / self.radius, zeros)


class SplinePath:
    """A periodic quintic spline path parametrised by (almost exactly) arc length."""

    def __init__(self, spline: BSpline, length: float):
        self.spline = spline
        self.length = length

    def evaluate(self, u: np.ndarray) -> PathSample:
        d1, d2, d3 = (self.spline(u, nu=k) for k in (1, 2, 3))
        cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        cross_rate = d1[:, 0] * d3[:, 1] - d1[:, 1] * d3[:, 0]
        speed_sq = (d1**2).sum(axis=1)
        speed_sq_rate = 2.0 * (d1 * d2).sum(axis=1)
        dyaw = cross / speed_sq
        ddyaw = (cross_rate * speed_sq - cross * speed_sq_rate) / speed_sq**2
        return PathSample(self.spline(u), d1, d2, np.arctan2(d1[:, 1], d1[:, 0]), dyaw, ddyaw)


@dataclass
class ConstantRate:
    """u = speed * t."""

    speed: float

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.speed * t, np.full_like(t, self.speed), np.zeros_like(t)


def smoothstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic smoothstep of x clipped to [0, 1], and its first two derivatives with respect to x.

    It rises from 0 to 1 with zero slope and curvature at both ends, so pieces joined with it are C2.
    """
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x * x), 30.0 * (x * (1.0 - x)) ** 2, 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)


_STAND, _RISE, _CRUISE, _FALL = 0, 1, 2, 3


class StopAndGoClock:
    """Planned time S(t) elapsed along the speed profile, and its rate s = dS/dt in [0, 1].

    The robot stands (s = 0) for `pause_s`, speeds up (s a quintic smoothstep over `ramp_s`),
    then drives at the planned speed (s = 1) except around each stop: it slows down so that S
    comes to rest exactly at the stop's planned time, stands for `hold_s` and speeds up again.
    Each ramp advances S by ramp_s / 2. s is C2, so u(t) is C3.
    """

    def __init__(self, pause_s: float, ramp_s: float, stops_planned_s: Sequence[float], hold_s: float):
        self.ramp_s = ramp_s
        self.holds: list[tuple[float, float]] = []
        """(start, end) real time of each stop's stand, seconds."""
        pieces: list[tuple[int, float, float, float]] = []  # (kind, start time, length, S at start)
        t = planned = 0.0

        def add(kind: int, length: float, gain: float) -> None:
            nonlocal t, planned
            if length > 0:
                pieces.append((kind, t, length, planned))
            t, planned = t + length, planned + gain

        add(_STAND, pause_s, 0.0)
        add(_RISE, ramp_s, ramp_s / 2)
        for stop in stops_planned_s:
            cruise = stop - ramp_s / 2 - planned
            if cruise < -1e-9:
                raise ValueError(f"stops {ramp_s:.3f} s of planned time apart are needed to brake and relaunch, "
                                 f"a stop at {stop:.3f} s comes {cruise:.3f} s too early (internal planning error)")
            add(_CRUISE, max(cruise, 0.0), max(cruise, 0.0))
            add(_FALL, ramp_s, ramp_s / 2)
            planned = float(stop)  # rests exactly at the stop, whatever the rounding above
            self.holds.append((t, t + hold_s))
            add(_STAND, hold_s, 0.0)
            add(_RISE, ramp_s, ramp_s / 2)
        add(_CRUISE, math.inf, 0.0)
        self._kind = np.array([p[0] for p in pieces])
        self._start = np.array([p[1] for p in pieces])
        self._length = np.array([p[2] for p in pieces])
        self._origin = np.array([p[3] for p in pieces])

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """S(t), s(t) = dS/dt and ds/dt."""
        i = np.maximum(np.searchsorted(self._start, t, side="right") - 1, 0)
        kind, dt, origin = self._kind[i], t - self._start[i], self._origin[i]
        length = np.where(np.isfinite(self._length[i]), self._length[i], 1.0)
        x = np.clip(dt / length, 0.0, 1.0)
        value, slope, _ = smoothstep(x)
        integral = length * x**4 * (2.5 - 3.0 * x + x * x)
        planned = origin + np.select([kind == _RISE, kind == _CRUISE, kind == _FALL], [integral, dt, length * x - integral], 0.0)
        rate = np.select([kind == _RISE, kind == _CRUISE, kind == _FALL], [value, 1.0, 1.0 - value], 0.0)
        rate_slope = np.select([kind == _RISE, kind == _FALL], [slope / length, -slope / length], 0.0)
        return planned, rate, rate_slope

    def time_at(self, planned_s: float) -> float:
        """The first real time at which S reaches `planned_s` (seconds)."""
        i = int(np.searchsorted(self._origin, planned_s, side="left")) - 1  # the piece S enters it in
        if i < 0:
            return 0.0
        start, length = float(self._start[i]), float(self._length[i])
        if self._kind[i] == _CRUISE:
            return start + planned_s - float(self._origin[i])

        def excess(t: float) -> float:
            return float(self.evaluate(np.array([t]))[0][0]) - planned_s

        return start + length if excess(start + length) <= 0.0 else float(brentq(excess, start, start + length, xtol=1e-13))


class PlannedTimeLaw:
    """u(t) solving F(u) = S(t): F' = G = 1 / planned rate along the path, S from a StopAndGoClock."""

    def __init__(self, inverse_rate: BSpline, u_end: float, clock: StopAndGoClock, stops_u: Sequence[float] = (),
                 lap_s: float | None = None):
        self.inverse_rate = inverse_rate
        self.inverse_rate_slope = inverse_rate.derivative()
        self.elapsed = inverse_rate.antiderivative()
        self.clock = clock
        self.stops_u = list(stops_u)
        """Distance along the path of each stop, metres (clock.holds gives their times)."""
        self.lap_s = lap_s
        """Time at which the robot is back at u = one lap with its look-around there done, seconds."""
        self.u_table = np.linspace(0.0, u_end, max(int(u_end / PATH_KNOT_STEP_M), 2) + 1)
        self.f_table = self.elapsed(self.u_table) - self.elapsed(0.0)
        self.f_offset = float(self.elapsed(0.0))

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        target, ramp, ramp_rate = self.clock.evaluate(t)
        if target.max(initial=0.0) > self.f_table[-1]:
            raise ValueError("the planned path is shorter than the time asked for (internal planning error)")
        u = np.interp(target, self.f_table, self.u_table)
        for _ in range(4):  # Newton on a smooth, strictly increasing F: converges to rounding in 2-3 steps
            u = np.clip(u - (self.elapsed(u) - self.f_offset - target) / self.inverse_rate(u), 0.0, self.u_table[-1])
        u = np.where(target > 0.0, u, 0.0)  # exactly still during the pause
        g = self.inverse_rate(u)
        u_dot = ramp / g
        u_ddot = ramp_rate / g - self.inverse_rate_slope(u) * u_dot**2 / g
        return u, u_dot, u_ddot


def look_around_turns(config: TrajectoryConfig, yaw_rate_radps: float) -> tuple[list[tuple[float, float, float, float]], float]:
    """The in-place turns of one look-around stop and the stop's length in seconds.

    Each turn is (start after the robot came to rest, duration, from, to), angles in radians
    positive towards the inside of the loop; each turn peaks at `yaw_rate_radps`.
    """
    headings = [math.radians(config.look_around_angle_deg)]
    if config.look_around_outward_deg > 0:
        headings.append(-math.radians(config.look_around_outward_deg))
    turns, t, current = [], 0.0, 0.0
    for target in headings + [0.0]:
        duration = _SMOOTHSTEP_PEAK_SLOPE * abs(target - current) / yaw_rate_radps
        turns.append((t, duration, current, target))
        t += duration + (config.look_around_hold_s if target != 0.0 else 0.0)
        current = target
    return turns, t


def look_around_spacing(length: float, config: TrajectoryConfig, cruise_mps: float, ramp_s: float) -> float:
    """Distance between look-around stops: look_around_every_m rounded to a whole number of stops
    per lap, widened where braking and relaunching need more road; 0 when look-arounds are off."""
    if config.look_around_every_m == 0:
        return 0.0
    # Braking from and relaunching to cruise take cruise * ramp_s of road; 2 % covers spline ripple.
    need = 1.02 * cruise_mps * ramp_s
    stops = max(1, round(length / config.look_around_every_m))
    if length / stops < need:
        stops = math.floor(length / need)
    if stops == 0:
        raise ConfigError(f"TrajectoryConfig.look_around_every_m: the loop ({length:.2f} m) is too short to brake for a "
                         f"look-around and relaunch at {cruise_mps:.2f} m/s (that needs {need:.2f} m); lower "
                         "nominal_speed_mps or set look_around_every_m to 0")
    return length / stops


@dataclass
class Sway:
    """Roll and pitch as sine waves of the distance driven."""

    roll: float
    pitch: float
    roll_wavenumber: float
    pitch_wavenumber: float

    def evaluate(self, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """(roll, d roll/du, d2 roll/du2, pitch, d pitch/du, d2 pitch/du2)."""
        out = []
        for amplitude, k in ((self.roll, self.roll_wavenumber), (self.pitch, self.pitch_wavenumber)):
            out += [amplitude * np.sin(k * u), amplitude * k * np.cos(k * u), -amplitude * k * k * np.sin(k * u)]
        return tuple(out)


def loop_spline(loop_xy: Sequence[Sequence[float]], config: TrajectoryConfig) -> tuple[BSpline, float]:
    """Round, weave and smooth the loop, then fit a periodic quintic spline by arc length."""
    points = np.asarray(loop_xy, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 3 or not np.isfinite(points).all():
        raise ValueError(f"a patrol loop needs at least 3 finite (x, y) waypoints, got {np.shape(points)}")
    if np.allclose(points[0], points[-1]):
        points = points[:-1]  # tolerate a loop that repeats its first point
    edges = np.roll(points, -1, axis=0) - points
    edge_lengths = np.linalg.norm(edges, axis=1)
    if (edge_lengths < 1e-3).any():
        i = int(np.argmin(edge_lengths))
        raise ValueError(f"patrol loop waypoints {i} and {(i + 1) % len(points)} coincide ({points[i]})")
    dense = _rounded_polyline(points, edges / edge_lengths[:, None], edge_lengths, config.corner_radius_m)
    if config.weave_amplitude_m > 0:
        length = _closed_length(dense)
        s = np.arange(len(dense)) * (length / len(dense))
        tangent = np.roll(dense, -1, axis=0) - np.roll(dense, 1, axis=0)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        waves = max(1, round(length / config.weave_wavelength_m))
        offset = config.weave_amplitude_m * np.sin(2 * np.pi * waves * s / length)
        dense = dense + offset[:, None] * np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    if config.path_smoothing_m > 0:
        dense = gaussian_filter1d(dense, config.path_smoothing_m / PATH_STEP_M, axis=0, mode="wrap")
    knots = dense[:: int(round(PATH_KNOT_STEP_M / PATH_STEP_M))]
    closed = np.vstack([knots, knots[:1]])
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    return make_interp_spline(u, closed, k=5, bc_type="periodic"), float(u[-1])


def _rounded_polyline(points: np.ndarray, directions: np.ndarray, lengths: np.ndarray, radius: float) -> np.ndarray:
    """Dense, evenly spaced samples of the loop with circular-arc corners, from mid first edge."""
    n = len(points)
    pieces = [(points[0] + points[1]) / 2]
    for step in range(1, n + 1):
        i = step % n
        d_in, d_out = directions[i - 1], directions[i]
        turn = math.atan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], float(d_in @ d_out))
        if abs(turn) < 1e-6:
            pieces.append(points[i])
            continue
        if abs(turn) > math.pi - 1e-3:
            raise ValueError(f"the patrol loop turns back on itself at waypoint {i} ({points[i]}); a robot cannot "
                             "follow a 180-degree reversal with heading along the path")
        tangent_length = min(radius * math.tan(abs(turn) / 2), 0.45 * min(lengths[i - 1], lengths[i]))
        r = tangent_length / math.tan(abs(turn) / 2)
        start = points[i] - d_in * tangent_length
        center = start + math.copysign(r, turn) * np.array([-d_in[1], d_in[0]])
        a0 = math.atan2(*(start - center)[::-1])
        angles = a0 + np.linspace(0.0, turn, max(int(abs(turn) * r / PATH_STEP_M), 2) + 1)
        pieces.extend(center + r * np.stack([np.cos(angles), np.sin(angles)], axis=1))
    pieces.append((points[0] + points[1]) / 2)
    polyline = np.vstack(pieces)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    even = np.linspace(0.0, s[-1], max(int(round(s[-1] / PATH_STEP_M)), 8), endpoint=False)
    return np.stack([np.interp(even, s, polyline[:, 0]), np.interp(even, s, polyline[:, 1])], axis=1)


def _closed_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1).sum())


def plan_time_law(path: SplinePath, config: TrajectoryConfig, duration_s: float, margin: float) -> PlannedTimeLaw:
    """A smooth speed profile along the unrolled laps, below every limit times `margin`, with the
    config's look-around stops (the robot brakes to rest, turns in place and relaunches)."""
    n = max(int(round(path.length / PATH_STEP_M)), 16)
    step = path.length / n
    u = np.arange(n) * step
    p = path.evaluate(u)
    metric = np.linalg.norm(p.d1, axis=1)  # |dp/du|, 1 up to spline error
    curvature = np.abs(p.dyaw) / metric
    # Split the acceleration budget between along-track and centripetal parts (0.6^2 + 0.6^2 < 1).
    a_share = 0.6 * config.max_acceleration_mps2 * margin
    v_cruise = min(config.nominal_speed_mps, margin * config.max_speed_mps)
    with np.errstate(divide="ignore"):
        v_limit = np.minimum.reduce([np.full_like(u, v_cruise), margin * config.max_yaw_rate_radps / curvature,
                                     np.sqrt(a_share / curvature)])
    v_sq = _limit_slope_periodic(v_limit**2, 2.0 * a_share * step)
    # Erode then average twice within the erosion window: the result never exceeds the limit at
    # any point and is C2, and both steps keep the along-track acceleration bound.
    half = int(round(0.3 / step))
    v_sq = minimum_filter1d(v_sq, 2 * half + 1, mode="wrap")
    for _ in range(2):
        v_sq = uniform_filter1d(v_sq, half + 1, mode="wrap")
    rate = np.sqrt(v_sq) / metric  # du/dt at full ramp
    ramp_s = 2.0 * v_cruise / a_share  # peak ramp acceleration 15/16 of a_share
    spacing = look_around_spacing(path.length, config, v_cruise, ramp_s)
    # At least three laps: the limit check and the lap duration look one lap and a relaunch ahead.
    laps = max(math.ceil((v_cruise * (duration_s + 1.0) * 1.05) / path.length) + 1, 3)
    knots = np.arange(0.0, laps * path.length, PATH_KNOT_STEP_M)
    inverse_rate = np.interp(knots % path.length, np.append(u, path.length), np.append(1.0 / rate, 1.0 / rate[0]))
    spline = make_interp_spline(knots, inverse_rate, k=3)
    elapsed = spline.antiderivative()
    stops_u = list(np.arange(1, int((knots[-1] - spacing) / spacing) + 1) * spacing) if spacing else []
    _, hold_s = look_around_turns(config, margin * config.max_yaw_rate_radps)
    clock = StopAndGoClock(config.start_pause_s, ramp_s, [float(elapsed(s) - elapsed(0.0)) for s in stops_u], hold_s)
    if spacing:
        lap_s = clock.holds[round(path.length / spacing) - 1][1]  # back at the start, look-around done
    else:
        lap_s = clock.time_at(float(elapsed(path.length) - elapsed(0.0)))
    return PlannedTimeLaw(spline, float(knots[-1]), clock, stops_u, lap_s)


def _limit_slope_periodic(values: np.ndarray, max_step: float) -> np.ndarray:
    """Largest sequence <= values whose neighbours differ by at most max_step (wrapping around)."""
    out = values.copy()
    n = len(out)
    for _ in range(2):  # two sweeps each way settle constraints that wrap around the lap
        for i in range(n):
            out[i] = min(out[i], out[i - 1] + max_step)
        for i in range(n - 1, -1, -1):
            out[i] = min(out[i], out[(i + 1) % n] + max_step)
    return out

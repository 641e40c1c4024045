"""Skid-steer kinematics of the SCOUT MINI, in the plane.

The base is modelled as a differential drive with an effective track width B: wheel speeds
v_l = v - w B / 2 and v_r = v + w B / 2; over a step the body moves ds = (dl + dr) / 2 along
an arc turning by dtheta = (dr - dl) / B. The driver integrates the base's wheel odometry
(0x311) with it, the simulated base its wheels' ground travel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

INT32_RANGE = 2**32


@dataclass
class PlanarPose:
    """A pose in the plane: x, y in metres, yaw in radians (counter-clockwise, unwrapped)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


def wheel_speeds(linear_mps: float, angular_rps: float, track_m: float) -> tuple[float, float]:
    """(left, right) wheel speeds for a body velocity."""
    half = angular_rps * track_m / 2
    return linear_mps - half, linear_mps + half


def body_velocity(left_mps: float, right_mps: float, track_m: float) -> tuple[float, float]:
    """(linear, angular) body velocity of wheel speeds."""
    return (left_mps + right_mps) / 2, (right_mps - left_mps) / track_m


def advance(pose: PlanarPose, d_left_m: float, d_right_m: float, track_m: float) -> PlanarPose:
    """`pose` after the wheels travelled d_left and d_right: the exact arc (a straight line when they agree)."""
    ds = (d_left_m + d_right_m) / 2
    dtheta = (d_right_m - d_left_m) / track_m
    if abs(dtheta) < 1e-9:
        dx, dy = ds * math.cos(pose.yaw), ds * math.sin(pose.yaw)
    else:
        radius = ds / dtheta
        dx = radius * (math.sin(pose.yaw + dtheta) - math.sin(pose.yaw))
        dy = -radius * (math.cos(pose.yaw + dtheta) - math.cos(pose.yaw))
    return PlanarPose(pose.x + dx, pose.y + dy, pose.yaw + dtheta)


def int32_step(previous: int, current: int) -> int:
    """current - previous for counters that wrap at the int32 range."""
    step = (current - previous) % INT32_RANGE
    return step - INT32_RANGE if step >= INT32_RANGE // 2 else step


class WheelOdometryIntegrator:
    """Turns the base's cumulative wheel counters (mm) into a pose in `odom`, starting at the origin.

    A step longer than `max_step_m` is not travel between two frames 20 ms apart, nor what a base
    that stops 500 ms after its last command covers while the link is down: the counters were
    reset (the base restarted), so the integrator takes the new values as its reference without
    moving, and counts it in `resets`. A shorter gap (a link loss) is integrated as one arc.
    """

    def __init__(self, track_m: float, max_step_m: float = 0.5) -> None:
        if not track_m > 0:
            raise ValueError(f"track width must be positive, got {track_m!r}")
        self.track_m = track_m
        self.max_step_m = max_step_m
        self.pose = PlanarPose()
        self.distance_m = 0.0
        """Path length travelled (|ds| summed)."""
        self.resets = 0
        self._last: tuple[int, int] | None = None

    def update(self, left_mm: int, right_mm: int) -> bool:
        """Take one 0x311; True when the pose moved."""
        if self._last is None:
            self._last = (left_mm, right_mm)
            return False
        d_left = int32_step(self._last[0], left_mm) / 1000
        d_right = int32_step(self._last[1], right_mm) / 1000
        self._last = (left_mm, right_mm)
        if max(abs(d_left), abs(d_right)) > self.max_step_m:
            self.resets += 1
            return False
        if d_left == 0 and d_right == 0:
            return False
        self.pose = advance(self.pose, d_left, d_right, self.track_m)
        self.distance_m += abs(d_left + d_right) / 2
        return True

"""The synthetic robot's footprint against the synthetic world: where the SCOUT MINI may stand.

The footprint is the base's rectangle in the floor plane (SCOUT MINI: about 0.61 m long, 0.58 m
wide, centred on base_link). It collides with a wall when a corner leaves the room's inner box,
and with an object when its rectangle overlaps the object's oriented box seen from above
(separating axis test), counting only objects that reach down to the base's height: what stands
on a desk, or hangs, is above it. The simulated base (shared/sim/scout_base.py) asks before every
integration step and refuses a step that would collide: the robot stops at walls and furniture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from shared.sim.world import World

SCOUT_MINI_LENGTH_M = 0.612
"""The SCOUT MINI's length, front to back (AgileX's specification: 612 mm)."""
SCOUT_MINI_WIDTH_M = 0.580
"""Its width, wheel to wheel (580 mm)."""
BASE_HEIGHT_M = 0.5
"""Top of the robot with its sensor mast's lower part: objects whose bottom is higher do not stop it."""


@dataclass(frozen=True)
class Obstacle:
    """An object's box seen from above: centre (x, y), half sizes along its own axes, yaw."""

    name: str
    center: tuple[float, float]
    half: tuple[float, float]
    yaw: float


def _axes(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s], [-s, c]])  # rows: the box's own x and y axes in the plane


def _corners(center, half, yaw) -> np.ndarray:
    axes = _axes(yaw)
    signs = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=float)
    return np.asarray(center, dtype=float) + (signs * np.asarray(half)) @ axes


def _overlap(a: np.ndarray, b: np.ndarray, axes: np.ndarray) -> bool:
    """Two convex polygons (corner arrays) overlap unless one of `axes` separates their projections."""
    for axis in axes:
        pa, pb = a @ axis, b @ axis
        if pa.max() <= pb.min() or pb.max() <= pa.min():
            return False
    return True


class FootprintChecker:
    """`blocked_by(x, y, yaw)`: what the footprint at that map pose would hit, or None when it is free."""

    def __init__(self, world: World, length_m: float = SCOUT_MINI_LENGTH_M, width_m: float = SCOUT_MINI_WIDTH_M,
                 height_m: float = BASE_HEIGHT_M) -> None:
        self.half = (length_m / 2.0, width_m / 2.0)
        self.room_half = (world.room.size[0] / 2.0, world.room.size[1] / 2.0)
        self.obstacles = [
            Obstacle(f"{o.category} {o.id}", (o.center[0], o.center[1]), (o.extent[0] / 2.0, o.extent[1] / 2.0), o.yaw)
            for o in world.objects_of_interest() if o.center[2] - o.extent[2] / 2.0 < height_m
        ]

    def blocked_by(self, x: float, y: float, yaw: float) -> Optional[str]:
        robot = _corners((x, y), self.half, yaw)
        if np.any(np.abs(robot[:, 0]) > self.room_half[0]) or np.any(np.abs(robot[:, 1]) > self.room_half[1]):
            return "the wall"
        reach = math.hypot(*self.half)
        for obstacle in self.obstacles:
            if math.dist((x, y), obstacle.center) > reach + math.hypot(*obstacle.half):
                continue  # too far apart to touch
            other = _corners(obstacle.center, obstacle.half, obstacle.yaw)
            if _overlap(robot, other, np.vstack([_axes(yaw), _axes(obstacle.yaw)])):
                return obstacle.name
        return None

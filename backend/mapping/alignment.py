"""Translation-only ICP: the offset that lays a drifted point set back onto a reference.

Used where odometry drift displaced points that must be compared with something fixed: a drift
copy against the object's first copy (backend/mapping/drift_copies.py) and, in the simulation,
an object's points against the world's surfaces (backend/simulated/world_labels.py). Drift over
one object's extent is close to a pure translation, and leaving rotation out keeps symmetric
objects from spinning into a wrong fit.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

ClosestPoints = Callable[[np.ndarray], np.ndarray]
"""N x 3 query points -> the N x 3 nearest points of the reference."""


def translation_icp(moving: np.ndarray, closest_points: ClosestPoints, max_offset_m: float,
                    max_points: int = 3000, iterations: int = 40, tolerance_m: float = 2e-4) -> np.ndarray:
    """Translation (3,) laying `moving` onto the reference `closest_points` answers for:
    point-to-point ICP from zero, on at most `max_points` of the points (a regular subset). Each
    step is the mean residual of the points whose closest reference point is within
    `max_offset_m` (a trimmed mean around the median would drop exactly the faces that carry
    the offset: along a box's length only its end faces do); the offset is clipped to
    `max_offset_m`; it stops after `iterations` steps or a step under `tolerance_m`. On point
    sets sampled on a grid it settles within about one grid step of the true offset."""
    moving = np.asarray(moving, dtype=np.float64)
    offset = np.zeros(3)
    if len(moving) == 0:
        return offset
    sample = moving[:: max(1, len(moving) // max_points)]
    for _ in range(iterations):
        shifted = sample + offset
        residual = closest_points(shifted) - shifted
        near = np.linalg.norm(residual, axis=1) <= max_offset_m
        if not near.any():
            break
        step = residual[near].mean(axis=0)
        offset = offset + step
        length = float(np.linalg.norm(offset))
        if length > max_offset_m:
            offset *= max_offset_m / length
        if np.linalg.norm(step) < tolerance_m:
            break
    return offset

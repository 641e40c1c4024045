"""The seeded plane search (backend/geometry.py) on hand-built points with analytic answers."""

from __future__ import annotations

import numpy as np
import pytest

from backend.geometry import largest_level_plane, ransac_plane


def _floor_and_wall(rng: np.random.Generator) -> np.ndarray:
    floor = np.c_[rng.uniform(-1, 1, (3000, 2)), rng.normal(0.0, 0.002, 3000)]
    wall = np.c_[rng.uniform(-1, 1, 1500), np.full(1500, 1.0) + rng.normal(0, 0.002, 1500), rng.uniform(0, 2, 1500)]
    return np.vstack([floor, wall])


def test_the_same_points_and_seed_give_the_same_plane_every_time():
    points = _floor_and_wall(np.random.default_rng(1))
    planes = [largest_level_plane(points, np.array([0, 0, 1.0]), 0.01, 10, 3, 200, seed=3) for _ in range(10)]
    first = planes[0]
    assert first is not None
    for plane in planes[1:]:
        assert np.array_equal(plane.normal, first.normal) and plane.offset == first.offset
        assert np.array_equal(plane.inliers, first.inliers)


def test_the_floor_is_found_level_and_the_wall_is_skipped_for_it():
    points = _floor_and_wall(np.random.default_rng(2))
    plane = largest_level_plane(points, np.array([0, 0, 1.0]), 0.01, 10, 3, 200)
    assert plane is not None
    assert plane.normal @ np.array([0, 0, 1.0]) > np.cos(np.radians(0.5))
    assert abs(plane.offset) < 0.002
    assert len(plane.inliers) > 2900
    # Asked for a plane facing -y, the wall (n = -y, at y = 1) comes second and is returned.
    wall = largest_level_plane(points, np.array([0, -1.0, 0]), 0.01, 10, 3, 200)
    assert wall is not None and wall.normal @ np.array([0, -1.0, 0]) > 0.999
    assert wall.height(np.array([[0.0, 0.0, 1.0]]))[0] == pytest.approx(1.0, abs=0.003)


@pytest.mark.parametrize("points", [
    np.zeros((10, 3)),                                   # one spot
    np.c_[np.arange(10.0), np.zeros(10), np.zeros(10)],  # one line
    np.zeros((2, 3)),                                    # too few
    np.zeros((0, 3)),
])
def test_degenerate_points_give_no_plane_instead_of_raising(points):
    assert ransac_plane(points, 0.01, 50, np.random.default_rng(0)) is None
    assert largest_level_plane(points, np.array([0, 0, 1.0]), 0.01, 20, 3, 50) is None


def test_a_different_seed_may_draw_differently_but_finds_the_same_dominant_plane():
    points = _floor_and_wall(np.random.default_rng(4))
    a = largest_level_plane(points, np.array([0, 0, 1.0]), 0.01, 10, 3, 200, seed=0)
    b = largest_level_plane(points, np.array([0, 0, 1.0]), 0.01, 10, 3, 200, seed=1)
    assert a is not None and b is not None
    assert a.normal @ b.normal > np.cos(np.radians(0.5))

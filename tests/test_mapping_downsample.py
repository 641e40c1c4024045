"""Dynamic voxel size and voxel downsampling, checked against the paper's table and hand-built clouds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from backend.mapping.downsample import (
    SampleConfig,
    bbox_diagonal,
    downsample,
    dynamic_voxel_size,
    voxel_downsample,
)


def box_corners(lx: float, ly: float, lz: float, origin=(1.0, -2.0, 0.5)) -> np.ndarray:
    return np.array(origin) + np.array(list(itertools.product([0, lx], [0, ly], [0, lz])), dtype=float)


def box_surface(lx: float, ly: float, lz: float, step: float, rng: np.random.Generator) -> np.ndarray:
    """Random points on the six faces of a box, plus its corners so the box is exact."""
    n = 4000
    pts = rng.uniform(0, 1, (n, 3)) * [lx, ly, lz]
    axis = rng.integers(0, 3, n)
    side = rng.integers(0, 2, n)
    pts[np.arange(n), axis] = side * np.array([lx, ly, lz])[axis]
    return np.vstack([pts, box_corners(lx, ly, lz, origin=(0, 0, 0))])


# The paper's supplementary "Dynamic Downsample" table, delta_sample = 0.01 m:
# (size L x W x H in metres, diagonal as printed, voxel as printed)
PAPER_ROWS = {
    "coffee cup": ((0.08, 0.08, 0.12), 0.165, 0.004),
    "chair": ((0.60, 0.55, 0.85), 1.177, 0.011),
    "wall": ((10.0, 0.20, 3.0), 10.44, 0.032),
}


@pytest.mark.parametrize("name", sorted(PAPER_ROWS))
def test_voxel_size_matches_paper_table(name: str) -> None:
    size, diagonal, voxel = PAPER_ROWS[name]
    corners = box_corners(*size)
    assert bbox_diagonal(corners) == pytest.approx(np.sqrt(np.sum(np.square(size))), rel=1e-12)
    assert bbox_diagonal(corners) == pytest.approx(diagonal, rel=1e-3)  # printed to 3-4 digits
    v = dynamic_voxel_size(corners, delta_sample=0.01)
    assert v == pytest.approx(0.01 * np.sqrt(np.linalg.norm(size)), rel=1e-12)
    assert round(v, 3) == voxel


def test_coffee_cup_surface_cloud_gets_about_4mm() -> None:
    cloud = box_surface(0.08, 0.08, 0.12, 0.002, np.random.default_rng(3))
    v = SampleConfig().voxel_size(cloud)
    assert v == pytest.approx(0.01 * 0.165**0.5, abs=1e-5)
    assert v == pytest.approx(0.004, abs=1e-4)


def test_voxel_scales_with_delta_sample_and_fixed_overrides() -> None:
    corners = box_corners(1.0, 0.0, 0.0)  # diagonal exactly 1 m
    assert dynamic_voxel_size(corners, 0.02) == pytest.approx(0.02)
    assert SampleConfig(delta_sample=0.03).voxel_size(corners) == pytest.approx(0.03)
    assert SampleConfig(fixed_voxel_m=0.025).voxel_size(corners * 100) == 0.025


def test_voxel_downsample_averages_each_cell() -> None:
    rng = np.random.default_rng(0)
    centres = 0.05 + 0.1 * np.array(list(itertools.product(range(2), range(2), range(2))), dtype=float)
    clusters = [c + rng.uniform(-0.001, 0.001, (7, 3)) for c in centres]
    colours = [np.full((7, 3), i / 8, dtype=np.float32) for i in range(8)]
    pts, cols = voxel_downsample(np.vstack(clusters), np.vstack(colours), 0.1)
    assert len(pts) == 8 and cols.dtype == np.float32 and pts.dtype == np.float64
    # Match each output point to its cluster by the coarse cell it lies in.
    cell = np.round((pts - 0.05) / 0.1).astype(int) @ np.array([4, 2, 1])
    expected = np.array([c.mean(axis=0) for c in clusters])
    np.testing.assert_allclose(pts, expected[cell], atol=1e-12)
    np.testing.assert_allclose(cols[:, 0], cell / 8, atol=1e-6)


def test_downsample_reports_the_voxel_and_keeps_sparse_clouds() -> None:
    sparse = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    pts, cols, voxel = downsample(sparse, None, SampleConfig())
    assert voxel == pytest.approx(0.01 * np.sqrt(np.sqrt(2)))
    np.testing.assert_allclose(np.sort(pts, axis=0), np.sort(sparse, axis=0))
    assert cols.shape == (3, 3) and not cols.any()


def test_degenerate_clouds_come_back_unchanged() -> None:
    one = np.array([[1.0, 2.0, 3.0]])
    pts, _, voxel = downsample(one, None, SampleConfig())
    assert voxel == 0.0
    np.testing.assert_array_equal(pts, one)
    same = np.repeat(one, 5, axis=0)
    pts, _ = voxel_downsample(same, None, 0.0)
    assert len(pts) == 5


def test_bad_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="N x 3"):
        voxel_downsample(np.zeros((4, 2)), None, 0.01)
    with pytest.raises(ValueError, match="colors"):
        voxel_downsample(np.zeros((4, 3)), np.zeros((3, 3)), 0.01)
    with pytest.raises(ValueError, match="voxel"):
        voxel_downsample(np.zeros((4, 3)), None, -1.0)
    with pytest.raises(ValueError, match="delta_sample"):
        SampleConfig(delta_sample=0.0)
    with pytest.raises(ValueError, match="fixed_voxel_m"):
        SampleConfig(fixed_voxel_m=-0.1)


def test_cap_points_keeps_a_seeded_ordered_subset() -> None:
    from backend.mapping.downsample import cap_points

    pts = np.arange(30, dtype=float).reshape(10, 3)
    cols = np.arange(30, dtype=np.float32).reshape(10, 3)
    capped, capped_cols = cap_points(pts, cols, 4, (1, 2))
    assert capped.shape == (4, 3)
    rows = capped[:, 0] / 3
    assert np.all(np.diff(rows) > 0) and np.all(np.isin(capped, pts))  # original order, original rows
    np.testing.assert_array_equal(capped_cols, cols[rows.astype(int)])
    np.testing.assert_array_equal(cap_points(pts, cols, 4, (1, 2))[0], capped)
    assert cap_points(pts, cols, 0, (1,))[0] is pts and cap_points(pts, cols, 10, (1,))[0] is pts
    with pytest.raises(ValueError, match="max_points"):
        cap_points(pts, cols, -1, (1,))


def test_draw_seeds_keep_the_historical_draws_at_seed_zero_and_change_with_the_config_seed():
    from backend.mapping.downsample import cap_points, draw_seed

    assert draw_seed(0, 4, 7) == (4, 7) and draw_seed(3, 4, 7) == (3, 4, 7)
    points = np.arange(300, dtype=float).reshape(100, 3)
    colors = np.zeros((100, 3), np.float32)
    a, _ = cap_points(points, colors, 10, draw_seed(0, 4, 7))
    b, _ = cap_points(points, colors, 10, draw_seed(0, 4, 7))
    c, _ = cap_points(points, colors, 10, draw_seed(1, 4, 7))
    assert np.array_equal(a, b) and not np.array_equal(a, c)

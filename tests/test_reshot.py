"""Re-shot view scoring and rendering against analytic geometry (paper section 3.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.mapping.objects import Crop, MapObject
from backend.semantics.reshot import (
    ReshotConfig,
    candidate_directions,
    prior_directions_of,
    reshoot,
    reshoot_map_object,
    score_views,
)
from backend.semantics.reshot_views import frame_object, look_rotations, visibility_mask

DOWN = np.array([0.0, 0.0, -1.0])


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def sphere_surface(n: int, radius: float = 1.0) -> np.ndarray:
    """A Fibonacci lattice on a sphere: evenly spread points, no randomness."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    ring = np.sqrt(1.0 - z**2)
    azimuth = k * math.pi * (3.0 - math.sqrt(5.0))
    return radius * np.stack([ring * np.cos(azimuth), ring * np.sin(azimuth), z], axis=1)


def square_grid(side_points: int, size: float = 1.0) -> np.ndarray:
    """A flat square in the z = 0 plane."""
    g = np.linspace(-size / 2, size / 2, side_points)
    xx, yy = np.meshgrid(g, g)
    return np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)


FACE_COLORS = {  # outward normal -> colour
    (1, 0, 0): (1.0, 0.0, 0.0),
    (-1, 0, 0): (0.0, 1.0, 1.0),
    (0, 1, 0): (0.0, 1.0, 0.0),
    (0, -1, 0): (1.0, 0.0, 1.0),
    (0, 0, 1): (0.0, 0.0, 1.0),
    (0, 0, -1): (1.0, 1.0, 0.0),
}


def box_surface(half_extent=(0.5, 0.5, 0.5), per_side: int = 40):
    """Points on the six faces of an axis-aligned box at the origin, each face its own colour and label 1..6."""
    h = np.asarray(half_extent, dtype=float)
    g = np.linspace(-1.0, 1.0, per_side)
    uu, vv = (a.ravel() for a in np.meshgrid(g, g))
    points, colors, labels = [], [], []
    for label, (normal, color) in enumerate(FACE_COLORS.items(), start=1):
        axis = int(np.flatnonzero(normal)[0])
        others = [i for i in range(3) if i != axis]
        face = np.zeros((uu.size, 3))
        face[:, axis] = normal[axis] * h[axis]
        face[:, others[0]] = uu * h[others[0]]
        face[:, others[1]] = vv * h[others[1]]
        points.append(face)
        colors.append(np.tile(color, (uu.size, 1)))
        labels.append(np.full(uu.size, label, dtype=np.uint16))
    return np.concatenate(points), np.concatenate(colors).astype(np.float32), np.concatenate(labels)


# candidate cameras ---------------------------------------------------------------------------
def test_candidates_cover_the_upper_hemisphere_uniformly():
    directions = candidate_directions(64)
    assert directions.shape == (64, 3)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
    assert np.all(directions[:, 2] < 0)  # cameras above the object look down or level
    # A uniform distribution on the hemisphere has mean offset (0, 0, 1/2).
    offsets = -directions
    np.testing.assert_allclose(offsets[:, 2].mean(), 0.5)
    assert np.hypot(*offsets[:, :2].mean(axis=0)) < 0.05
    # Equal-area halves: as many cameras above 30 degrees elevation (z > 1/2) as below.
    assert (offsets[:, 2] > 0.5).sum() == 32


def test_camera_looks_at_the_object_with_map_up_as_image_up():
    points, _, _ = box_surface()
    config = ReshotConfig()
    scores = score_views(points, None, config)
    camera = config.intrinsics()
    for index in (0, 17, 63):
        pose = scores.camera_pose(index)
        forward = pose.rotation.as_matrix()[:, 2]
        np.testing.assert_allclose(forward, scores.directions[index], atol=1e-9)
        np.testing.assert_allclose(
            np.linalg.norm(pose.translation - scores.framing.center), scores.framing.distance_m, rtol=1e-9
        )
        optical = pose.inverse().apply(points)
        assert np.all(optical[:, 2] > 0)
        uv = camera.project(optical)
        assert np.all((uv >= 0) & (uv <= [camera.width - 1, camera.height - 1]))
        above = camera.project(pose.inverse().apply(scores.framing.center + [0.0, 0.0, 0.3]))
        middle = camera.project(pose.inverse().apply(scores.framing.center))
        assert above[1] < middle[1]  # up in the map is up in the image


def test_framing_fills_the_configured_share_of_the_image():
    config = ReshotConfig(object_fill=0.5)
    points = sphere_surface(4000, radius=0.3) + [2.0, -1.0, 0.4]
    framing = frame_object(points, config)
    np.testing.assert_allclose(framing.center, [2.0, -1.0, 0.4], atol=1e-3)
    np.testing.assert_allclose(framing.radius_m, 0.3, rtol=1e-3)
    # The tangent cone of the sphere projects to a disc of radius f tan(asin(r / d)).
    camera = config.intrinsics()
    disc_radius_px = camera.fx * math.tan(math.asin(framing.radius_m / framing.distance_m))
    assert disc_radius_px == pytest.approx(0.5 * camera.width / 2, rel=1e-9)


# the three scores --------------------------------------------------------------------------
def test_s_horiz_is_zero_straight_above_and_one_on_the_horizon():
    points = sphere_surface(500)
    directions = [DOWN, unit([1, 0, 0]), unit([1, 1, -1]), unit([0, 1, -1])]
    scores = score_views(points, None, ReshotConfig(), directions)
    np.testing.assert_allclose(scores.s_horiz, [0.0, 1.0, 1 - 1 / math.sqrt(3), 1 - 1 / math.sqrt(2)], atol=1e-12)


def test_s_prior_is_one_along_the_mean_prior_and_zero_opposite():
    prior = np.array([[1.0, 0.0, -0.2], [0.0, 2.0, -0.2], [0.5, 0.5, -0.2]])  # not unit: each is normalised first
    f = unit(sum(unit(p) for p in prior))
    orthogonal = unit(np.cross(f, [0.0, 0.0, 1.0]))
    scores = score_views(sphere_surface(500), prior, ReshotConfig(), [f, -f, orthogonal])
    np.testing.assert_allclose(scores.prior_direction, f, atol=1e-12)
    np.testing.assert_allclose(scores.s_prior, [1.0, 0.0, 0.5], atol=1e-12)


def test_no_crops_or_cancelling_crops_give_a_neutral_prior():
    points = sphere_surface(500)
    for prior in (None, np.zeros((0, 3)), np.array([[1.0, 0.0, -0.1], [-1.0, 0.0, -0.1]])):
        scores = score_views(points, prior, ReshotConfig(min_prior_norm=0.2))
        assert scores.prior_direction is None
        np.testing.assert_array_equal(scores.s_prior, 0.5)


def test_score_is_the_weighted_sum():
    config = ReshotConfig(alpha_vis=0.5, alpha_horiz=0.3, alpha_prior=0.2)
    scores = score_views(sphere_surface(2000), [[0.0, 1.0, -0.5]], config)
    np.testing.assert_allclose(scores.score, 0.5 * scores.s_vis + 0.3 * scores.s_horiz + 0.2 * scores.s_prior)


# visibility ----------------------------------------------------------------------------------
def test_flat_square_seen_from_its_front_is_fully_visible():
    square = square_grid(120)
    scores = score_views(square, None, ReshotConfig(), [DOWN, unit([1, 0, -1])])
    np.testing.assert_array_equal(scores.s_vis, 1.0)


@pytest.mark.parametrize("fill", [0.8, 0.3, 0.1])
def test_sphere_shows_its_perspective_cap_from_every_view(fill):
    # From distance d a sphere of radius r shows the cap of area share (1 - r / d) / 2 (-> 1/2 far away).
    config = ReshotConfig(object_fill=fill)
    points = sphere_surface(20000)
    scores = score_views(points, None, config)
    framing = scores.framing
    expected = (1.0 - framing.radius_m / framing.distance_m) / 2.0
    assert np.all(np.abs(scores.s_vis - expected) < 0.04), (expected, scores.s_vis.min(), scores.s_vis.max())
    assert np.ptp(scores.s_vis) < 0.03  # a sphere looks the same from everywhere


def test_large_clouds_are_scored_on_a_uniform_subset():
    points = sphere_surface(20000)
    full = score_views(points, None, ReshotConfig(max_scoring_points=0))
    subset = score_views(points, None, ReshotConfig(max_scoring_points=5000))
    assert subset.visibility_resolution < full.visibility_resolution
    assert subset.framing.radius_m == full.framing.radius_m  # framing still uses every point
    expected = (1.0 - full.framing.radius_m / full.framing.distance_m) / 2.0
    assert np.all(np.abs(subset.s_vis - expected) < 0.04)


def test_z_buffer_hides_the_far_one_of_two_stacked_points():
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    config = ReshotConfig()
    framing = frame_object(points, config)
    directions = np.array([DOWN, [1.0, 0.0, 0.0]])
    visible = visibility_mask(points, framing, look_rotations(directions), 16, config)
    np.testing.assert_array_equal(visible[:, 0], [False, True])  # from above, the upper point hides the lower
    np.testing.assert_array_equal(visible[:, 1], [True, True])  # from the side both are seen
    np.testing.assert_allclose(score_views(points, None, config, directions).s_vis, [0.5, 1.0])


# rendering -----------------------------------------------------------------------------------
def shown_labels(view, labels: np.ndarray) -> np.ndarray:
    """The label of the point each pixel of a render shows (0 where no point was drawn)."""
    return np.where(view.point_index >= 0, labels[np.maximum(view.point_index, 0)], 0)


@pytest.mark.parametrize("normal", [(1, 0, 0), (0, -1, 0), (0, 0, 1)])
def test_render_shows_the_face_that_looks_at_the_camera(normal):
    points, colors, labels = box_surface()
    direction = -np.asarray(normal, dtype=float)  # the camera sits on the face's side looking at it
    config = ReshotConfig(top_k_views=1)
    result = reshoot(points, colors, None, config, directions=[direction])
    view = result.best
    shown = shown_labels(view, labels)
    center = (view.intrinsics.height // 2, view.intrinsics.width // 2)
    expected = np.round(np.array(FACE_COLORS[normal]) * 255).astype(np.uint8)
    np.testing.assert_array_equal(view.rgb[center], expected)
    face_label = list(FACE_COLORS).index(normal) + 1
    assert shown[center] == face_label
    assert view.mask[center] and not view.mask[0, 0]
    np.testing.assert_array_equal(view.rgb[0, 0], config.background_rgb)
    assert view.point_index[0, 0] == -1 and view.depth[0, 0] == 0
    # The face is the nearest surface: depth at the centre is camera distance minus half the box.
    assert view.depth[center] == pytest.approx(result.framing.distance_m - 0.5, abs=0.02)
    # The facing face fills its projected square; the opposite face is hidden everywhere.
    face = points[labels == face_label]
    uv = view.intrinsics.project(view.camera.inverse().apply(face))
    margin = view.splat_radius_px + 1  # the face's edge is shared with the side faces, whose splats reach in
    lo, hi = np.ceil(uv.min(axis=0)).astype(int) + margin, np.floor(uv.max(axis=0)).astype(int) - margin
    np.testing.assert_array_equal(shown[lo[1] : hi[1], lo[0] : hi[0]], face_label)
    back_label = list(FACE_COLORS).index(tuple(-np.asarray(normal))) + 1
    assert not np.any(shown == back_label)


def test_sparse_cloud_renders_as_a_closed_surface():
    square = square_grid(25)  # 4 cm spacing on a 1 m square: far apart in a 320 px image
    colors = np.full((len(square), 3), 0.25, dtype=np.float32)
    result = reshoot(square, colors, None, ReshotConfig(top_k_views=1), directions=[DOWN])
    view = result.best
    assert view.splat_radius_px > 1
    camera, pose = view.intrinsics, view.camera
    corners = camera.project(pose.inverse().apply(square[[0, -1]]))
    lo, hi = np.floor(corners.min(axis=0)).astype(int) + 2, np.ceil(corners.max(axis=0)).astype(int) - 2
    inside = view.mask[lo[1] : hi[1], lo[0] : hi[0]]
    assert inside.size > 100**2 and inside.all()
    np.testing.assert_array_equal(view.rgb[view.mask], 64)


def test_randomly_spread_points_render_without_see_through_holes():
    rng = np.random.default_rng(7)
    front = np.column_stack([np.full(3000, 0.5), rng.uniform(-0.5, 0.5, (3000, 2))])
    back = front * [-1, 1, 1]
    points = np.concatenate([front, back])
    colors = np.concatenate([np.tile([1.0, 0.0, 0.0], (3000, 1)), np.tile([0.0, 0.0, 1.0], (3000, 1))]).astype(np.float32)
    labels = np.repeat(np.array([1, 2], dtype=np.uint16), 3000)
    view = reshoot(points, colors, None, ReshotConfig(top_k_views=1), directions=[[-1.0, 0.0, 0.0]]).best
    uv = view.intrinsics.project(view.camera.inverse().apply(front))
    margin = view.splat_radius_px + 2
    lo, hi = np.ceil(uv.min(axis=0)).astype(int) + margin, np.floor(uv.max(axis=0)).astype(int) - margin
    inside = shown_labels(view, labels)[lo[1] : hi[1], lo[0] : hi[0]]
    assert inside.size > 100**2
    assert (inside == 0).mean() < 0.005  # holes in the front face
    assert (inside == 2).mean() < 0.005  # the back face seen through them


def test_best_view_faces_the_side_the_crops_saw():
    points, colors, _ = box_surface(half_extent=(0.6, 0.25, 0.4))
    seen_from_minus_y = np.array([[0.1, 1.0, -0.3], [-0.2, 1.0, -0.25], [0.0, 1.0, -0.35]])  # cameras at y < 0
    result = reshoot(points, colors, seen_from_minus_y, ReshotConfig())
    best = result.top_views[0]
    assert best.camera.translation[1] < -0.5
    assert np.dot(best.direction, unit(seen_from_minus_y.mean(axis=0))) > 0.5
    flipped = reshoot(points, colors, -seen_from_minus_y * [1, 1, -1], ReshotConfig())
    assert flipped.top_views[0].camera.translation[1] > 0.5
    # The top views are the highest scores, best first, and each was rendered.
    ranked = sorted(result.candidates, key=lambda c: -c.score)[:4]
    assert [v.index for v in result.top_views] == [c.index for c in ranked]
    assert [r.view.index for r in result.rendered] == [v.index for v in result.top_views]
    assert len(reshoot(points, colors, seen_from_minus_y, ReshotConfig(render_top_k=False)).rendered) == 1
    for candidate in result.candidates[::9]:
        expected = result.scores.camera_pose(candidate.index)
        np.testing.assert_allclose(candidate.camera.matrix(), expected.matrix(), atol=1e-12)


def test_a_random_view_choice_ignores_the_score_and_is_seeded():
    """The negative control of the view score: views drawn uniformly from the candidates, the same
    for the same seed, different for another."""
    points, colors, _ = box_surface(half_extent=(0.6, 0.25, 0.4))
    prior = np.array([[0.1, 1.0, -0.3]])
    scored = reshoot(points, colors, prior, ReshotConfig())
    drawn = [reshoot(points, colors, prior, ReshotConfig(view_choice="random", view_choice_seed=s)) for s in (0, 0, 1)]
    indices = [[v.index for v in r.top_views] for r in drawn]
    assert indices[0] == indices[1] != indices[2]
    assert indices[0] != [v.index for v in scored.top_views]
    assert drawn[0].best.view.index == indices[0][0]
    with pytest.raises(ValueError, match="view_choice"):
        ReshotConfig(view_choice="best")


def test_map_object_entry_point_uses_the_crop_directions():
    points, colors, _ = box_surface(half_extent=(0.6, 0.25, 0.4))
    crops = [Crop(i, 0, (0, 0, 1, 1), 0.9, unit([0.0, 1.0, -0.3])) for i in range(3)]
    obj = MapObject(id=1, points=points, colors=colors, embedding=np.ones(4) / 2, crops=crops)
    np.testing.assert_allclose(prior_directions_of(crops), [unit([0.0, 1.0, -0.3])] * 3)
    result = reshoot_map_object(obj, ReshotConfig())
    assert result.best.camera.translation[1] < 0
    query = result.best.to_image_query(obj.id)
    assert query.kind == "reshot" and query.mask.any()
    assert query.source.object_id == 1 and (query.source.point_index >= 0).sum() == query.mask.sum()
    assert result.best.to_image_query().source is None  # pixels of no known object


def test_same_input_gives_the_same_bytes():
    points, colors, _ = box_surface(per_side=30)
    prior = np.array([[0.3, 1.0, -0.4]])
    first = reshoot(points, colors, prior, ReshotConfig())
    second = reshoot(points.copy(), colors.copy(), prior.copy(), ReshotConfig())
    assert first.scores.score.tobytes() == second.scores.score.tobytes()
    for a, b in zip(first.rendered, second.rendered):
        assert a.view.index == b.view.index
        assert a.rgb.tobytes() == b.rgb.tobytes() and a.point_index.tobytes() == b.point_index.tobytes()
        assert a.depth.tobytes() == b.depth.tobytes() and a.mask.tobytes() == b.mask.tobytes()


# bad input -----------------------------------------------------------------------------------
def test_bad_input_is_rejected_with_the_problem_named():
    points, colors, _ = box_surface(per_side=5)
    with pytest.raises(ValueError, match="empty"):
        reshoot(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.float32), None)
    with pytest.raises(ValueError, match="N x 3"):
        reshoot(points[:, :2], colors, None)
    with pytest.raises(ValueError, match="finite"):
        reshoot(np.where(np.arange(len(points))[:, None] == 3, np.nan, points), colors, None)
    with pytest.raises(ValueError, match="colors must be"):
        reshoot(points, colors[:-1], None)
    with pytest.raises(ValueError, match="0..1"):
        reshoot(points, colors * 255, None)
    with pytest.raises(ValueError, match="prior directions"):
        reshoot(points, colors, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="sum to 1"):
        ReshotConfig(alpha_vis=0.7)
    with pytest.raises(ValueError, match="top_k_views"):
        ReshotConfig(n_views=3, top_k_views=4)

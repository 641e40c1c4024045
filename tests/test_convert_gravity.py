"""backend.ingest.converters.gravity: a dataset's up direction becomes the map's +z.

Hand-built camera trajectories with a known up give exact answers; on the real 7-Scenes excerpt
the converted capture's horizontal surfaces (a RANSAC plane fit in the depth) come out level."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.ingest.capture_reader import read_posed_frames
from backend.ingest.converters import ConvertConfig, convert
from backend.ingest.converters.gravity import (
    align_up,
    estimate_up,
    level_plane_normal,
    rotation_onto_z,
)

# A camera optical frame (x right, y down, z ahead) looking along a z-up world's +x.
LEVEL_CAMERA = Rotation.from_matrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
TRUE_UP = np.array([0.3, -0.9, 0.2]) / np.linalg.norm([0.3, -0.9, 0.2])
# The dataset's world frame: a z-up world seen through this rotation, so up in it is TRUE_UP.
DATASET_FROM_LEVEL = rotation_onto_z(TRUE_UP).inv()


def _cameras(yaws_deg, pitch_deg: float, rolls_deg=None) -> list[Rotation]:
    rolls = np.zeros(len(yaws_deg)) if rolls_deg is None else rolls_deg
    cameras = []
    for yaw, roll in zip(yaws_deg, rolls):
        # Yaw about world z, then pitch about the camera's x (down is negative), roll about its z.
        body = Rotation.from_euler("z", yaw, degrees=True) * LEVEL_CAMERA
        cameras.append(DATASET_FROM_LEVEL * body * Rotation.from_euler("x", pitch_deg, degrees=True)
                       * Rotation.from_euler("z", roll, degrees=True))
    return cameras


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_a_turning_pitched_camera_without_roll_gives_the_exact_up():
    for yaws in (np.linspace(0, 90, 40), np.linspace(-180, 180, 40)):
        up, method = estimate_up(_cameras(yaws, pitch_deg=-25.0))
        assert method == "trajectory"
        np.testing.assert_allclose(up, TRUE_UP, atol=1e-9)


def test_roll_noise_moves_the_estimate_by_about_the_roll():
    rolls = np.random.default_rng(3).normal(0.0, 3.0, 60)
    up, _ = estimate_up(_cameras(np.linspace(0, 120, 60), pitch_deg=-20.0, rolls_deg=rolls))
    assert _angle_deg(up, TRUE_UP) < 3.0


def test_a_camera_that_never_turns_falls_back_to_its_image_up():
    up, method = estimate_up(_cameras(np.zeros(10), pitch_deg=0.0))
    assert method == "trajectory, no turn"
    np.testing.assert_allclose(up, TRUE_UP, atol=1e-9)
    up, _ = estimate_up(_cameras(np.zeros(10), pitch_deg=-20.0))
    assert _angle_deg(up, TRUE_UP) == pytest.approx(20.0, abs=1e-6)  # the pitch cannot be told from a tilt
    assert "never turned" in align_up("auto", _cameras(np.zeros(10), pitch_deg=-20.0)).note()


def test_the_alignment_is_the_smallest_rotation_onto_z():
    alignment = align_up("auto", _cameras(np.linspace(0, 90, 40), pitch_deg=-25.0))
    np.testing.assert_allclose(alignment.T_map_dataset.rotation.apply(TRUE_UP), [0, 0, 1], atol=1e-9)
    axis = alignment.T_map_dataset.rotation.as_rotvec()
    assert abs(axis @ TRUE_UP) < 1e-9 and abs(axis[2]) < 1e-9  # about the axis perpendicular to both
    assert alignment.angle_deg == pytest.approx(_angle_deg(TRUE_UP, np.array([0, 0, 1.0])))
    np.testing.assert_array_equal(alignment.T_map_dataset.translation, np.zeros(3))
    np.testing.assert_allclose(rotation_onto_z(np.array([0, 0, -1.0])).apply([0, 0, -1.0]), [0, 0, 1], atol=1e-12)


def test_an_axis_or_keep_is_taken_as_given():
    cameras = _cameras(np.linspace(0, 90, 10), pitch_deg=-25.0)
    minus_y = align_up("-y", cameras)
    np.testing.assert_allclose(minus_y.T_map_dataset.rotation.apply([0, -1.0, 0]), [0, 0, 1], atol=1e-12)
    assert minus_y.method == "axis" and minus_y.angle_deg == pytest.approx(90.0)
    keep = align_up("keep", cameras)
    assert keep.angle_deg == 0.0 and keep.method == "keep"
    with pytest.raises(ValueError, match="up must be one of auto, trajectory, keep"):
        align_up("down", cameras)
    with pytest.raises(ValueError, match="at least one camera pose"):
        estimate_up([])


def _room(up: np.ndarray) -> np.ndarray:
    """A floor (3 x 3 m) and two taller walls (3 x 2.5 m each, so each wall alone outweighs the floor),
    1 cm grids, in a frame whose up is `up`."""
    g = np.arange(0.0, 3.0, 0.01)
    h = np.arange(0.0, 2.5, 0.01)
    floor = np.stack(np.meshgrid(g, g, [0.0]), axis=-1).reshape(-1, 3)
    wall_x = np.stack(np.meshgrid([0.0], g, h), axis=-1).reshape(-1, 3)
    wall_y = np.stack(np.meshgrid(g, [0.0], h), axis=-1).reshape(-1, 3)
    return rotation_onto_z(up).inv().apply(np.concatenate([floor, wall_x, wall_y]))


@pytest.mark.slow  # 4-8 s: the fast lane keeps within its 4-minute budget; .ci/run runs the slow lane
def test_the_largest_level_plane_refines_the_trajectory_estimate():
    points = _room(TRUE_UP)
    tilted = Rotation.from_rotvec(np.radians(5.0) * np.cross(TRUE_UP, [0, 0, 1.0]) / np.linalg.norm(np.cross(TRUE_UP, [0, 0, 1.0])))
    rough = tilted.apply(TRUE_UP)  # a trajectory estimate 5 degrees off
    assert _angle_deg(level_plane_normal(points, rough), TRUE_UP) < 0.05  # the floor, not a bigger wall
    assert level_plane_normal(points, rotation_onto_z(TRUE_UP).inv().apply([1.0, 1.0, 1.0]) / np.sqrt(3)) is None
    cameras = _cameras(np.linspace(0, 90, 40), pitch_deg=-25.0, rolls_deg=np.full(40, 5.0))  # a steady 5 deg roll
    assert _angle_deg(align_up("trajectory", cameras).up_in_dataset, TRUE_UP) > 4.0
    refined = align_up("auto", cameras, lambda: points)
    assert refined.method == "trajectory, level plane"
    assert _angle_deg(refined.up_in_dataset, TRUE_UP) < 0.05


def _level_error_deg(capture, frame_step: int = 10) -> float:
    """Angle between +z and the normal of the largest near-horizontal plane in the capture's depth."""
    import open3d as o3d

    points = []
    for frame in list(read_posed_frames(capture))[::frame_step]:
        depth = np.asarray(frame.depth_m)
        v, u = np.nonzero(depth > 0)
        z = depth[v, u]
        points.append(frame.T_map_camera.apply(frame.intrinsics.backproject(u, v, z)[::20]))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(points))).voxel_down_sample(0.02)
    o3d.utility.random.seed(0)
    errors = []
    for _ in range(6):  # the six largest planes: walls, cupboard fronts, the floor, the worktops
        (a, b, c, _), inliers = cloud.segment_plane(0.02, 3, 500)
        errors.append((len(inliers), _angle_deg(np.abs(np.array([a, b, c])), np.array([0, 0, 1.0]))))
        cloud = cloud.select_by_index(inliers, invert=True)
    horizontal = [e for e in errors if e[1] < 45.0]
    return max(horizontal)[1] if horizontal else 90.0


@pytest.mark.slow  # converts the 200 real frames, about 10 s
def test_seven_scenes_comes_out_level(team_shared, tmp_path):
    src = team_shared / "data" / "7scenes-redkitchen"
    auto = convert("7scenes", src, tmp_path / "auto", ConvertConfig(frame_stride=2))
    assert auto.up.method == "trajectory, level plane" and any("rotated by" in note for note in auto.notes)
    assert _level_error_deg(auto.capture_dir) < 2.5
    trajectory_only = convert("7scenes", src, tmp_path / "trajectory", ConvertConfig(frame_stride=2, up="trajectory"))
    assert trajectory_only.up.method == "trajectory" and _level_error_deg(trajectory_only.capture_dir) < 7.0
    # The dataset's own frame (its first camera's) has y roughly down, tilted by that camera's pitch.
    assert _angle_deg(auto.up.up_in_dataset, np.array([0, -1.0, 0])) < 35.0 and auto.up.angle_deg > 90.0

"""Depth registered to colour (backend/ingest/converters/registration.py): analytic cases on a
hand-built Kinect-like pair, and the 7-Scenes estimate checked on frames it was not fitted to."""

from __future__ import annotations

import numpy as np
import pytest

from backend.ingest.capture_reader import CaptureReader, CaptureReaderConfig
from backend.ingest.converters import ConvertConfig, convert
from backend.ingest.converters.registration import SEVEN_SCENES_KINECT, DepthToColor, edge_alignment
from shared.camera import CameraIntrinsics

PAIR = DepthToColor(depth=CameraIntrinsics(width=64, height=48, fx=60.0, fy=60.0, cx=32.0, cy=24.0),
                    color=CameraIntrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=32.0, cy=24.0),
                    color_x_in_depth_m=0.05)


def test_a_point_on_the_depth_axis_lands_beside_the_colour_centre_by_the_parallax():
    depth = np.zeros((48, 64), np.uint16)
    depth[24, 32] = 2000  # 2 m straight ahead of the depth camera
    registered = PAIR.register(depth)
    # x in the colour camera = -0.05 m at z = 2 m: u = 32 + 50 * (-0.05) / 2 = 30.75 -> 31
    assert list(zip(*np.nonzero(registered))) == [(24, 31)]
    assert registered[24, 31] == 2000


def test_a_plane_shrinks_by_the_focal_ratio_and_the_nearest_depth_wins():
    depth = np.full((48, 64), 1000, np.uint16)
    registered = PAIR.register(depth)
    cols = np.nonzero(registered[24])[0]
    # u_colour = 32 + (50 / 60) * (u - 32) - 50 * 0.05 / 1: the 64 columns cover 0.83 of the width, shifted 2.5 px left
    assert cols.min() == round(32 + 50 / 60 * (0 - 32) - 2.5) and cols.max() == round(32 + 50 / 60 * 31 - 2.5)
    assert set(np.unique(registered[registered > 0])) == {1000}
    # Two depth pixels onto one colour pixel: the nearer one is kept.
    near_far = np.zeros((48, 64), np.uint16)
    near_far[24, 40], near_far[24, 41] = 3000, 1000
    u_near, _ = PAIR.project(np.array([41]), np.array([24]), np.array([1.0]))
    u_far, _ = PAIR.project(np.array([40]), np.array([24]), np.array([3.0]))
    out = PAIR.register(near_far)
    assert out[24, int(np.rint(u_near[0]))] == 1000
    if int(np.rint(u_near[0])) != int(np.rint(u_far[0])):
        assert out[24, int(np.rint(u_far[0]))] == 3000
    with pytest.raises(ValueError, match="depth camera"):
        PAIR.register(np.zeros((10, 10), np.uint16))


def test_seven_scenes_depth_lines_up_with_colour_on_frames_the_estimate_did_not_see(team_shared, tmp_path):
    """The estimate was fitted on capture frames 0, 20, ..., 180; these are 10, 50, 90, 130, 170."""
    src = team_shared / "data" / "7scenes-redkitchen"
    scores = {}
    for register in (False, True):
        capture = tmp_path / f"register_{register}"
        summary = convert("7scenes", src, capture, ConvertConfig(register_depth=register, skip_frames=10, frame_stride=40))
        assert summary.intrinsics.fx == (SEVEN_SCENES_KINECT.color.fx if register else 585.0)
        frames = list(CaptureReader(capture, CaptureReaderConfig()))
        assert len(frames) == 5
        scores[register] = float(np.mean([edge_alignment(f.rgb, f.depth_m, None) for f in frames]))
    print(f"7-Scenes edge alignment: {scores[False]:.1f} as given, {scores[True]:.1f} registered")
    assert scores[True] > 1.5 * scores[False]


def test_the_registered_seven_scenes_capture_holds_the_reprojected_depth_and_the_colour_cameras_pose(team_shared, tmp_path):
    import cv2

    from backend.ingest.converters.writer import read_conversion_record

    src = team_shared / "data" / "7scenes-redkitchen"
    summary = convert("7scenes", src, tmp_path / "kitchen", ConvertConfig(max_frames=2))
    frame = next(iter(CaptureReader(summary.capture_dir, CaptureReaderConfig())))
    raw = cv2.imread(str(src / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED)
    expected = SEVEN_SCENES_KINECT.register(np.where(raw == 65535, 0, raw).astype(np.uint16))
    np.testing.assert_array_equal(frame.depth_m, expected.astype(np.float32) / np.float32(1000.0))
    assert frame.intrinsics == SEVEN_SCENES_KINECT.color
    T_map_dataset = read_conversion_record(summary.capture_dir)["T_map_dataset"]
    depth_camera = np.loadtxt(src / "frame-000000.pose.txt")
    colour_centre = T_map_dataset @ depth_camera @ np.array([0.02, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(frame.T_map_camera.translation, colour_centre[:3], atol=1e-5)  # rotations are orthonormalised
    assert any("reprojected" in note for note in summary.notes)


def test_the_command_line_can_keep_the_depth_as_given(team_shared, tmp_path):
    from backend.cli import main as rag3dsg

    src = str(team_shared / "data" / "7scenes-redkitchen")
    for flags, fx in (([], SEVEN_SCENES_KINECT.color.fx), (["--no-register-depth"], 585.0)):
        out = tmp_path / f"capture{len(flags)}"
        assert rag3dsg(["convert", "7scenes", src, "--out", str(out), "--max-frames", "1", *flags]) == 0
        assert next(iter(CaptureReader(out, CaptureReaderConfig()))).intrinsics.fx == fx

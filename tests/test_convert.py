"""backend.ingest.converters: public dataset layouts become captures the capture reader reads back exactly."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from backend.ingest.capture_reader import CaptureReader, CaptureReaderConfig, CaptureReadStats, read_posed_frames
from backend.ingest.converters import FORMATS, ConvertConfig, convert
from backend.ingest.converters.scannet import scaled_matrix
from backend.ingest.converters.tum import stamp_from_text
from backend.ingest.converters.writer import read_conversion_record
from shared.se3 import Pose

NS = 1_000_000_000


def _rgb(h: int, w: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def _write_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _write_depth(path: Path, raw: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), raw.astype(np.uint16))


def _pose(i: int) -> Pose:
    return Pose.from_xyzw([0.5 * i, -0.25 * i, 1.5], np.array([0.1 * i, 0.2, -0.05 * i, 1.0]) / np.linalg.norm([0.1 * i, 0.2, -0.05 * i, 1.0]))


def _topic_counts(capture: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with AnyReader([capture]) as reader:
        for connection, _, _ in reader.messages():
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
    return counts


# 7-Scenes (real frames) -------------------------------------------------------------------
def test_seven_scenes_excerpt_round_trips(team_shared, tmp_path):
    src = team_shared / "data" / "7scenes-redkitchen"
    # The depth as the files hold it (the registered default is tested in test_convert_registration.py).
    summary = convert("7scenes", src, tmp_path / "kitchen", ConvertConfig(max_frames=20, register_depth=False))
    assert summary.frames_written == 20 and summary.capture_dir == tmp_path / "kitchen"
    assert not any(p.name.startswith(".kitchen.") for p in tmp_path.iterdir())  # no staging folder left
    counts = _topic_counts(summary.capture_dir)  # rosbags opens it
    for topic in ("/camera/color/image_raw/compressed", "/camera/aligned_depth_to_color/image_raw",
                  "/camera/color/camera_info", "/camera/pose", "/camera/pose_status"):
        assert counts[topic] == 20
    stats = CaptureReadStats()
    frames = list(read_posed_frames(summary.capture_dir, stats=stats))
    assert len(frames) == 20 and stats.unposed == 0
    names = sorted(p.name.split(".")[0] for p in src.glob("frame-*.color.jpg"))[:20]
    invalid_seen = 0
    for frame, stem in zip(frames, names):
        number = int(stem.split("-")[1])
        assert frame.stamp_ns == round(number * NS / 30)  # frame i at i/30 s
        k = frame.intrinsics
        assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (585.0, 585.0, 320.0, 240.0, 640, 480)
        raw = cv2.imread(str(src / f"{stem}.depth.png"), cv2.IMREAD_UNCHANGED)
        expected = np.where(raw == 65535, 0, raw).astype(np.float32) / np.float32(1000.0)
        np.testing.assert_array_equal(frame.depth_m, expected)
        invalid_seen += int((raw == 65535).sum())
        matrix = np.loadtxt(src / f"{stem}.pose.txt")
        in_dataset_frame = summary.up.T_map_dataset.inverse() @ frame.T_map_camera  # the map frame is turned z up
        np.testing.assert_allclose(in_dataset_frame.translation, matrix[:3, 3], rtol=0, atol=1e-12)
        # The files' rotations are orthonormal only to about 5e-5; a rigid pose keeps the nearest rotation.
        np.testing.assert_allclose(in_dataset_frame.matrix(), matrix, atol=1e-4)
        jpg = cv2.cvtColor(cv2.imread(str(src / f"{stem}.color.jpg")), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(frame.rgb, jpg)  # the dataset's own JPEG is copied, not re-encoded
    assert invalid_seen > 0, "the excerpt's first 20 frames should include invalid (65535) depth"
    record = read_conversion_record(summary.capture_dir)
    assert record["format"] == "7scenes" and record["frames_written"] == 20 and record["up_method"] == "trajectory, level plane"
    np.testing.assert_allclose(record["T_map_dataset"], summary.up.T_map_dataset.matrix(), atol=1e-12)
    stride = convert("7scenes", src, tmp_path / "strided", ConvertConfig(frame_stride=50))
    assert stride.frames_written == 4 and stride.skipped["stride_or_max_frames"] == 196
    # A held-out tail: the last 10 frames, in the same map frame as the whole sequence.
    tail = convert("7scenes", src, tmp_path / "tail", ConvertConfig(skip_frames=190, register_depth=False))
    assert tail.frames_written == 10
    np.testing.assert_allclose(read_conversion_record(tail.capture_dir)["T_map_dataset"], record["T_map_dataset"], atol=1e-12)
    first = next(iter(CaptureReader(tail.capture_dir, CaptureReaderConfig())))
    assert first.stamp_ns == 570 * 1_000_000_000 // 30  # dataset frame 570, the 191st of every 3rd
    with pytest.raises(ValueError, match="skip_frames"):
        convert("7scenes", src, tmp_path / "none", ConvertConfig(skip_frames=200))


# TUM RGB-D --------------------------------------------------------------------------------
def _tum(tmp_path: Path) -> Path:
    src = tmp_path / "rgbd_dataset_freiburg1_xyz"
    rgb_times = ["1305031102.175304", "1305031102.211214", "1305031102.243211", "1305031102.275326", "1305031102.311267"]
    depth_times = ["1305031102.160407", "1305031102.226738", "1305031102.250000", "1305031102.290000"]
    rgb_lines, depth_lines = ["# color images", "# timestamp filename"], ["# depth maps"]
    for i, t in enumerate(rgb_times):
        _write_rgb(src / "rgb" / f"{t}.png", _rgb(12, 16, i))
        rgb_lines.append(f"{t} rgb/{t}.png")
    for i, t in enumerate(depth_times):
        _write_depth(src / "depth" / f"{t}.png", np.full((12, 16), 5 * (1000 + 100 * i), dtype=np.uint16))
        depth_lines.append(f"{t} depth/{t}.png")
    truth_lines = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    for i, t in enumerate(["1305031102.1750", "1305031102.2110", "1305031102.2800"]):  # none within 20 ms of the 3rd rgb
        p = _pose(i)
        truth_lines.append(" ".join([t, *(f"{v:.9f}" for v in (*p.translation, *p.quat_xyzw()))]))
    (src / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (src / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (src / "groundtruth.txt").write_text("\n".join(truth_lines) + "\n")
    return src


def test_tum_associates_by_nearest_stamp_and_scales_depth(tmp_path):
    src = _tum(tmp_path)
    summary = convert("tum", src, tmp_path / "cap")
    # Depth, nearest pairs first: rgb 2 - depth 2 (6.8 ms), rgb 3 - depth 3 (14.7), rgb 0 - depth 0 (14.9), then
    # rgb 1 - depth 1 (15.5; depth 1 is 16.5 ms from rgb 2, which is taken). rgb 4 has no depth within 20 ms
    # (21.3 ms). Poses: rgb 0 -> 0, rgb 1 -> 1, rgb 3 -> 2 (4.7 ms); rgb 2's nearest is 32.2 ms away.
    assert summary.frames_written == 3
    assert summary.skipped == {"no_pose_within_bound": 1, "no_depth_within_bound": 1}
    frames = list(read_posed_frames(summary.capture_dir))
    assert [f.stamp_ns for f in frames] == [1305031102175304000, 1305031102211214000, 1305031102275326000]
    for frame, depth_index, pose_index in zip(frames, (0, 1, 3), (0, 1, 2)):
        np.testing.assert_allclose(frame.depth_m, (1000 + 100 * depth_index) / 1000.0, atol=1e-7)
        dt, dr = frame.T_map_camera.distance_to(summary.up.T_map_dataset @ _pose(pose_index))
        assert dt < 1e-8 and dr < 1e-8
        k = frame.intrinsics
        assert (k.fx, k.fy, k.cx, k.cy) == (517.3, 516.5, 318.6, 255.3)  # TUM's freiburg1 colour calibration
        assert k.distortion == [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
        assert frame.rgb.shape == (12, 16, 3)
    assert stamp_from_text("1305031102.175304", "t") == 1305031102175304000


def test_tum_intrinsics_need_a_sequence_name_or_an_override(tmp_path):
    src = _tum(tmp_path)
    renamed = src.rename(tmp_path / "my_sequence")
    with pytest.raises(ValueError, match="freiburg1/2/3.*ConvertConfig.intrinsics"):
        convert("tum", renamed, tmp_path / "cap")
    summary = convert("tum", renamed, tmp_path / "cap", ConvertConfig(intrinsics=(500.0, 501.0, 8.0, 6.0)))
    k = next(read_posed_frames(summary.capture_dir)).intrinsics
    assert (k.fx, k.fy, k.cx, k.cy) == (500.0, 501.0, 8.0, 6.0)


# Replica (NICE-SLAM layout) ---------------------------------------------------------------
def test_replica_round_trip(tmp_path):
    src = tmp_path / "room0"
    raws = [13107, 26214, 6554]  # 2 m, 4 m and 6554 / 6553.5 m = 1.000076 m
    traj = []
    for i, raw in enumerate(raws):
        _write_rgb(src / "results" / f"frame{i:06d}.jpg", _rgb(68, 120, i))
        _write_depth(src / "results" / f"depth{i:06d}.png", np.full((68, 120), raw, dtype=np.uint16))
        traj.append(" ".join(f"{v:.12f}" for v in _pose(i).matrix().reshape(-1)))
    (src / "traj.txt").write_text("\n".join(traj) + "\n")
    summary = convert("replica", src, tmp_path / "cap", ConvertConfig(frame_rate_hz=20.0))
    frames = list(read_posed_frames(summary.capture_dir))
    assert [f.stamp_ns for f in frames] == [0, NS // 20, 2 * NS // 20]
    for i, frame in enumerate(frames):
        np.testing.assert_allclose(frame.depth_m, round(raws[i] / 6.5535) / 1000.0, atol=1e-7)
        assert frame.T_map_camera.distance_to(summary.up.T_map_dataset @ _pose(i))[0] < 1e-9
        k = frame.intrinsics
        assert (k.fx, k.fy, k.cx, k.cy) == (600.0, 600.0, 599.5, 339.5)
    assert any("1200x680" in note for note in summary.notes)  # the tiny images are not NICE-SLAM's size


# ScanNet (SensReader export) --------------------------------------------------------------
def test_scannet_resizes_colour_to_depth_and_skips_invalid_poses(tmp_path):
    src = tmp_path / "scene0000_00"
    k_color = np.array([[116.0, 0, 64.3, 0], [0, 117.0, 48.1, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    k_depth = np.array([[58.0, 0, 31.9, 0], [0, 58.5, 23.8, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    (src / "intrinsic").mkdir(parents=True)
    np.savetxt(src / "intrinsic" / "intrinsic_color.txt", k_color, fmt="%f")
    np.savetxt(src / "intrinsic" / "intrinsic_depth.txt", k_depth, fmt="%f")
    for n in (0, 10, 20, 30):  # exported with --frame_skip 10
        _write_rgb(src / "color" / f"{n}.jpg", np.full((96, 128, 3), 5 * n, dtype=np.uint8))
        _write_depth(src / "depth" / f"{n}.png", np.full((48, 64), 1000 + n, dtype=np.uint16))
        matrix = np.full((4, 4), -np.inf) if n == 20 else _pose(n // 10).matrix()
        (src / "pose").mkdir(exist_ok=True)
        np.savetxt(src / "pose" / f"{n}.txt", matrix, fmt="%f")
    summary = convert("scannet", src, tmp_path / "cap")
    assert summary.frames_written == 3 and summary.skipped == {"invalid_pose": 1}
    stats = CaptureReadStats()
    frames = list(read_posed_frames(summary.capture_dir, stats=stats))
    assert [f.stamp_ns for f in frames] == [0, round(10 * NS / 30), round(30 * NS / 30)]
    for frame, n in zip(frames, (0, 10, 30)):
        assert frame.rgb.shape == (48, 64, 3)  # resized to the depth resolution
        assert np.abs(frame.rgb.astype(int) - 5 * n).max() <= 2
        np.testing.assert_allclose(frame.depth_m, (1000 + n) / 1000.0, atol=1e-7)
        assert frame.T_map_camera.distance_to(summary.up.T_map_dataset @ _pose(n // 10))[0] < 1e-5  # %f: 6 decimals
        k = frame.intrinsics
        assert (k.width, k.height, k.fx, k.fy, k.cx, k.cy) == (64, 48, 58.0, 58.5, 31.9, 23.8)
    scaled = scaled_matrix(k_color, (128, 96), (64, 48))
    np.testing.assert_allclose(scaled, [[58.0, 0, 31.9], [0, 58.5, 23.8], [0, 0, 1]], atol=1e-9)
    assert any("differ from the depth intrinsics by up to 0.00 px" in note for note in summary.notes)


# the registry and its errors --------------------------------------------------------------
def test_convert_errors_name_the_problem(tmp_path):
    assert set(FORMATS) == {"7scenes", "tum", "replica", "scannet"}
    with pytest.raises(ValueError, match="unknown dataset format 'kitti'.*7scenes"):
        convert("kitti", tmp_path, tmp_path / "cap")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        convert("tum", tmp_path / "missing", tmp_path / "cap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no frame-NNNNNN.color.jpg"):
        convert("7scenes", tmp_path / "empty", tmp_path / "cap")
    with pytest.raises(FileNotFoundError, match="rgb.txt is missing"):
        convert("tum", tmp_path / "empty", tmp_path / "cap")
    with pytest.raises(FileNotFoundError, match="results"):
        convert("replica", tmp_path / "empty", tmp_path / "cap")
    src = _tum(tmp_path)
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "file").write_text("x")
    with pytest.raises(FileExistsError, match="already exists"):
        convert("tum", src, tmp_path / "taken")
    for field, value in (("frame_stride", 0), ("jpeg_quality", 101), ("depth_scale", -1.0), ("frame_rate_hz", 0.0),
                         ("capture_name", "a b"), ("intrinsics", (0.0, 1.0, 1.0, 1.0)), ("up", "sideways")):
        with pytest.raises(ValueError, match=field):
            ConvertConfig(**{field: value})

"""backend.ingest.capture_reader: captures (edge agent, hand-built) become posed RGB-D frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.ingest.capture_reader import (
    CaptureReader,
    CaptureReaderConfig,
    CaptureReadStats,
    count_posed_frames,
    read_posed_frames,
)
from edge_agent.run import run_agent
from shared.capture.recorder import McapRecorder, RecorderConfig
from shared import frames as frame_names
from shared import messages, topics
from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from shared.sim.clocks import ClockConfig
from shared.sim.lio import SimulatedLioConfig as SimLioConfig
from shared.sim.pipeline import SimConfig, run_sim
from shared.sim.recording import SimRecording
from tests.mcap_util import record_capture
from tests.sim_util import replay_agent_config

MS = 1_000_000
INTRINSICS = CameraIntrinsics(width=8, height=6, fx=10.0, fy=11.0, cx=3.5, cy=2.5)


# hand-built captures ---------------------------------------------------------------------
def _rgb(value: int) -> np.ndarray:
    image = np.zeros((6, 8, 3), dtype=np.uint8)
    image[..., 0] = value
    image[..., 2] = 255 - value
    return image


def _jpeg(rgb: np.ndarray) -> bytes:
    return cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 100])[1].tobytes()


def _pose(i: int) -> Pose:
    return Pose.from_yaw([0.1 * i, -0.2 * i, 1.0], 0.05 * i)


class CaptureBuilder:
    """Writes a tiny capture message by message (log time = stamp unless given)."""

    def __init__(self, root: Path, name: str = "cap"):
        self.recorder = McapRecorder(RecorderConfig(output_dir=root, capture_name=name, min_free_disk_bytes=0,
                                                     resume_free_disk_bytes=0))
        self.dir = self.recorder.capture_dir

    def put(self, topic: topics.Topic, msg, stamp: int, log: int | None = None) -> None:
        self.recorder.write(topic, messages.encode(msg), stamp if log is None else log, stamp)

    def color(self, stamp: int, rgb: np.ndarray | None = None, data: bytes | None = None, info: bool = True) -> None:
        data = data if data is not None else _jpeg(rgb)
        self.put(topics.COLOR_IMAGE, messages.compressed_image(stamp, frame_names.CAMERA_OPTICAL, "jpeg", data), stamp)
        if info:
            self.put(topics.CAMERA_INFO, messages.camera_info(stamp, frame_names.CAMERA_OPTICAL, INTRINSICS), stamp)

    def depth(self, stamp: int, mm: np.ndarray) -> None:
        self.put(topics.DEPTH_IMAGE, messages.depth_image_16uc1(stamp, frame_names.CAMERA_OPTICAL, mm), stamp)

    def pose(self, stamp: int, pose: Pose, log: int | None = None) -> None:
        self.put(topics.CAMERA_POSE, messages.pose_stamped(stamp, frame_names.MAP, pose), stamp, log)

    def status(self, stamp: int, level: messages.DiagnosticLevel, log: int | None = None) -> None:
        diag = messages.Diagnostic("camera pose", level, "test", "", {})
        self.put(topics.CAMERA_POSE_STATUS, messages.diagnostic_array(stamp, [diag]), stamp, log)

    def close(self) -> Path:
        self.recorder.close()
        return self.dir


def _depth_mm(i: int) -> np.ndarray:
    return (np.arange(48, dtype=np.uint16).reshape(6, 8) * 10 + 1000 + i).astype(np.uint16)


def _regular(tmp_path: Path, n: int = 5, period_ms: int = 100, pose_lag_ms: int = 300) -> Path:
    b = CaptureBuilder(tmp_path)
    for i in range(n):
        t = (1000 + i * period_ms) * MS
        b.color(t, _rgb(40 * i))
        b.depth(t + 7 * MS, _depth_mm(i))
        b.pose(t, _pose(i), log=t + pose_lag_ms * MS)  # the agent writes poses after the image
        b.status(t, messages.DiagnosticLevel.OK, log=t + pose_lag_ms * MS)
    return b.close()


def test_frames_carry_decoded_images_depth_in_metres_intrinsics_and_their_pose(tmp_path):
    capture = _regular(tmp_path)
    stats = CaptureReadStats()
    frames = list(read_posed_frames(capture, stats=stats))
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert [f.stamp_ns for f in frames] == [(1000 + 100 * i) * MS for i in range(5)]
    for i, frame in enumerate(frames):
        assert frame.rgb.shape == (6, 8, 3) and frame.rgb.dtype == np.uint8
        assert np.abs(frame.rgb.astype(int) - _rgb(40 * i)).max() <= 3  # JPEG q100 of a flat image
        assert frame.depth_m.dtype == np.float32
        np.testing.assert_allclose(frame.depth_m, _depth_mm(i) / 1000.0, rtol=0, atol=1e-6)
        assert frame.intrinsics == INTRINSICS
        dt, dr = frame.T_map_camera.distance_to(_pose(i))
        assert dt < 1e-9 and dr < 1e-9
    assert (stats.posed, stats.yielded, stats.unposed, stats.unpaired_color) == (5, 5, 0, 0)
    assert count_posed_frames(capture) == 5


def test_stride_max_frames_and_depth_truncation(tmp_path):
    capture = _regular(tmp_path, n=7)
    frames = list(read_posed_frames(capture, CaptureReaderConfig(frame_stride=3)))
    assert [f.index for f in frames] == [0, 3, 6]
    frames = list(read_posed_frames(capture, CaptureReaderConfig(frame_stride=2, max_frames=2)))
    assert [f.index for f in frames] == [0, 2]
    assert count_posed_frames(capture, CaptureReaderConfig(frame_stride=2, max_frames=2)) == 2
    frame = next(read_posed_frames(capture, CaptureReaderConfig(max_depth_m=1.2)))
    expected = _depth_mm(0) / 1000.0
    expected[expected > 1.2] = 0.0
    np.testing.assert_allclose(frame.depth_m, expected, atol=1e-6)
    assert (frame.depth_m == 0).sum() == (_depth_mm(0) > 1200).sum() > 0


def test_counting_first_changes_neither_the_frames_nor_the_stats(tmp_path):
    """build_map counts before it reads; the stride must keep the same frames and stats must not double."""
    capture = _regular(tmp_path, n=7)
    alone = CaptureReader(capture, CaptureReaderConfig(frame_stride=3))
    expected = [f.index for f in alone]
    counted = CaptureReader(capture, CaptureReaderConfig(frame_stride=3))
    assert counted.count() == len(expected) == 3
    assert [f.index for f in counted] == expected
    assert counted.stats == alone.stats and counted.stats.color_frames == 7


def test_pairing_takes_the_nearest_depth_within_50_ms_and_counts_the_rest(tmp_path):
    b = CaptureBuilder(tmp_path)
    b.color(1000 * MS, _rgb(10))
    b.depth(1010 * MS, _depth_mm(1))       # 10 ms: pairs with the first colour frame
    b.depth(1040 * MS, _depth_mm(2))       # 40 ms from the first, 60 ms from the second: left over
    b.color(1100 * MS, _rgb(20))
    b.depth(1160 * MS, _depth_mm(3))       # 60 ms: outside the bound, so the second colour frame is unpaired
    b.color(1200 * MS, _rgb(30))
    b.depth(1190 * MS, _depth_mm(4))       # 10 ms before the third colour frame
    b.depth(1230 * MS, _depth_mm(5))       # 30 ms after: the nearer one wins
    for k, t in enumerate((1000, 1100, 1200)):
        b.pose(t * MS, _pose(k), log=(t + 500) * MS)
    capture = b.close()
    stats = CaptureReadStats()
    frames = list(read_posed_frames(capture, stats=stats))
    assert [f.stamp_ns for f in frames] == [1000 * MS, 1200 * MS]
    np.testing.assert_allclose(frames[0].depth_m, _depth_mm(1) / 1000.0, atol=1e-6)
    np.testing.assert_allclose(frames[1].depth_m, _depth_mm(4) / 1000.0, atol=1e-6)
    assert [f.index for f in frames] == [0, 1]  # ordinal among paired frames
    assert stats.unpaired_color == 1 and stats.unpaired_depth == 3
    # A tighter bound loses the 10 ms pairs too.
    with pytest.raises(ValueError, match="no frame .* has a camera pose|without depth"):
        list(read_posed_frames(capture, CaptureReaderConfig(max_pair_delta_s=0.005)))


def test_unposed_frames_are_skipped_and_counted_never_guessed(tmp_path):
    b = CaptureBuilder(tmp_path)
    for i in range(4):
        t = (1000 + 100 * i) * MS
        b.color(t, _rgb(50 * i))
        b.depth(t, _depth_mm(i))
    b.pose(1000 * MS, _pose(0), log=1300 * MS)
    b.status(1000 * MS, messages.DiagnosticLevel.OK, log=1300 * MS)
    b.status(1100 * MS, messages.DiagnosticLevel.ERROR, log=1300 * MS)  # the agent: unposed
    b.pose(1200 * MS, _pose(2), log=1400 * MS)
    b.status(1200 * MS, messages.DiagnosticLevel.WARN, log=1400 * MS)   # IMU-propagated: still a pose
    # frame 3 gets neither a pose nor a status
    capture = b.close()
    stats = CaptureReadStats()
    frames = list(read_posed_frames(capture, stats=stats))
    assert [f.stamp_ns for f in frames] == [1000 * MS, 1200 * MS]
    assert frames[1].T_map_camera.distance_to(_pose(2))[0] < 1e-9
    assert (stats.posed, stats.unposed, stats.yielded) == (2, 2, 2)
    assert count_posed_frames(capture) == 2


def test_corrupt_jpeg_is_counted_and_skipped(tmp_path):
    b = CaptureBuilder(tmp_path)
    for i in range(3):
        t = (1000 + 100 * i) * MS
        good = _jpeg(_rgb(10 * i))
        b.color(t, data=good[: len(good) // 3] if i == 1 else good)  # a truncated JPEG
        b.depth(t, _depth_mm(i))
        b.pose(t, _pose(i))
    capture = b.close()
    stats = CaptureReadStats()
    frames = list(read_posed_frames(capture, stats=stats))
    assert [f.index for f in frames] == [0, 2] and stats.corrupt_color == 1 and stats.posed == 3


def test_a_watched_topic_is_handed_over_by_stamp_just_before_its_frame(tmp_path):
    b = CaptureBuilder(tmp_path)
    ids = [np.full((6, 8), 7 + i, dtype=np.uint16) for i in range(2)]
    for i in range(2):
        t = (1000 + 100 * i) * MS
        b.color(t, _rgb(10))
        b.put(topics.SIM_INSTANCE, messages.depth_image_16uc1(t, frame_names.CAMERA_OPTICAL, ids[i]), t)
        b.depth(t, _depth_mm(i))
        b.pose(t, _pose(i))
    capture = b.close()
    reader = CaptureReader(capture)
    events: list = []
    reader.watch(topics.SIM_INSTANCE.name, lambda stamp, msg: events.append((stamp, messages.depth_from_image(msg))))
    for frame in reader:
        events.append(frame)
    assert len(events) == 4
    for k, expected in enumerate(ids):
        (stamp, image), frame = events[2 * k], events[2 * k + 1]
        assert stamp == frame.stamp_ns and image.dtype == np.uint16
        np.testing.assert_array_equal(image, expected)
    assert reader.stats.missing_watched == {}
    with pytest.raises(ValueError, match="read into the frames"):
        reader.watch(topics.COLOR_IMAGE.name, print)


# errors ----------------------------------------------------------------------------------
def test_errors_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such MCAP file or capture directory"):
        read_posed_frames(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="neither metadata.yaml nor .mcap"):
        read_posed_frames(tmp_path / "empty")
    (tmp_path / "notes.mcap").write_bytes(b"this is not an mcap file")
    with pytest.raises(ValueError, match="not an MCAP file"):
        read_posed_frames(tmp_path / "notes.mcap")

    b = CaptureBuilder(tmp_path, "nocolor")
    b.depth(1000 * MS, _depth_mm(0))
    b.pose(1000 * MS, _pose(0))
    with pytest.raises(ValueError, match="no /camera/color/image_raw/compressed topic"):
        read_posed_frames(b.close())

    b = CaptureBuilder(tmp_path, "noposes")
    b.color(1000 * MS, _rgb(0))
    b.depth(1000 * MS, _depth_mm(0))
    with pytest.raises(ValueError, match="no camera poses .*rag3dsg convert"):
        read_posed_frames(b.close())

    b = CaptureBuilder(tmp_path, "allunposed")
    b.color(1000 * MS, _rgb(0))
    b.depth(1000 * MS, _depth_mm(0))
    b.pose(5000 * MS, _pose(0))  # a pose, but of no frame
    with pytest.raises(ValueError, match="no frame of capture .* has a camera pose"):
        list(read_posed_frames(b.close()))

    for field, value in (("frame_stride", 0), ("max_pair_delta_s", 0.0), ("max_frames", -1), ("max_depth_m", -1.0)):
        with pytest.raises(ValueError, match=field):
            CaptureReaderConfig(**{field: value})


def test_an_unfinished_file_asks_for_recover(tmp_path):
    capture = _regular(tmp_path)
    file = next(capture.glob("*.mcap"))
    data = file.read_bytes()
    file.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="edge-agent recover"):
        read_posed_frames(file)


# the edge agent's capture of the synthetic world -----------------------------------------
@pytest.fixture(scope="module")
def agent_capture(tmp_path_factory):
    out = tmp_path_factory.mktemp("ingest")
    exact_lio = SimLioConfig(
        translation_drift_m_per_sqrt_m=0.0, yaw_drift_rad_per_sqrt_m=0.0, yaw_drift_rad_per_sqrt_rad=0.0,
        position_noise_m=0.0, rotation_noise_rad=0.0, velocity_noise_mps=0.0, angular_velocity_noise_radps=0.0,
        clock=ClockConfig.synchronised(latency_s=0.03),
    )
    run_sim(SimConfig(scene="office", seed=2, seconds=1.5, out=out / "sim", lio=exact_lio))
    config = replay_agent_config(out / "sim", out / "captures")
    config.lio_time_base = "host"
    return out / "sim", run_agent(config)


@pytest.mark.slow  # the synthetic run and the agent take about 9 s
def test_agent_capture_poses_match_the_synthetic_truth(agent_capture):
    sim, summary = agent_capture
    recording = SimRecording(sim)
    records = list(recording.frames())
    truth = recording.camera_poses()
    stats = CaptureReadStats()
    reader = CaptureReader(summary.capture_dir)
    reader.stats = stats
    instances: dict[int, np.ndarray] = {}
    reader.watch(topics.SIM_INSTANCE.name, lambda stamp, msg: instances.__setitem__(stamp, messages.depth_from_image(msg)))
    frames = list(reader)
    # Stamps in the capture are the sim's colour stamps shifted by one constant (the replay's start).
    by_stamp = {record.color_stamp_ns: record for record in records}
    shift = next(s for s in (frames[0].stamp_ns - r.color_stamp_ns for r in records)
                 if all(f.stamp_ns - s in by_stamp for f in frames))
    errors = []
    for frame in frames:
        record = by_stamp[frame.stamp_ns - shift]
        dt, dr = frame.T_map_camera.distance_to(truth[record.index])
        errors.append((dt, dr))
        assert frame.rgb.shape == (480, 640, 3) and frame.depth_m.shape == (480, 640)
        np.testing.assert_allclose(frame.depth_m, record.load_depth_mm() / 1000.0, atol=1e-6)
        if frame.stamp_ns in instances:
            np.testing.assert_array_equal(instances[frame.stamp_ns], record.load_instance())
    errors = np.array(errors)
    assert errors[:, 0].max() < 0.005 and np.degrees(errors[:, 1].max()) < 0.2
    assert len(frames) >= 0.85 * len(records)
    # Every colour frame is accounted for: yielded, unposed (the agent said so) or unpaired.
    assert stats.color_frames == len(records)
    assert stats.unposed == summary.poses["unposed"] > 0  # frames before the first odometry state
    assert stats.yielded + stats.unposed + stats.unpaired_color == stats.color_frames
    if "/sim/instance" in summary.messages_per_topic:
        assert all(f.stamp_ns in instances for f in frames) and stats.missing_watched == {}


def _capture_of_stamps(root: Path, color_ms: list[int], depth_ms: list[int]) -> Path:
    """Colour (posed) and depth frames written in stamp order; depth frame k holds 1000 + k mm."""
    b = CaptureBuilder(root)
    for t, kind, k in sorted([(t, 0, k) for k, t in enumerate(color_ms)] + [(t, 1, k) for k, t in enumerate(depth_ms)]):
        if kind == 0:
            b.color(t * MS, _rgb(0))
            b.pose(t * MS, _pose(k), log=t * MS)
        else:
            b.depth(t * MS, np.full((6, 8), 1000 + k, dtype=np.uint16))
    return b.close()


def _reader_pairs(capture: Path, color_ms: list[int]) -> list[tuple[int, int]]:
    index = {t * MS: k for k, t in enumerate(color_ms)}
    return [(index[f.stamp_ns], int(round(float(f.depth_m[0, 0]) * 1000)) - 1000) for f in read_posed_frames(capture)]


def test_a_depth_frame_nearer_to_a_later_colour_frame_still_pairs_when_that_frame_takes_another(tmp_path):
    # Depth 1101 is 23 ms from colour 1078 and 18 ms from colour 1119, but colour 1119 takes depth
    # 1123 (4 ms): so 1101 is free for 1078, as the agent pairs it.
    color, depth = [1036, 1078, 1119], [1044, 1101, 1123]
    assert _reader_pairs(_capture_of_stamps(tmp_path, color, depth), color) == [(0, 0), (1, 1), (2, 2)]


def test_the_reader_pairs_a_capture_as_the_agent_paired_it(tmp_path):
    """Random 30 Hz-ish streams with jitter, drops and an offset: the reader's pairs are the
    agent's live pairer's (edge_agent.sync.pairing), frame for frame."""
    from edge_agent.sensors.base import ColorFrame, DepthFrame
    from edge_agent.sync.pairing import ColorDepthPairer

    for seed in range(12):
        rng = np.random.default_rng(seed)
        streams = []
        for offset in (0, int(rng.integers(-30, 30))):
            stamps = np.cumsum(rng.uniform(20, 45, 40)).round().astype(int) + 1000 + offset
            streams.append(sorted({int(t) for t in stamps[rng.random(40) > 0.15]}))
        color, depth = streams
        agent = ColorDepthPairer()
        pairs = []
        for t, kind, k in sorted([(t, 0, k) for k, t in enumerate(color)] + [(t, 1, k) for k, t in enumerate(depth)]):
            if kind == 0:
                pairs += agent.push_color(ColorFrame(t * MS, t * MS, t * MS, k, None, INTRINSICS))
            else:
                pairs += agent.push_depth(DepthFrame(t * MS, t * MS, t * MS, k, None))
        pairs += agent.flush()
        expected = sorted((p.color.frame_number, p.depth.frame_number) for p in pairs)
        assert _reader_pairs(_capture_of_stamps(tmp_path / str(seed), color, depth), color) == expected, seed


def test_an_undecodable_message_a_nan_or_far_pose_and_nan_intrinsics_are_skipped_and_counted(tmp_path):
    """Issue 14 (6, 9): one undecodable message aborted the build; NaN or far-away poses and NaN
    camera_info were dropped without a count. Each is now skipped alone and counted by topic."""
    b = CaptureBuilder(tmp_path)
    for i in range(6):
        t = (1000 + 100 * i) * MS
        b.color(t, _rgb(30 * i), info=i != 3)
        if i == 3:  # NaN focal length
            info = messages.camera_info(t, frame_names.CAMERA_OPTICAL, INTRINSICS)
            info.k[0] = float("nan")
            b.put(topics.CAMERA_INFO, info, t)
        if i == 1:
            b.recorder.write(topics.DEPTH_IMAGE, b"\x00\x01\x00\x00 not a depth image", t, t)
        else:
            b.depth(t, _depth_mm(i))
        if i == 2:
            msg = messages.pose_stamped(t, frame_names.MAP, _pose(i))
            msg.pose.position.x = float("nan")
            b.put(topics.CAMERA_POSE, msg, t)
        else:
            b.pose(t, Pose.from_xyzw([1e6, 0.0, 0.0], [0, 0, 0, 1]) if i == 4 else _pose(i))
    capture = b.close()
    stats = CaptureReadStats()
    frames = list(read_posed_frames(capture, stats=stats))
    assert stats.bad_messages == {topics.DEPTH_IMAGE.name: 1, topics.CAMERA_POSE.name: 2, topics.CAMERA_INFO.name: 1}
    # Paired frames are 0, 2, 3, 4, 5 (frame 1 lost its depth), indices 0-4; 2 and 4 lost their pose.
    # Frame 3 keeps the last good intrinsics.
    assert [f.index for f in frames] == [0, 2, 4] and stats.unpaired_color == 1 and stats.unposed == 2
    assert all(np.isfinite(f.intrinsics.fx) for f in frames)


def _flip_bytes_in_a_middle_chunk(file: Path) -> tuple[int, int, int]:
    """Flip 100 bytes inside the records of the file's middle chunk: (chunks in the file, its start, end ns)."""
    from mcap.reader import make_reader

    with open(file, "rb") as stream:
        summary = make_reader(stream).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3, len(chunks)
    chunk = chunks[len(chunks) // 2]
    data = bytearray(file.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    for k in range(100):
        data[middle + k] ^= 0xFF
    file.write_bytes(bytes(data))
    return len(chunks), chunk.message_start_time, chunk.message_end_time


def test_a_chunk_with_flipped_bytes_is_skipped_named_and_the_other_chunks_are_read(tmp_path):
    """Issue 14 (7): chunk CRCs were written but never checked; damaged images were used silently."""
    recorder, plan = record_capture(tmp_path, chunk_size_bytes=64 * 1024)
    (file,) = sorted(recorder.capture_dir.glob("*.mcap"))
    intact = CaptureReadStats()
    all_frames = list(read_posed_frames(recorder.capture_dir, stats=intact))
    _, start_ns, end_ns = _flip_bytes_in_a_middle_chunk(file)
    stats = CaptureReadStats()
    frames = list(read_posed_frames(recorder.capture_dir, stats=stats))
    assert len(stats.bad_chunks) == 1 and f"{start_ns}..{end_ns}" in stats.bad_chunks[0], stats.bad_chunks
    assert "CRC" in stats.bad_chunks[0] or "crc" in stats.bad_chunks[0] or "Error" in stats.bad_chunks[0]
    # Every frame outside the damaged chunk's time range is read, and none inside it is used.
    assert 0 < len(frames) < len(all_frames)
    kept = {f.stamp_ns for f in frames}
    assert all(f.stamp_ns in kept for f in all_frames if f.stamp_ns < start_ns - 200 * MS or f.stamp_ns > end_ns + 200 * MS)
    assert stats.color_frames < intact.color_frames


def test_a_colour_image_that_decodes_to_another_size_is_skipped_and_counted(tmp_path):
    """Found by the fuzz benchmark (mcap): a damaged JPEG header that decodes to another size than
    the depth image ended the whole build with a ValueError."""
    b = CaptureBuilder(tmp_path)
    for i in range(3):
        t = (1000 + 100 * i) * MS
        b.color(t, np.zeros((12, 16, 3), np.uint8) if i == 1 else _rgb(10 * i))
        b.depth(t, _depth_mm(i))
        b.pose(t, _pose(i))
    stats = CaptureReadStats()
    frames = list(read_posed_frames(b.close(), stats=stats))
    assert [f.index for f in frames] == [0, 2] and stats.size_mismatch == 1


def test_a_capture_whose_sizes_never_agree_is_still_an_error_that_names_them(tmp_path):
    b = CaptureBuilder(tmp_path)
    for i in range(2):
        t = (1000 + 100 * i) * MS
        b.color(t, np.zeros((12, 16, 3), np.uint8))
        b.depth(t, _depth_mm(i))
        b.pose(t, _pose(i))
    with pytest.raises(ValueError, match=r"depth image is 8x6 but the colour image is 16x12 .*all 2 frames"):
        list(read_posed_frames(b.close()))

"""Issue 14 (8): recording onto a disk that really fills, a real tmpfs mounted for each test.

The agent (simulated sensors, the real pipeline) and the recorder record into a small tmpfs
until it is full: images pause at the low-water mark while IMU and odometry go on, recording
stops at the hard floor with the file finished, and an ENOSPC that comes anyway ends the run
with a footer and metadata.yaml instead of a traceback. Mounting needs root (CAP_SYS_ADMIN);
without it these tests are skipped and say so.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from edge_agent.cli import main as edge_agent
from edge_agent.run import describe_summary, run_agent
from shared.capture.recorder import McapRecorder, RecorderConfig
from shared.capture.reader import has_summary
from shared import messages, topics
from shared.sim.pipeline import SimConfig, run_sim
from tests.mcap_util import T0_NS
from tests.sim_util import replay_agent_config
from tests.tmpfs_util import tmpfs  # noqa: F401 (the fixture)

MB = 1024 * 1024


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("disk_full") / "sim"
    run_sim(SimConfig(scene="office", seed=2, seconds=2.0, out=out))
    return out


def _agent_config(sim_run: Path, out: Path, **recorder):
    config = replay_agent_config(sim_run, out, "cap")
    config.lio_time_base = "host"
    config.sim.record_ground_truth = False
    config.recorder.chunk_size_bytes = MB
    config.recorder.disk_check_interval_s = 0.0
    for name, value in recorder.items():
        setattr(config.recorder, name, value)
    return config


def _log_times(capture_dir: Path) -> dict[str, list[int]]:
    times: dict[str, list[int]] = {}
    with AnyReader([capture_dir]) as reader:
        for connection, log_time, _ in reader.messages():
            times.setdefault(connection.topic, []).append(log_time)
    return times


def _custom_data(capture_dir: Path) -> dict:
    return yaml.safe_load((capture_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"].get("custom_data", {})


def test_a_recording_into_a_tmpfs_that_fills_pauses_images_keeps_imu_and_odometry_and_info_shows_the_gap(
        sim_run, tmpfs, capsys):
    disk = tmpfs(24)  # the run records about 40 MB
    config = _agent_config(sim_run, disk, min_free_disk_bytes=12 * MB, resume_free_disk_bytes=20 * MB,
                           hard_floor_free_disk_bytes=2 * MB)
    summary = run_agent(config)
    capture = summary.capture_dir
    (file,) = sorted(capture.glob("*.mcap"))
    assert has_summary(file)  # finished with its footer
    with open(file, "rb") as stream:
        statistics = make_reader(stream).get_summary().statistics
    assert statistics.message_count == sum(summary.messages_per_topic.values())
    assert summary.recording_stopped == ""
    (pause,) = summary.image_pauses
    color, depth = topics.COLOR_IMAGE.name, topics.DEPTH_IMAGE.name
    assert pause.end_ns is None and pause.skipped == summary.skipped_low_disk and pause.skipped[color] > 10
    times = _log_times(capture)  # rosbags opens it: metadata.yaml lists the file
    assert max(times[color]) < pause.start_ns and max(times[depth]) < pause.start_ns
    imu_after = [t for t in times[topics.IMU.name] if t > pause.start_ns]
    odometry_after = [t for t in times[topics.LIO_ODOMETRY.name] if t > pause.start_ns]
    assert len(imu_after) > 50 and len(odometry_after) > 3  # they went on past the image pause
    assert topics.CAMERA_POSE_STATUS.name in times and max(times[topics.CAMERA_POSE_STATUS.name]) > pause.start_ns
    assert "rag3dsg.image_pauses" in _custom_data(capture)
    assert shutil.disk_usage(disk).free > 2 * MB

    assert edge_agent(["info", str(capture)]) == 0
    printed = capsys.readouterr().out
    line = next(line for line in printed.splitlines() if line.startswith("images paused for low disk:"))
    assert f"color {pause.skipped[color]}, depth {pause.skipped[depth]} skipped" in line
    assert ".. the end of the recording" in line
    assert f"images paused for low disk: {pause.describe()}" in describe_summary(summary)


def test_a_disk_that_really_fills_ends_the_run_with_a_footer_and_metadata_not_an_enospc_traceback(
        sim_run, tmpfs, capsys):
    """The finding: ENOSPC traceback, no footer, no metadata.yaml (thresholds off: nothing stops it before)."""
    disk = tmpfs(10)
    code = edge_agent(["run", "--sim.replay", str(sim_run), "--out", str(disk), "--recorder.capture-name", "cap",
                       "--lio-time-base", "host", "--sim.no-record-ground-truth", "--health.no-console",
                       "--recorder.chunk-size-bytes", str(MB), "--recorder.min-free-disk-bytes", "0",
                       "--recorder.resume-free-disk-bytes", "0", "--recorder.hard-floor-free-disk-bytes", "0"])
    printed = capsys.readouterr()
    assert code == 1
    assert "the recording stopped early" in printed.err and "No space left on device" in printed.err
    assert "RECORDING STOPPED EARLY" in printed.out
    capture = disk / "cap"
    (file,) = sorted(capture.glob("*.mcap"))
    assert has_summary(file)  # cut back to its last whole chunk and finished there
    assert not list(capture.glob("*.tmp"))
    times = _log_times(capture)  # metadata.yaml was written and agrees with the file
    with open(file, "rb") as stream:
        statistics = make_reader(stream).get_summary().statistics
    assert sum(len(t) for t in times.values()) == statistics.message_count > 100
    assert len(times[topics.COLOR_IMAGE.name]) > 5
    assert "No space left" in _custom_data(capture)["rag3dsg.recording_stopped"]


def _imu(i: int) -> tuple[bytes, int]:
    stamp = T0_NS + i * 5_000_000
    return messages.encode(messages.imu(stamp, "imu_link", [0, 0, 9.81], [0, 0, i * 1e-6])), stamp


DEPTH = messages.encode(messages.depth_image_16uc1(0, "cam", np.arange(120 * 160, dtype=np.uint16).reshape(120, 160)))


def _record_until_stopped(recorder: McapRecorder, limit: int = 400_000) -> dict[str, list[int]]:
    """IMU at 200 Hz and a 38 kB depth image every 4th sample until the recorder stops; log times written."""
    written: dict[str, list[int]] = {}
    for i in range(limit):
        cdr, stamp = _imu(i)
        for topic, data in [(topics.IMU, cdr)] + ([(topics.DEPTH_IMAGE, DEPTH)] if i % 4 == 0 else []):
            if recorder.write(topic, data, stamp + 1000, stamp):
                written.setdefault(topic.name, []).append(stamp + 1000)
            if recorder.stopped_reason:
                return written
    raise AssertionError("the recorder never stopped")


def test_the_recorder_pauses_images_then_stops_at_the_hard_floor_with_a_footer(tmpfs):
    disk = tmpfs(8)
    recorder = McapRecorder(RecorderConfig(output_dir=disk, capture_name="cap", chunk_size_bytes=128 * 1024,
                                           min_free_disk_bytes=5 * MB, resume_free_disk_bytes=7 * MB,
                                           hard_floor_free_disk_bytes=2 * MB, disk_check_interval_s=0.0))
    written = _record_until_stopped(recorder)
    assert "hard floor" in recorder.stopped_reason
    free_when_stopped = shutil.disk_usage(disk).free
    imu_cdr, stamp = _imu(10**6)
    assert not recorder.write(topics.IMU, imu_cdr, stamp, stamp)  # nothing more is recorded
    stats = recorder.stats()
    recorder.close()
    (pause,) = stats.image_pauses
    assert max(written[topics.DEPTH_IMAGE.name]) < pause.start_ns < max(written[topics.IMU.name])
    assert sum(stats.skipped_after_stop.values()) == 2  # the write that met the floor, and the one after
    assert free_when_stopped >= MB  # stopped before the disk was full, with room to spare
    (file,) = sorted((disk / "cap").glob("*.mcap"))
    assert has_summary(file)
    assert _log_times(disk / "cap") == written  # every accepted message is in the file, nothing else
    assert "hard floor" in _custom_data(disk / "cap")["rag3dsg.recording_stopped"]


def test_an_enospc_in_a_burst_keeps_every_whole_chunk_and_finishes_the_file(tmpfs):
    disk = tmpfs(4)
    recorder = McapRecorder(RecorderConfig(output_dir=disk, capture_name="cap", chunk_size_bytes=256 * 1024,
                                           min_free_disk_bytes=0, resume_free_disk_bytes=0,
                                           hard_floor_free_disk_bytes=0))
    written = _record_until_stopped(recorder)  # write() never raises
    assert "No space left on device" in recorder.stopped_reason
    stats = recorder.stats()
    recorder.close()
    (file,) = sorted((disk / "cap").glob("*.mcap"))
    assert has_summary(file)
    kept = _log_times(disk / "cap")
    on_disk = sum(len(t) for t in kept.values())
    assert on_disk == stats.messages_in_closed_chunks == sum(stats.messages_per_topic.values())
    # what is kept is what was written, in order, up to the chunk that did not fit (less than one chunk lost)
    for name, times in kept.items():
        assert times == written[name][: len(times)]
    assert 0 < sum(len(t) for t in written.values()) - on_disk < 256 * 1024 // 300


def test_close_on_a_full_disk_finishes_what_is_there(tmpfs):
    """The open chunk is written only at close() and does not fit: close() does not raise either."""
    disk = tmpfs(2)
    recorder = McapRecorder(RecorderConfig(output_dir=disk, capture_name="cap", chunk_size_bytes=16 * MB,
                                           fsync_interval_s=3600.0, min_free_disk_bytes=0,
                                           resume_free_disk_bytes=0, hard_floor_free_disk_bytes=0))
    for i in range(80):  # 3 MB, all in the open chunk
        cdr, stamp = _imu(i)
        assert recorder.write(topics.DEPTH_IMAGE, DEPTH, stamp, stamp)
    recorder.close()
    assert "No space left on device" in recorder.stopped_reason
    (file,) = sorted((disk / "cap").glob("*.mcap"))
    assert has_summary(file)  # an empty but valid file: nothing of it had reached the disk
    with open(file, "rb") as stream:
        assert make_reader(stream).get_summary().statistics.message_count == 0
    assert (disk / "cap" / "metadata.yaml").exists()


def test_images_resume_when_space_comes_back_and_info_shows_the_pause(tmpfs, capsys):
    disk = tmpfs(8)
    recorder = McapRecorder(RecorderConfig(output_dir=disk, capture_name="cap", chunk_size_bytes=64 * 1024,
                                           min_free_disk_bytes=3 * MB, resume_free_disk_bytes=5 * MB,
                                           hard_floor_free_disk_bytes=1 * MB, disk_check_interval_s=0.0))
    filler = disk / "filler"
    for i in range(600):  # 3 s
        if i == 100:
            filler.write_bytes(b"\0" * (int(5.5 * MB)))  # another process takes the disk ...
        if i == 300:
            filler.unlink()  # ... and gives it back
        cdr, stamp = _imu(i)
        recorder.write(topics.IMU, cdr, stamp, stamp)
        if i % 6 == 0:
            recorder.write(topics.DEPTH_IMAGE, DEPTH, stamp, stamp)
    recorder.close()
    (pause,) = recorder.stats().image_pauses
    assert pause.start_ns == T0_NS + 100 * 5_000_000 and pause.end_ns == T0_NS + 300 * 5_000_000
    assert pause.skipped == {topics.DEPTH_IMAGE.name: 33}  # i = 102, 108, ..., 294
    assert edge_agent(["info", str(disk / "cap")]) == 0
    printed = capsys.readouterr().out
    assert "images paused for low disk: 2023-11-14T22:13:20.500000000Z .. 2023-11-14T22:13:21.500000000Z " \
           "(1.000 s; depth 33 skipped)" in printed
    assert f"{topics.DEPTH_IMAGE.name}: 1.020 s after" in printed  # and the gap it left in the images

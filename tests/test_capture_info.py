"""capture_info() reports counts, rates, gaps and pose coverage of a capture exactly."""

from __future__ import annotations

import shutil

import pytest

from shared.capture.info import capture_info, format_capture_info
from shared.capture.recorder import McapRecorder, RecorderConfig
from shared import topics
from tests.mcap_util import CapturePlan, planned_messages, record_capture


def test_counts_rates_and_types(tmp_path):
    _, plan = record_capture(tmp_path)
    info = capture_info(tmp_path / "cap")
    assert {t.name: t.count for t in info.topics} == plan.counts
    assert info.message_count == sum(plan.counts.values())
    imu = info.topic(topics.IMU.name)
    assert imu.msgtype == "sensor_msgs/msg/Imu"
    assert imu.rate_hz == pytest.approx(200.0, rel=1e-9)  # 400 samples, 5 ms apart, constant latency
    assert info.topic(topics.LIO_ODOMETRY.name).rate_hz == pytest.approx(10.0, rel=1e-9)
    assert info.topic(topics.COLOR_IMAGE.name).rate_hz == pytest.approx(15.0, rel=1e-6)  # 1/15 s rounded to ns
    assert imu.gaps == [] and imu.largest_gap_ns == 5_000_000
    assert info.topic(topics.TF_STATIC.name).count == 1 and info.topic(topics.TF_STATIC.name).rate_hz == 0.0


def test_an_inserted_imu_gap_is_found(tmp_path):
    record_capture(tmp_path, CapturePlan(imu_gap_s=(0.5, 0.8)))
    info = capture_info(tmp_path / "cap")
    imu = info.topic(topics.IMU.name)
    # last sample before the gap is stamped 0.495 s, the first after it 0.800 s
    assert len(imu.gaps) == 1 and imu.gaps[0].duration_ns == 305_000_000 == imu.largest_gap_ns
    assert imu.gap_threshold_ns == 15_000_000  # 3 x the 5 ms median interval
    assert all(not t.gaps for t in info.topics if t.name != topics.IMU.name)
    wide = capture_info(tmp_path / "cap", gap_threshold_s=0.4)
    assert wide.topic(topics.IMU.name).gaps == []


def test_pose_coverage_and_status_levels_are_exact(tmp_path):
    _, plan = record_capture(tmp_path, CapturePlan(unposed_every=4, warn_every=3))
    coverage = capture_info(tmp_path / "cap").pose_coverage
    assert coverage.color_frames == 30
    assert coverage.posed_frames == len(plan.posed_stamps) == 30 - 30 // 4
    assert coverage.fraction == pytest.approx((30 - 7) / 30)
    assert coverage.status_counts == plan.status_levels
    assert coverage.status_counts["ERROR"] == 7


def test_a_single_file_and_a_split_capture_give_the_same_counts(tmp_path):
    recorder, plan = record_capture(tmp_path, split_size_bytes=300_000, chunk_size_bytes=40_000)
    whole = capture_info(tmp_path / "cap")
    assert len(whole.files) == len(recorder.stats().files) >= 3
    assert {t.name: t.count for t in whole.topics} == plan.counts
    first = capture_info(recorder.stats().files[0])
    assert 0 < first.message_count < whole.message_count


def test_format_is_a_readable_table(tmp_path):
    record_capture(tmp_path, CapturePlan(imu_gap_s=(0.5, 0.8)))
    text = format_capture_info(capture_info(tmp_path / "cap"))
    imu_row = next(line for line in text.splitlines() if line.startswith("/imu/data"))
    assert "sensor_msgs/msg/Imu" in imu_row and " 340 " in f" {imu_row} "
    assert "/imu/data: 0.305 s after" in text
    assert "pose coverage: 24 of 30 colour frames (80.0 %)" in text
    assert "pose status: OK" in text and "ERROR 6" in text


def test_unfinished_file_points_to_recover(tmp_path):
    record_capture(tmp_path, CapturePlan(seconds=0.3))
    path = tmp_path / "cap" / "cap_0.mcap"
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(ValueError, match="recover"):
        capture_info(path)
    with pytest.raises(ValueError, match="gap_threshold_s"):
        capture_info(tmp_path / "cap", gap_threshold_s=0)


@pytest.mark.parametrize("garbage", ["{{{ not: yaml: [", "- 1\n- 2\n", "rosbag2_bagfile_information: 7\n"])
def test_a_garbage_metadata_yaml_is_named_and_the_mcap_files_are_still_read(tmp_path, garbage, caplog):
    """Issue 14 (6): a garbage metadata.yaml gave a TypeError traceback in info and build."""
    from backend.ingest.capture_reader import CaptureReadStats, read_posed_frames

    recorder, plan = record_capture(tmp_path)
    before = capture_info(recorder.capture_dir)
    (recorder.capture_dir / "metadata.yaml").write_text(garbage)
    after = capture_info(recorder.capture_dir)
    assert [(t.name, t.count) for t in after.topics] == [(t.name, t.count) for t in before.topics]
    assert "metadata.yaml" in caplog.text and "reading the directory's .mcap files instead" in caplog.text
    stats = CaptureReadStats()
    assert len(list(read_posed_frames(recorder.capture_dir, stats=stats))) == len(plan.posed_stamps)


def test_info_names_a_damaged_chunk_and_counts_only_the_intact_messages(tmp_path):
    """Issue 14 (7): after flipped bytes `info` called the file fine and counted the damaged messages."""
    from tests.test_ingest_capture import _flip_bytes_in_a_middle_chunk

    recorder, plan = record_capture(tmp_path, chunk_size_bytes=64 * 1024)
    (file,) = sorted(recorder.capture_dir.glob("*.mcap"))
    _, start_ns, end_ns = _flip_bytes_in_a_middle_chunk(file)
    info = capture_info(recorder.capture_dir)
    assert len(info.bad_chunks) == 1 and (info.bad_chunks[0].start_ns, info.bad_chunks[0].end_ns) == (start_ns, end_ns)
    assert 0 < info.message_count < sum(plan.counts.values())
    assert "DAMAGED" in format_capture_info(info) and f"{start_ns}..{end_ns}" in format_capture_info(info)
    # The message indexes after the chunk name what it held: exactly the messages info no longer counts.
    (bad,) = info.bad_chunks
    assert bad.topics and bad.messages == sum(plan.counts.values()) - info.message_count
    assert all(f"{n} {topic}" in format_capture_info(info) for topic, n in bad.topics)


def test_info_shows_the_images_paused_for_low_disk(tmp_path, caplog):
    """Issue 14 (8): while images were paused for low disk `info` showed no gap."""
    free = shutil.disk_usage(tmp_path).free
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap", min_free_disk_bytes=free * 2,
                                           resume_free_disk_bytes=free * 2, hard_floor_free_disk_bytes=0))
    plan = CapturePlan(seconds=0.5)
    planned = planned_messages(plan)
    for log_time, topic, cdr, stamp in planned:
        recorder.write(topic, cdr, log_time, stamp)
    recorder.close()
    info = capture_info(recorder.capture_dir)
    (pause,) = info.image_pauses
    assert pause.start_ns == planned[0][0] and pause.end_ns is None  # paused from the first message on
    assert pause.skipped == {n: c for n, c in plan.counts.items() if topics.topic_by_name(n).droppable}
    assert info.recording_stopped == ""
    text = format_capture_info(info)
    color, depth = plan.counts[topics.COLOR_IMAGE.name], plan.counts[topics.DEPTH_IMAGE.name]
    assert (f"images paused for low disk: {pause.describe()}" in text
            and f"(color {color}, depth {depth} skipped)" in text and "the end of the recording" in text)
    assert capture_info(recorder.stats().files[0]).image_pauses == []  # a lone .mcap has no metadata.yaml
    metadata = recorder.capture_dir / "metadata.yaml"
    metadata.write_text(metadata.read_text().replace('"start_ns"', '"begins"'))  # a damaged entry: named, not fatal
    assert capture_info(recorder.capture_dir).image_pauses == [] and "rag3dsg.image_pauses" in caplog.text


def test_a_log_time_past_2_63_is_reported_not_an_overflow(tmp_path):
    """Found by the fuzz benchmark (mcap, seed 0, case 83211): one flipped bit in a log time, behind a
    recomputed chunk CRC, made `info` raise OverflowError (log times went through int64)."""
    from mcap.writer import Writer

    from shared import messages
    from shared.capture.layout import capture_file_name

    path = tmp_path / capture_file_name("cap", 0)
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema(topics.IMU.msgtype, "ros2msg", b"")
        channel = writer.register_channel(topics.IMU.name, "cdr", schema)
        cdr = messages.encode(messages.imu(1, "imu_link", [0, 0, 9.81], [0, 0, 0]))
        for log_time in (1_000, 2_000, 2**63 + 5):
            writer.add_message(channel, log_time=log_time, data=cdr, publish_time=log_time)
        writer.finish()
    info = capture_info(path)
    (imu,) = info.topics
    assert imu.count == 3 and imu.last_ns == 2**63 + 5 and info.end_ns == 2**63 + 5
    assert "messages: 3" in format_capture_info(info)

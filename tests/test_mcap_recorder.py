"""McapRecorder writes rosbag2 captures that rosbags, the mcap library and Rerun's MCAP loader read."""

from __future__ import annotations

import collections
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from shared.capture.recorder import McapRecorder, RecorderClosedError, RecorderConfig
from shared import messages, topics
from tests.mcap_util import INTRINSICS, T0_NS, CapturePlan, planned_messages, record_capture


def rosbags_counts(capture_dir: Path) -> tuple[dict[str, int], dict[str, str], int]:
    """Per-topic counts from metadata, types, and the number of messages that decode."""
    decoded = 0
    with AnyReader([capture_dir]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            decoded += 1
    return counts, types, decoded


def test_capture_opens_with_rosbags_with_exact_counts(tmp_path):
    recorder, plan = record_capture(tmp_path)
    counts, types, decoded = rosbags_counts(tmp_path / "cap")
    assert counts == plan.counts
    assert types == {name: topics.topic_by_name(name).msgtype for name in plan.counts}
    assert decoded == sum(plan.counts.values()) == recorder.stats().message_count
    with AnyReader([tmp_path / "cap"]) as reader:
        depth = [c for c in reader.connections if c.topic == topics.DEPTH_IMAGE.name]
        first = next(iter(reader.messages(connections=depth)))
        image = reader.deserialize(first[2], first[0].msgtype)
        assert image.encoding == "16UC1" and messages.depth_from_image(image)[0, 0] == 1000
        info = [c for c in reader.connections if c.topic == topics.CAMERA_INFO.name]
        k = messages.intrinsics_from_camera_info(reader.deserialize(next(iter(reader.messages(connections=info)))[2],
                                                                    topics.CAMERA_INFO.msgtype))
        assert (k.fx, k.cx) == (INTRINSICS.fx, INTRINSICS.cx)
    metadata = yaml.safe_load((tmp_path / "cap" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["storage_identifier"] == "mcap" and metadata["relative_file_paths"] == ["cap_0.mcap"]
    planned = planned_messages(CapturePlan())
    assert metadata["starting_time"]["nanoseconds_since_epoch"] == planned[0][0]
    assert metadata["duration"]["nanoseconds"] == planned[-1][0] - planned[0][0]
    assert metadata["files"][0]["message_count"] == metadata["message_count"] == len(planned)


def test_every_file_is_a_valid_ros2_mcap_with_qos_and_sequences(tmp_path):
    _, plan = record_capture(tmp_path)
    with open(tmp_path / "cap" / "cap_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(plan.counts.values())
        assert {s.name for s in summary.schemas.values()} == {topics.topic_by_name(n).msgtype for n in plan.counts}
        assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
        schema_text = {s.name: s.data.decode() for s in summary.schemas.values()}
        assert schema_text["sensor_msgs/msg/Imu"] == messages.message_definition("sensor_msgs/msg/Imu")
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            topic = topics.topic_by_name(channel.topic)
            (qos,) = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert qos["reliability"] == (2 if topic.droppable else 1)  # BEST_EFFORT / RELIABLE
            assert qos["durability"] == (1 if topic is topics.TF_STATIC else 2)  # TRANSIENT_LOCAL / VOLATILE
        sequences = collections.defaultdict(list)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            sequences[channel.topic].append(message.sequence)
            stamp = messages.stamp_ns(messages.decode(message.data, topics.topic_by_name(channel.topic).msgtype)) \
                if channel.topic not in ("/tf", "/tf_static") else message.publish_time
            assert message.publish_time == stamp and message.log_time > message.publish_time
        assert {t: sorted(s) for t, s in sequences.items()} == {t: list(range(n)) for t, n in plan.counts.items()}


def _rerun_rows(chunks) -> dict[tuple[str, str], int]:
    """(entity, component) -> rows holding a value, over the non-static chunks Rerun produced."""
    rows: dict[tuple[str, str], int] = collections.Counter()
    for chunk in chunks:
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for column in batch.schema:
            component = (column.metadata or {}).get(b"rerun:component")
            if component:
                values = batch.column(column.name)
                rows[(chunk.entity_path, component.decode())] += len(values) - values.null_count
    return rows


def _expected_rerun_rows(plan: CapturePlan) -> dict[tuple[str, str], int]:
    return {
        (topics.DEPTH_IMAGE.name, "DepthImage:buffer"): plan.counts[topics.DEPTH_IMAGE.name],
        (topics.COLOR_IMAGE.name, "EncodedImage:blob"): plan.counts[topics.COLOR_IMAGE.name],
        (topics.CAMERA_INFO.name, "Pinhole:image_from_camera"): plan.counts[topics.CAMERA_INFO.name],
        (topics.CAMERA_POSE.name, "InstancePoses3D:translations"): len(plan.posed_stamps),
        (topics.TF.name, "Transform3D:translation"): 2 * plan.counts[topics.TF.name],  # two transforms per message
        (topics.TF_STATIC.name, "Transform3D:translation"): 2,
    }


def test_rerun_python_mcap_loader_reads_depth_pinhole_images_and_transforms(tmp_path):
    rerun_chunk = pytest.importorskip("rerun.chunk")
    _, plan = record_capture(tmp_path)
    rows = _rerun_rows(rerun_chunk.McapReader(tmp_path / "cap" / "cap_0.mcap").stream().to_chunks())
    for key, expected in _expected_rerun_rows(plan).items():
        assert rows.get(key) == expected, key


def test_rerun_cli_mcap_convert_gives_an_rrd_with_the_same_entities(tmp_path):
    rerun_chunk = pytest.importorskip("rerun.chunk")
    executable = shutil.which("rerun", path=str(Path(sys.executable).parent))
    if executable is None:
        pytest.skip("the rerun executable of rerun-sdk is not installed beside this Python")
    _, plan = record_capture(tmp_path)
    rrd = tmp_path / "capture.rrd"
    subprocess.run([executable, "mcap", "convert", str(tmp_path / "cap" / "cap_0.mcap"), "-o", str(rrd)],
                   check=True, capture_output=True, timeout=120)
    rows = _rerun_rows(rerun_chunk.RrdReader(rrd).store().stream().to_chunks())
    for key, expected in _expected_rerun_rows(plan).items():
        assert rows.get(key) == expected, key


def test_split_by_size_lists_every_file_and_counts_add_up(tmp_path):
    recorder, plan = record_capture(tmp_path, split_size_bytes=300_000, chunk_size_bytes=50_000)
    files = recorder.stats().files
    assert len(files) >= 3
    metadata = yaml.safe_load((tmp_path / "cap" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["relative_file_paths"] == [f"cap_{i}.mcap" for i in range(len(files))]
    assert sum(f["message_count"] for f in metadata["files"]) == metadata["message_count"] == sum(plan.counts.values())
    per_file = []
    for path in files:
        with open(path, "rb") as stream:
            per_file.append(make_reader(stream).get_summary().statistics.message_count)
    assert per_file == [f["message_count"] for f in metadata["files"]]
    assert all(path.stat().st_size < 300_000 + 400_000 for path in files)  # split threshold + one chunk + summary
    counts, _, decoded = rosbags_counts(tmp_path / "cap")
    assert counts == plan.counts and decoded == sum(plan.counts.values())


def test_split_by_duration(tmp_path):
    recorder, plan = record_capture(tmp_path, split_duration_s=0.5)
    metadata = yaml.safe_load((tmp_path / "cap" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    # log times run from 1 ms to 1.997 s with a message at least every 5 ms: files start near 0, 0.5, 1.0, 1.5 s
    assert len(metadata["files"]) == len(recorder.stats().files) == 4
    starts = [f["starting_time"]["nanoseconds_since_epoch"] for f in metadata["files"]]
    assert all(0.5e9 <= b - a < 0.51e9 for a, b in zip(starts, starts[1:]))
    assert all(f["duration"]["nanoseconds"] < 500_000_000 for f in metadata["files"])
    assert rosbags_counts(tmp_path / "cap")[0] == plan.counts


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_compressed_chunks_read_back(tmp_path, compression):
    _, plan = record_capture(tmp_path, compression=compression)
    assert rosbags_counts(tmp_path / "cap")[0] == plan.counts


def test_low_disk_pauses_images_but_keeps_imu_odometry_and_poses(tmp_path):
    free = shutil.disk_usage(tmp_path).free
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap", min_free_disk_bytes=free * 2,
                                           resume_free_disk_bytes=free * 2, hard_floor_free_disk_bytes=0))
    plan = CapturePlan(seconds=0.5)
    written = collections.Counter()
    for log_time, topic, cdr, stamp in planned_messages(plan):
        if recorder.write(topic, cdr, log_time, stamp):
            written[topic.name] += 1
    stats = recorder.stats()
    recorder.close()
    droppable = {t.name for t in topics.ALL_TOPICS if t.droppable}
    assert stats.disk_low and stats.skipped_low_disk == {n: c for n, c in plan.counts.items() if n in droppable}
    assert dict(written) == {n: c for n, c in plan.counts.items() if n not in droppable}
    assert rosbags_counts(tmp_path / "cap")[0] == dict(written)
    (pause,) = stats.image_pauses  # the pause is data: in metadata.yaml's custom_data (rosbags opened it above)
    assert pause.end_ns is None and pause.skipped == stats.skipped_low_disk and stats.stopped_reason == ""
    custom = yaml.safe_load((tmp_path / "cap" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    assert json.loads(custom["rag3dsg.image_pauses"]) == [pause.to_dict()]


def test_fsync_interval_zero_closes_a_chunk_at_every_write(tmp_path):
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap", fsync_interval_s=0.0))
    for i in range(5):
        stamp = T0_NS + i * 5_000_000
        recorder.write(topics.IMU, messages.encode(messages.imu(stamp, "imu_link", [0, 0, 9.8], [0, 0, 0])), stamp + 1, stamp)
        assert recorder.stats().messages_in_closed_chunks == i + 1
    recorder.close()
    with open(tmp_path / "cap" / "cap_0.mcap", "rb") as stream:
        assert make_reader(stream).get_summary().statistics.chunk_count == 5


def test_close_is_idempotent_and_write_after_close_raises(tmp_path):
    recorder, plan = record_capture(tmp_path, CapturePlan(seconds=0.2))
    recorder.close()
    with pytest.raises(RecorderClosedError, match="closed"):
        recorder.write(topics.IMU, b"\x00\x01\x00\x00", T0_NS, T0_NS)
    assert rosbags_counts(tmp_path / "cap")[0] == plan.counts


def test_bad_configuration_and_input_raise_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        McapRecorder(RecorderConfig(output_dir=tmp_path, compression="gzip"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="capture_name"):
        McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="a/b"))
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="x"))
    with pytest.raises(TypeError, match="Topic"):
        recorder.write("/imu/data", b"", 1, 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="log_time_ns"):
        recorder.write(topics.IMU, b"", 1.5, 1)  # type: ignore[arg-type]
    recorder.close()
    with pytest.raises(FileExistsError, match="not empty"):
        record_capture(tmp_path, CapturePlan(seconds=0.1), name="x")


def test_empty_capture_has_valid_metadata(tmp_path):
    McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="empty")).close()
    with AnyReader([tmp_path / "empty"]) as reader:
        assert reader.message_count == 0


def test_the_hard_floor_is_checked_against_the_low_water_mark(tmp_path):
    with pytest.raises(ValueError, match="hard_floor_free_disk_bytes .* below min_free_disk_bytes"):
        RecorderConfig(min_free_disk_bytes=100, resume_free_disk_bytes=200, hard_floor_free_disk_bytes=100)
    with pytest.raises(ValueError, match="hard_floor_free_disk_bytes must be an integer >= 0"):
        RecorderConfig(hard_floor_free_disk_bytes=-1)
    # images never paused (min_free 0) with a floor: allowed, the file is still finished before the disk is full
    RecorderConfig(min_free_disk_bytes=0, resume_free_disk_bytes=0, hard_floor_free_disk_bytes=10)
    RecorderConfig()

"""A capture's records of where it came from (shared/capture/provenance.py) through the real
recorder, metadata.yaml, `edge-agent recover` and `edge-agent info`."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import yaml

from shared.capture.disk_watch import PAUSES_KEY
from shared.capture.info import capture_info, format_capture_info
from shared.capture.provenance import ORIGIN_KEY, RECEIVED_KEY, CaptureOrigin, LostSpan, ReceivedStream
from shared.capture.recorder import McapRecorder, RecorderClosedError, RecorderConfig
from shared.capture.recover import recover
from tests.mcap_util import CapturePlan, planned_messages

REPO = Path(__file__).resolve().parents[1]

LOST = ReceivedStream("alpha", 0x1234ABCD, False, (LostSpan(20, 22, "gave up after 30 s"), LostSpan(40, 40, "robot gone")),
                      "4 messages lost")


def record(tmp_path, received: ReceivedStream | None):
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="kept", min_free_disk_bytes=0))
    for log_time_ns, topic, cdr, stamp_ns in planned_messages(CapturePlan(seconds=0.5)):
        recorder.write(topic, cdr, log_time_ns, stamp_ns)
    if received is not None:
        recorder.annotate(received.to_custom_data())
    recorder.close()
    return tmp_path / "kept"


def test_the_record_round_trips_through_metadata_yaml_and_info_prints_it(tmp_path):
    capture = record(tmp_path, LOST)
    custom = yaml.safe_load((capture / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    assert set(custom) == {RECEIVED_KEY}
    info = capture_info(capture)
    assert info.received == LOST and info.received.lost_messages == 4
    text = format_capture_info(info)
    assert ("received over the stream from robot alpha (capture 000000001234abcd): NOT COMPLETE, 4 messages lost in "
            "transit in 2 ranges (seq 20-22, seq 40-40; the stream's sequence numbers); 4 messages lost; the robot's "
            "own files are the record") in text


def test_a_complete_capture_says_complete_and_a_recorded_one_says_nothing(tmp_path):
    whole = record(tmp_path / "a", ReceivedStream("alpha", 7, True))
    assert capture_info(whole).received.describe() == "received over the stream from robot alpha (capture 0000000000000007): complete"
    own = record(tmp_path / "b", None)
    assert capture_info(own).received is None
    assert "received over the stream" not in format_capture_info(capture_info(own))


def test_recover_to_another_disk_keeps_the_record(tmp_path):
    capture = record(tmp_path, LOST)
    recover(capture, out_dir=tmp_path / "other-disk")
    assert capture_info(tmp_path / "other-disk" / "kept").received == LOST


def test_annotate_refuses_the_recorders_own_keys_and_a_closed_capture(tmp_path):
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="kept", min_free_disk_bytes=0))
    with pytest.raises(ValueError, match="recorder's own"):
        recorder.annotate({PAUSES_KEY: "[]"})
    recorder.close()
    with pytest.raises(RecorderClosedError, match="annotate it before close"):
        recorder.annotate(LOST.to_custom_data())


def test_a_malformed_record_is_left_out_with_a_warning(caplog):
    caplog.set_level(logging.WARNING)
    assert ReceivedStream.from_custom_data({RECEIVED_KEY: '{"robot": "alpha"}'}) is None
    assert RECEIVED_KEY in caplog.text and "KeyError" in caplog.text
    assert ReceivedStream.from_custom_data({}) is None


def test_the_agent_writes_its_capture_id_into_metadata_yaml_as_it_starts(tmp_path):
    """Before the first message, and so still there if the agent then dies (recover keeps it)."""
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="robot", min_free_disk_bytes=0))
    recorder.annotate(CaptureOrigin("alpha", 0xBEEF).to_custom_data())
    custom = yaml.safe_load((tmp_path / "robot" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    assert set(custom) == {ORIGIN_KEY}
    for log_time_ns, topic, cdr, stamp_ns in planned_messages(CapturePlan(seconds=0.2)):
        recorder.write(topic, cdr, log_time_ns, stamp_ns)
    recorder.close()
    info = capture_info(tmp_path / "robot")
    assert info.origin == CaptureOrigin("alpha", 0xBEEF) and info.received is None
    assert "recorded by robot alpha (capture 000000000000beef)" in format_capture_info(info)


def test_an_edge_agent_capture_names_its_robot_and_a_fresh_id_each_time(tmp_path):
    from edge_agent.config import AgentConfig
    from edge_agent.run import run_agent

    ids = []
    for name in ("one", "two"):
        config = AgentConfig()
        config.robot = "scout-7"
        config.sim.scene, config.sim.seconds = "office", 0.5
        config.recorder.output_dir, config.recorder.capture_name = tmp_path, name
        config.health.console = False
        summary = run_agent(config)
        origin = capture_info(summary.capture_dir).origin
        assert origin is not None and origin.robot == "scout-7"
        ids.append(origin.capture_id)
    assert ids[0] != ids[1]


def test_after_a_crash_the_capture_lists_its_open_file_and_recover_keeps_every_message_and_its_origin(tmp_path):
    """An agent killed mid-file (here: a process that ends with os._exit, closing nothing) leaves a
    metadata.yaml that lists every file, the one being written too, and the capture's origin. So a
    reader names the unfinished file and asks for `edge-agent recover`, instead of reading the
    finished files alone as if they were the whole capture (metadata.yaml used to list only
    those); recover then gives every message that reached the disk, and keeps the origin."""
    import subprocess
    import sys
    import textwrap

    from shared.capture.layout import capture_files
    from shared.errors import InputError
    from tests.capture_compare import messages

    script = textwrap.dedent(f"""
        import os
        from shared.capture.provenance import CaptureOrigin
        from shared.capture.recorder import McapRecorder, RecorderConfig
        from tests.mcap_util import CapturePlan, planned_messages
        recorder = McapRecorder(RecorderConfig(output_dir={str(tmp_path)!r}, capture_name="crashed", min_free_disk_bytes=0,
                                               chunk_size_bytes=16 * 1024, split_size_bytes=256 * 1024))
        recorder.annotate(CaptureOrigin("alpha", 0xC0FFEE).to_custom_data())
        planned = planned_messages(CapturePlan(seconds=2.0))
        for log_time_ns, topic, cdr, stamp_ns in planned:
            recorder.write(topic, cdr, log_time_ns, stamp_ns)
        recorder.sync()
        print(len(planned), recorder.stats().messages_in_closed_chunks, flush=True)
        os._exit(0)  # no close: no footer, no final metadata.yaml
    """)
    done = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    written, on_disk = map(int, done.stdout.split())
    assert on_disk == written  # synced: every message is in a chunk on disk
    capture = tmp_path / "crashed"
    files = capture_files(capture)
    assert len(files) >= 2 and files == sorted(capture.glob("crashed_*.mcap"), key=lambda p: int(p.stem.split("_")[1]))
    with pytest.raises(InputError, match=rf"{files[-1].name} has no MCAP summary .*run `edge-agent recover"):
        capture_info(capture)
    recover(capture)
    assert capture_info(capture).origin == CaptureOrigin("alpha", 0xC0FFEE)
    assert len(messages(capture)) == written

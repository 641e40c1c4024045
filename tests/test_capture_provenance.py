"""A capture's records of where it came from (shared/capture/provenance.py) through the real
recorder, metadata.yaml, `edge-agent recover` and `edge-agent info`."""

from __future__ import annotations

import logging

import pytest
import yaml

from shared.capture.disk_watch import PAUSES_KEY
from shared.capture.info import capture_info, format_capture_info
from shared.capture.provenance import ORIGIN_KEY, RECEIVED_KEY, CaptureOrigin, LostSpan, ReceivedStream
from shared.capture.recorder import McapRecorder, RecorderClosedError, RecorderConfig
from shared.capture.recover import recover
from tests.mcap_util import CapturePlan, planned_messages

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

"""One validation protocol: a config checks its values when it is built (`__post_init__`, raising
shared/errors.py ConfigError), and none has a validate() that a caller must remember."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.test_config_docs import config_classes

from shared.errors import ConfigError, UserError

def test_no_config_has_a_validate_method():
    with_validate = sorted(f"{cls.__module__}.{cls.__name__}" for cls in config_classes() if hasattr(cls, "validate"))
    assert with_validate == [], with_validate


def _cases():
    from backend.ingest.converters import ConvertCommandConfig, ConvertConfig
    from backend.ingest.live_config import LiveSourceConfig
    from backend.llm.client import ChatClientConfig
    from edge_agent.cli import InfoConfig, RecoverConfig, TopicsConfig
    from edge_agent.config import AgentConfig, HealthConfig, QueueConfig, SimSourceConfig
    from edge_agent.sensors.ch110_serial import Ch110Config
    from edge_agent.sensors.realsense import RealSenseConfig
    from edge_agent.sinks.backfill import BackfillConfig
    from edge_agent.sinks.zenoh_publisher import StreamConfig
    from edge_agent.sync.clock import ClockAlignConfig
    from edge_agent.sync.pairing import PairingConfig
    from edge_agent.sync.poses import PoseConfig
    from shared.capture.recorder import RecorderConfig

    convert = {"format": "tum", "src": Path("seq"), "out": Path("cap")}
    return [
        (ConvertConfig, {"frame_stride": 0}, "frame_stride must be >= 1"),
        (ConvertConfig, {"up": "sideways"}, "up must be one of"),
        (ConvertConfig, {"intrinsics": (0.0, 1.0, 2.0, 3.0)}, "intrinsics"),
        (ConvertCommandConfig, {**convert, "format": "kitti"}, "unknown dataset format 'kitti'"),
        (ConvertCommandConfig, {**convert, "jpeg_quality": 0}, "jpeg_quality"),
        (LiveSourceConfig, {"robot": "a/b"}, "robot name"),
        (LiveSourceConfig, {"reorder_window_s": -1.0}, "reorder_window_s"),
        (LiveSourceConfig, {"backfill_batch_messages": 0}, "backfill_batch_messages"),
        (ChatClientConfig, {"model": ""}, "model"),
        (InfoConfig, {"path": Path("cap"), "gap_threshold_s": 0.0}, "gap_threshold_s"),
        (RecoverConfig, {"path": Path("cap"), "output": Path("a.mcap"), "out": Path("b")}, "not both"),
        (TopicsConfig, {"robot": "robot*"}, "robot name"),
        (AgentConfig, {"jpeg_quality": 101}, "jpeg_quality"),
        (AgentConfig, {"robot": ""}, "robot name"),
        (QueueConfig, {"image_capacity": 1}, "image_capacity"),
        (HealthConfig, {"interval_s": 0.0}, "interval_s"),
        (SimSourceConfig, {"scene": "garage"}, "unknown scene 'garage'"),
        (SimSourceConfig, {"seconds": 0.0}, "seconds"),
        (Ch110Config, {"baud": 0}, "baud"),
        (RealSenseConfig, {"color_fps": 0}, "color_fps"),
        (BackfillConfig, {"max_query_messages": 0}, "max_query_messages"),
        (StreamConfig, {"image_priority": "urgent"}, "image_priority must be one of"),
        (StreamConfig, {"connect_retry_s": -1.0}, "connect_retry_s"),
        (ClockAlignConfig, {"window_s": 0.0}, "window_s"),
        (PairingConfig, {"max_buffered": 0}, "max_buffered"),
        (PoseConfig, {"max_pending": 0}, "max_pending"),
        (RecorderConfig, {"compression": "gzip"}, "compression"),
        (RecorderConfig, {"min_free_disk_bytes": 100, "resume_free_disk_bytes": 200, "hard_floor_free_disk_bytes": 100},
         "below min_free_disk_bytes"),
    ]


@pytest.mark.parametrize("case", range(len(_cases())), ids=lambda i: f"{_cases()[i][0].__name__}-{_cases()[i][2]}")
def test_a_bad_value_is_refused_when_the_config_is_built(case):
    cls, values, message = _cases()[case]
    with pytest.raises(ConfigError, match=message) as error:
        cls(**values)
    assert isinstance(error.value, UserError)


def test_a_good_config_is_built_without_complaint():
    from backend.ingest.converters import ConvertCommandConfig
    from backend.ingest.live_config import LiveSourceConfig
    from edge_agent.config import AgentConfig

    AgentConfig()
    LiveSourceConfig(robot="scout7", key_file="/nowhere/stream.key")  # the key is read when the source starts
    ConvertCommandConfig(format="7scenes", src=Path("seq"), out=Path("cap"), up="-y", intrinsics=(1.0, 1.0, 0.0, 0.0))

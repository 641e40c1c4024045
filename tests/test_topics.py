"""shared.topics: the topic table and Zenoh keys."""

from __future__ import annotations

import pytest

from shared import topics
from shared.messages import TYPESTORE
from shared.topics import (
    ALL_TOPICS,
    Topic,
    parse_zenoh_key,
    robot_key_expr,
    topic_by_name,
    validate_robot_name,
    zenoh_key,
)


def test_design_table():
    expected = {
        "/camera/color/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", "droppable"),
        "/camera/aligned_depth_to_color/image_raw": ("sensor_msgs/msg/Image", "droppable"),
        "/camera/color/camera_info": ("sensor_msgs/msg/CameraInfo", "reliable"),
        "/imu/data": ("sensor_msgs/msg/Imu", "reliable"),
        "/lio/odometry": ("nav_msgs/msg/Odometry", "reliable"),
        "/camera/pose": ("geometry_msgs/msg/PoseStamped", "reliable"),
        "/camera/pose_status": ("diagnostic_msgs/msg/DiagnosticArray", "reliable"),
        "/sim/instance": ("sensor_msgs/msg/Image", "droppable"),
        "/tf": ("tf2_msgs/msg/TFMessage", "reliable"),
        "/tf_static": ("tf2_msgs/msg/TFMessage", "reliable"),
        "/chassis/odom": ("nav_msgs/msg/Odometry", "reliable"),
        "/chassis/battery": ("sensor_msgs/msg/BatteryState", "reliable"),
        "/chassis/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", "reliable"),
        "/cmd_vel": ("geometry_msgs/msg/TwistStamped", "reliable"),
        "/agent/health": ("diagnostic_msgs/msg/DiagnosticArray", "reliable"),
    }
    assert {t.name: (t.msgtype, t.delivery) for t in ALL_TOPICS} == expected
    assert topics.COLOR_IMAGE.droppable and not topics.IMU.droppable
    for topic in ALL_TOPICS:
        assert topic.msgtype in TYPESTORE.types, topic
        assert topic.description


def test_topic_by_name():
    assert topic_by_name("/imu/data") is topics.IMU
    with pytest.raises(KeyError, match=r"unknown topic '/imu'.*/imu/data"):
        topic_by_name("/imu")


def test_topic_validation():
    with pytest.raises(ValueError, match="delivery"):
        Topic("/a", "std_msgs/msg/String", "best_effort", "")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="topic name"):
        Topic("a/b", "std_msgs/msg/String", "reliable", "")
    with pytest.raises(ValueError, match="message type"):
        Topic("/a", "std_msgs/String", "reliable", "")


def test_zenoh_keys_round_trip():
    key = zenoh_key("scout-01", topics.COLOR_IMAGE)
    assert key == "rag3dsg/scout-01/camera/color/image_raw/compressed"
    assert zenoh_key("scout-01", "/imu/data") == "rag3dsg/scout-01/imu/data"
    for topic in ALL_TOPICS:
        assert parse_zenoh_key(zenoh_key("r1", topic)) == ("r1", topic.name)
    assert robot_key_expr("r1") == "rag3dsg/r1/**"
    assert robot_key_expr() == "rag3dsg/*/**"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$a", "a?", "a#b", "a b", "a\tb"])
def test_bad_robot_names(bad):
    with pytest.raises(ValueError, match="robot name"):
        validate_robot_name(bad)
    with pytest.raises(ValueError, match="robot name"):
        zenoh_key(bad, topics.IMU)


def test_cmd_vel_streams_under_its_own_key_and_leaves_the_operators_key_alone():
    # rag3dsg/<robot>/cmd_vel carries the operator's Twists (shared/teleop.py); the applied commands
    # the agent records go out on another key and map back to /cmd_vel on the backend.
    assert zenoh_key("r1", topics.CMD_VEL) == "rag3dsg/r1/chassis/cmd_vel_applied"
    assert parse_zenoh_key("rag3dsg/r1/chassis/cmd_vel_applied") == ("r1", "/cmd_vel")
    assert zenoh_key("r1", "/cmd_vel") == "rag3dsg/r1/cmd_vel"
    with pytest.raises(ValueError, match="not part of the robot's stream"):
        parse_zenoh_key("rag3dsg/r1/cmd_vel")
    assert {zenoh_key("r1", t) for t in ALL_TOPICS}.isdisjoint({"rag3dsg/r1/cmd_vel"})
    with pytest.raises(ValueError, match="zenoh_name"):
        Topic("/a", "std_msgs/msg/String", "reliable", "", zenoh_name="b")


@pytest.mark.parametrize("bad", ["other/r1/imu/data", "rag3dsg/r1", "rag3dsg/r1/", "rag3dsg//imu", "rag3dsg/r*/imu"])
def test_parse_bad_keys(bad):
    with pytest.raises(ValueError):
        parse_zenoh_key(bad)

"""shared.messages: CDR round trips, and a cross-check against mcap_ros2's independent CDR code."""

from __future__ import annotations

import dataclasses
import io
import types

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from shared import messages as m
from shared import topics
from shared.camera import CameraIntrinsics
from shared.se3 import Pose

SQRT_HALF = np.sqrt(0.5)
STAMP = 1_700_000_000_123_456_789
POSE = Pose(Rotation.from_euler("z", 90, degrees=True), [1.5, -2.0, 0.25])  # q_xyzw = (0, 0, s, s)


def depth_2x3() -> np.ndarray:
    return np.array([[0, 1, 65535], [1000, 4660, 258]], dtype=np.uint16)


def example_messages() -> dict[str, object]:
    """One message per topic of the DESIGN table, with non-trivial values in every field."""
    intrinsics = CameraIntrinsics(width=4, height=3, fx=600.5, fy=601.25, cx=1.5, cy=1.0,
                                  distortion=[0.1, -0.2, 0.001, 0.002, 0.03])
    cov3 = np.arange(9, dtype=float).reshape(3, 3) / 10
    cov6 = np.arange(36, dtype=float) / 100
    tfs = [m.transform_stamped(STAMP, "map", "odom", POSE),
           m.transform_stamped(STAMP + 1, "odom", "base_link", Pose.from_yaw([0.1, 0.2, 0.0], -0.3))]
    return {
        topics.COLOR_IMAGE.name: m.compressed_image(STAMP, "camera_color_optical_frame", "jpeg", b"\xff\xd8\x00\x01jpeg"),
        topics.DEPTH_IMAGE.name: m.depth_image_16uc1(STAMP, "camera_color_optical_frame", depth_2x3()),
        topics.CAMERA_INFO.name: m.camera_info(STAMP, "camera_color_optical_frame", intrinsics),
        topics.IMU.name: m.imu(STAMP, "imu_link", [0.1, -0.2, 9.81], [0.01, 0.02, -0.03],
                               orientation_xyzw=POSE.quat_xyzw(), orientation_covariance=cov3,
                               angular_velocity_covariance=cov3 * 2, linear_acceleration_covariance=cov3 * 3),
        topics.LIO_ODOMETRY.name: m.odometry(STAMP, "camera_init", "body", POSE, [0.5, 0.0, 0.01], [0.0, 0.0, 0.2],
                                             pose_covariance=cov6, twist_covariance=cov6 * 2),
        topics.CAMERA_POSE.name: m.pose_stamped(STAMP, "map", POSE),
        topics.CAMERA_POSE_STATUS.name: m.diagnostic_array(STAMP, [
            m.Diagnostic("camera pose", m.DiagnosticLevel.WARN, "imu propagated", "",
                         {"method": "imu", "gap_ms": "180.0"}),
        ], frame_id="camera_color_optical_frame"),
        topics.TF.name: m.tf_message(tfs),
        topics.TF_STATIC.name: m.tf_message(tfs[:1]),
        topics.CHASSIS_ODOMETRY.name: m.odometry(-5, "odom", "base_link", POSE),
        # float32 fields: values float32 holds exactly; unknown charge and capacity are NaN (ROS's rule)
        topics.CHASSIS_BATTERY.name: m.battery_state(STAMP, "base_link", 25.5, percentage=0.875, current=-3.25,
                                                     temperature=31.5, location="scout_mini"),
        topics.CHASSIS_DIAGNOSTICS.name: m.diagnostic_array(STAMP, [
            m.Diagnostic("scout_mini: base", m.DiagnosticLevel.ERROR, "battery under-voltage failure", "socketcan:can0",
                         {"control_mode": "can", "error_code": "0x0001"}),
        ]),
        topics.CMD_VEL.name: m.twist_stamped(STAMP, "base_link", [0.5, 0.0, 0.0], [0.0, 0.0, -0.25]),
        topics.SIM_INSTANCE.name: m.depth_image_16uc1(STAMP, "camera_color_optical_frame", depth_2x3()),
        topics.AGENT_HEALTH.name: m.diagnostic_array(STAMP, [
            m.Diagnostic("edge_agent: /imu/data", m.DiagnosticLevel.WARN, "rate low", "/dev/ttyUSB0",
                         {"rate_hz": "150.2", "drops": "3"}),
            m.Diagnostic("edge_agent: disk", m.DiagnosticLevel.OK),
        ]),
    }


def plain(value):
    """Messages of either implementation as nested dicts/lists of Python scalars, bytes for uint8[]."""
    if dataclasses.is_dataclass(value):
        # rosbags declares constants and __msgtype__ as ClassVar fields: they are not message data
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not str(f.type).startswith("ClassVar")}
    if isinstance(value, types.SimpleNamespace):
        return {name: plain(getattr(value, name)) for name in type(value).__slots__}
    if isinstance(value, np.ndarray):
        return value.tobytes() if value.dtype == np.uint8 else value.tolist()
    if isinstance(value, (list, tuple)):
        return [plain(item) for item in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and value != value:
        return "NaN"  # an unknown value (BatteryState): equal to itself here, unlike NaN
    return value


def test_every_topic_has_an_example():
    assert set(example_messages()) == {t.name for t in topics.ALL_TOPICS}


@pytest.mark.parametrize("topic", topics.ALL_TOPICS, ids=lambda t: t.name)
def test_round_trip_is_exact(topic):
    msg = example_messages()[topic.name]
    assert msg.__msgtype__ == topic.msgtype
    data = m.encode(msg)
    assert isinstance(data, bytes)
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header
    decoded = m.decode(data, topic.msgtype)
    assert plain(decoded) == plain(msg)
    assert m.encode(decoded) == data


@pytest.mark.parametrize("topic", topics.ALL_TOPICS, ids=lambda t: t.name)
def test_bytes_and_schema_agree_with_mcap_ros2(topic):
    msg = example_messages()[topic.name]
    schema_text = m.message_definition(topic.msgtype)
    decoder = generate_dynamic(topic.msgtype, schema_text)[topic.msgtype]
    data = m.encode(msg)
    assert plain(decoder(data)) == plain(msg)
    # and the other way: mcap_ros2's encoder, fed the decoded values, writes our exact bytes
    encoder = serialize_dynamic(topic.msgtype, schema_text)[topic.msgtype]
    assert encoder(decoder(data)) == data


def test_mcap_file_round_trip():
    buffer = io.BytesIO()
    writer = Writer(buffer)
    writer.start()
    schema_id = writer.register_schema(topics.CAMERA_POSE.msgtype, m.SCHEMA_ENCODING,
                                       m.message_definition(topics.CAMERA_POSE.msgtype).encode())
    channel_id = writer.register_channel(topics.CAMERA_POSE.name, m.MESSAGE_ENCODING, schema_id)
    msg = example_messages()[topics.CAMERA_POSE.name]
    writer.add_message(channel_id, log_time=STAMP, publish_time=STAMP, data=m.encode(msg))
    writer.finish()
    buffer.seek(0)
    decoded = [d for _, _, _, d in make_reader(buffer, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert len(decoded) == 1 and plain(decoded[0]) == plain(msg)


def test_schema_text_names_dependencies():
    text = m.message_definition("sensor_msgs/msg/Imu")
    assert text.startswith("std_msgs/Header header\n")
    assert "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec" in text
    with pytest.raises(KeyError, match="sensor_msgs/msg/Nope"):
        m.message_definition("sensor_msgs/msg/Nope")


def test_stamps():
    msgs = example_messages()
    assert m.stamp_ns(msgs[topics.IMU.name]) == STAMP
    header = msgs[topics.IMU.name].header
    assert (header.stamp.sec, header.stamp.nanosec) == (1_700_000_000, 123_456_789)
    assert m.stamp_ns(msgs[topics.CHASSIS_ODOMETRY.name]) == -5
    assert m.stamp_ns(msgs[topics.TF.name].transforms[1]) == STAMP + 1
    with pytest.raises(TypeError, match="TFMessage has no header"):
        m.stamp_ns(msgs[topics.TF.name])


def test_quaternion_order_is_ros_xyzw():
    msgs = example_messages()
    expected_xyzw = [0.0, 0.0, SQRT_HALF, SQRT_HALF]
    pose_msg = msgs[topics.CAMERA_POSE.name]
    q = pose_msg.pose.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], expected_xyzw, atol=1e-15)
    q = msgs[topics.LIO_ODOMETRY.name].pose.pose.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], expected_xyzw, atol=1e-15)
    q = msgs[topics.TF.name].transforms[0].transform.rotation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], expected_xyzw, atol=1e-15)
    # an asymmetric rotation survives the trip, so no order swap can hide behind symmetry
    tilted = Pose(Rotation.from_euler("xyz", [10, -20, 30], degrees=True), [1, 2, 3])
    for build in (lambda p: m.pose_stamped(0, "map", p), lambda p: m.odometry(0, "odom", "base_link", p),
                  lambda p: m.transform_stamped(0, "odom", "base_link", p)):
        msg = build(tilted)
        back = m.pose_from_msg(m.decode(m.encode(msg), msg.__msgtype__))
        dt, dr = back.distance_to(tilted)
        assert dt == 0.0 and dr < 1e-12
    # the reader takes x, y, z, w from the message fields: 90 degrees about z maps +x to +y
    read = m.pose_from_msg(pose_msg)
    np.testing.assert_allclose(read.rotation.apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_array_equal(read.translation, [1.5, -2.0, 0.25])


def test_imu_fields_and_unknown_orientation():
    msg = m.decode(m.encode(m.imu(0, "imu_link", [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])), "sensor_msgs/msg/Imu")
    assert m.vector3_to_array(msg.linear_acceleration).tolist() == [1.0, 2.0, 3.0]
    assert m.vector3_to_array(msg.angular_velocity).tolist() == [4.0, 5.0, 6.0]
    assert msg.orientation_covariance[0] == -1.0 and m.imu_orientation_xyzw(msg) is None
    known = example_messages()[topics.IMU.name]
    np.testing.assert_allclose(m.imu_orientation_xyzw(known), [0, 0, SQRT_HALF, SQRT_HALF], atol=1e-15)
    assert known.angular_velocity_covariance.tolist() == (np.arange(9) / 10 * 2).tolist()
    with pytest.raises(ValueError, match="unit quaternion in x, y, z, w order"):
        m.imu(0, "imu_link", [0, 0, 9.8], [0, 0, 0], orientation_xyzw=[0, 0, 0, 2])
    with pytest.raises(ValueError, match="angular_velocity must have 3 values"):
        m.imu(0, "imu_link", [0, 0, 9.8], [0, 0])
    with pytest.raises(ValueError, match="orientation_covariance was given without an orientation"):
        m.imu(0, "imu_link", [0, 0, 9.8], [0, 0, 0], orientation_covariance=np.eye(3))


def test_depth_image_layout_and_reader():
    msg = example_messages()[topics.DEPTH_IMAGE.name]
    assert (msg.height, msg.width, msg.encoding, msg.is_bigendian, msg.step) == (2, 3, "16UC1", 0, 6)
    assert msg.data[:6].tolist() == [0, 0, 1, 0, 255, 255]  # little-endian uint16 rows
    back = m.depth_from_image(m.decode(m.encode(msg), msg.__msgtype__))
    assert back.dtype == np.uint16 and back.shape == (2, 3)
    np.testing.assert_array_equal(back, depth_2x3())
    # non-contiguous input is written row by row
    np.testing.assert_array_equal(m.depth_from_image(m.depth_image_16uc1(0, "c", depth_2x3().T)), depth_2x3().T)


def test_depth_reader_handles_padding_and_big_endian():
    depth = depth_2x3()
    padded = np.zeros((2, 8), dtype=np.uint8)
    padded[:, :6] = depth.astype(">u2").view(np.uint8).reshape(2, 6)
    msg = m.Image(header=m.header(0, "c"), height=2, width=3, encoding="16UC1", is_bigendian=1, step=8,
                  data=padded.reshape(-1))
    np.testing.assert_array_equal(m.depth_from_image(msg), depth)


@pytest.mark.parametrize("bad, match", [
    (np.zeros((2, 3), dtype=np.float32), "uint16"),
    (np.zeros((2, 3), dtype=np.int32), "uint16"),
    ([[1, 2]], "uint16"),
    (np.zeros((2, 3, 1), dtype=np.uint16), "H x W"),
    (np.zeros((0, 3), dtype=np.uint16), "H x W"),
])
def test_depth_builder_rejects_bad_arrays(bad, match):
    with pytest.raises(ValueError, match=match):
        m.depth_image_16uc1(0, "c", bad)


def test_depth_reader_rejects_bad_messages():
    good = m.depth_image_16uc1(0, "c", depth_2x3())
    with pytest.raises(ValueError, match="encoding must be 16UC1.*'32FC1'"):
        m.depth_from_image(dataclasses.replace(good, encoding="32FC1"))
    with pytest.raises(ValueError, match="has 12 bytes, expected step \\* height = 6 \\* 3 = 18"):
        m.depth_from_image(dataclasses.replace(good, height=3))
    with pytest.raises(ValueError, match="step 4 is less than 2 \\* width = 6"):
        m.depth_from_image(dataclasses.replace(good, step=4))
    with pytest.raises(TypeError, match="CompressedImage"):
        m.depth_from_image(example_messages()[topics.COLOR_IMAGE.name])


def test_camera_info_matrices_and_reader():
    msg = example_messages()[topics.CAMERA_INFO.name]
    assert msg.k.tolist() == [600.5, 0, 1.5, 0, 601.25, 1.0, 0, 0, 1]
    assert msg.p.tolist() == [600.5, 0, 1.5, 0, 0, 601.25, 1.0, 0, 0, 0, 1, 0]
    assert msg.r.tolist() == np.eye(3).reshape(9).tolist()
    assert msg.d.tolist() == [0.1, -0.2, 0.001, 0.002, 0.03]
    assert (msg.width, msg.height, msg.distortion_model) == (4, 3, "plumb_bob")
    back = m.intrinsics_from_camera_info(m.decode(m.encode(msg), msg.__msgtype__))
    assert back == CameraIntrinsics(width=4, height=3, fx=600.5, fy=601.25, cx=1.5, cy=1.0,
                                    distortion=[0.1, -0.2, 0.001, 0.002, 0.03])
    with pytest.raises(ValueError, match="uncalibrated"):
        m.intrinsics_from_camera_info(dataclasses.replace(msg, k=np.zeros(9)))


def test_odometry_twist_and_defaults():
    msg = example_messages()[topics.LIO_ODOMETRY.name]
    assert (msg.header.frame_id, msg.child_frame_id) == ("camera_init", "body")
    assert m.vector3_to_array(msg.twist.twist.linear).tolist() == [0.5, 0.0, 0.01]
    assert m.vector3_to_array(msg.twist.twist.angular).tolist() == [0.0, 0.0, 0.2]
    assert msg.pose.covariance.tolist() == (np.arange(36) / 100).tolist()
    plain_odom = example_messages()[topics.CHASSIS_ODOMETRY.name]
    assert not plain_odom.pose.covariance.any() and not plain_odom.twist.covariance.any()
    with pytest.raises(ValueError, match="pose_covariance"):
        m.odometry(0, "odom", "base_link", POSE, pose_covariance=np.eye(3))


def test_diagnostics():
    msg = m.decode(m.encode(example_messages()[topics.AGENT_HEALTH.name]), topics.AGENT_HEALTH.msgtype)
    first = msg.status[0]
    assert (first.level, first.name, first.message, first.hardware_id) == (1, "edge_agent: /imu/data", "rate low", "/dev/ttyUSB0")
    assert [(kv.key, kv.value) for kv in first.values] == [("rate_hz", "150.2"), ("drops", "3")]
    with pytest.raises(ValueError, match="values must map str to str.*'rate_hz': 150.2"):
        m.diagnostic_array(0, [m.Diagnostic("x", values={"rate_hz": 150.2})])  # type: ignore[dict-item]
    with pytest.raises(ValueError, match="7"):
        m.diagnostic_array(0, [m.Diagnostic("x", level=7)])  # type: ignore[arg-type]


def test_decode_and_encode_errors():
    with pytest.raises(ValueError, match="could not decode 3 bytes as sensor_msgs/msg/Imu"):
        m.decode(b"\x00\x01\x00", "sensor_msgs/msg/Imu")
    with pytest.raises(KeyError, match="typestore"):
        m.decode(b"", "sensor_msgs/Imu")
    with pytest.raises(TypeError, match="rosbags message"):
        m.encode({"x": 1})
    with pytest.raises(TypeError, match="seconds_to_ns"):
        m.header(1.5, "map")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="pose_from_msg"):
        m.pose_from_msg(example_messages()[topics.IMU.name])

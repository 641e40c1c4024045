"""ROS 2 messages as CDR bytes: builders from our types, readers back into them.

One format for file and wire (DESIGN.md): MCAP channels, Zenoh payloads and a ROS 2 graph all
carry the same little-endian CDR bytes. rosbags' typestore does the serialisation and also
writes the `ros2msg` schema text an MCAP file needs next to them.

Typestore choice: ROS 2 Humble, the LTS on the robot's Ubuntu 22.04 / JetPack 6 and what
zenoh-bridge-ros2dds users run. Every type in shared/topics.py has the same definition (hence
the same bytes) in Humble, Iron and Jazzy, so a newer ROS 2 reads our files unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Sequence

import numpy as np
from rosbags.typesys import Stores, get_typestore

from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from shared.timeutil import from_ros_time, to_ros_time

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
SCHEMA_ENCODING = "ros2msg"
"""MCAP schema encoding of `message_definition` text (mcap.well_known.SchemaEncoding.ROS2)."""
MESSAGE_ENCODING = "cdr"
"""MCAP message encoding of `encode` bytes (mcap.well_known.MessageEncoding.CDR)."""

_T = TYPESTORE.types
Time = _T["builtin_interfaces/msg/Time"]
Header = _T["std_msgs/msg/Header"]
Vector3 = _T["geometry_msgs/msg/Vector3"]
Point = _T["geometry_msgs/msg/Point"]
Quaternion = _T["geometry_msgs/msg/Quaternion"]
PoseMsg = _T["geometry_msgs/msg/Pose"]
PoseWithCovariance = _T["geometry_msgs/msg/PoseWithCovariance"]
Twist = _T["geometry_msgs/msg/Twist"]
TwistWithCovariance = _T["geometry_msgs/msg/TwistWithCovariance"]
PoseStamped = _T["geometry_msgs/msg/PoseStamped"]
Transform = _T["geometry_msgs/msg/Transform"]
TransformStamped = _T["geometry_msgs/msg/TransformStamped"]
TFMessage = _T["tf2_msgs/msg/TFMessage"]
CompressedImage = _T["sensor_msgs/msg/CompressedImage"]
Image = _T["sensor_msgs/msg/Image"]
CameraInfo = _T["sensor_msgs/msg/CameraInfo"]
RegionOfInterest = _T["sensor_msgs/msg/RegionOfInterest"]
Imu = _T["sensor_msgs/msg/Imu"]
Odometry = _T["nav_msgs/msg/Odometry"]
DiagnosticArray = _T["diagnostic_msgs/msg/DiagnosticArray"]
DiagnosticStatusMsg = _T["diagnostic_msgs/msg/DiagnosticStatus"]
KeyValue = _T["diagnostic_msgs/msg/KeyValue"]
TwistStamped = _T["geometry_msgs/msg/TwistStamped"]
BatteryState = _T["sensor_msgs/msg/BatteryState"]


# serialisation ------------------------------------------------------------------------
def _known_type(msgtype: str) -> None:
    if msgtype not in TYPESTORE.types:
        raise KeyError(f"message type {msgtype!r} is not in the ROS 2 Humble typestore "
                       "(expected 'package/msg/Type', e.g. 'sensor_msgs/msg/Imu')")


def encode(msg: Any) -> bytes:
    """A rosbags message object to little-endian CDR bytes (with the 4-byte encapsulation header)."""
    msgtype = getattr(msg, "__msgtype__", None)
    if msgtype is None:
        raise TypeError(f"encode() takes a rosbags message (e.g. from the builders here), got {type(msg).__name__}")
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


def decode(data: bytes | bytearray | memoryview, msgtype: str) -> Any:
    """CDR bytes to a rosbags message object of `msgtype`."""
    _known_type(msgtype)
    try:
        return TYPESTORE.deserialize_cdr(bytes(data), msgtype)
    except Exception as error:  # rosbags raises struct/index/assertion errors on bad bytes
        raise ValueError(f"could not decode {len(data)} bytes as {msgtype}: {error!r}") from error


def message_definition(msgtype: str) -> str:
    """The concatenated .msg text of `msgtype` and its dependencies: an MCAP 'ros2msg' schema."""
    _known_type(msgtype)
    return TYPESTORE.generate_msgdef(msgtype, ros_version=2)[0]


# small pieces -------------------------------------------------------------------------
def _vector(values: Any, length: int, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.shape != (length,):
        raise ValueError(f"{what} must have {length} values, got shape {np.shape(values)}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be finite, got {array}")
    return array


def _covariance(values: Any, size: int, what: str) -> np.ndarray:
    """A size x size covariance (matrix or flat row-major); None means unknown (all zeros)."""
    if values is None:
        return np.zeros(size * size)
    return _vector(values, size * size, f"{what} ({size}x{size} or {size * size} values)")


def _unit_quaternion_xyzw(values: Any, what: str) -> np.ndarray:
    q = _vector(values, 4, f"{what} (x, y, z, w)")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-6:
        raise ValueError(f"{what} must be a unit quaternion in x, y, z, w order, got {q} (norm {norm:.6f})")
    return q


def _quaternion_msg(q_xyzw: np.ndarray) -> Any:
    return Quaternion(x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]), w=float(q_xyzw[3]))


def _vector3_msg(values: Any, what: str) -> Any:
    v = _vector(values, 3, what)
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _pose_msg(pose: Pose) -> Any:
    t = pose.translation
    return PoseMsg(position=Point(x=float(t[0]), y=float(t[1]), z=float(t[2])), orientation=_quaternion_msg(pose.quat_xyzw()))


def _frame(frame_id: str, what: str = "frame_id") -> str:
    if not isinstance(frame_id, str):
        raise TypeError(f"{what} must be a string, got {frame_id!r}")
    return frame_id


# builders -----------------------------------------------------------------------------
def header(stamp_ns: int, frame_id: str) -> Any:
    sec, nanosec = to_ros_time(stamp_ns)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=_frame(frame_id))


def compressed_image(stamp_ns: int, frame_id: str, fmt: str, data: bytes) -> Any:
    """sensor_msgs/CompressedImage; `fmt` as image_transport writes it ('jpeg', 'png', ...)."""
    if not isinstance(fmt, str) or not fmt:
        raise ValueError(f"compressed image format must be a non-empty string such as 'jpeg', got {fmt!r}")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"compressed image data must be bytes, got {type(data).__name__}")
    return CompressedImage(header=header(stamp_ns, frame_id), format=fmt, data=np.frombuffer(bytes(data), dtype=np.uint8))


def depth_image_16uc1(stamp_ns: int, frame_id: str, depth_mm: np.ndarray) -> Any:
    """sensor_msgs/Image, encoding 16UC1 (millimetres, 0 = no measurement), little endian."""
    if not isinstance(depth_mm, np.ndarray) or depth_mm.dtype != np.uint16:
        dtype = depth_mm.dtype if isinstance(depth_mm, np.ndarray) else type(depth_mm).__name__
        raise ValueError(f"depth image must be a uint16 numpy array in millimetres, got {dtype}")
    if depth_mm.ndim != 2 or depth_mm.size == 0:
        raise ValueError(f"depth image must be a non-empty H x W array, got shape {depth_mm.shape}")
    height, width = depth_mm.shape
    data = np.frombuffer(np.ascontiguousarray(depth_mm, dtype="<u2").tobytes(), dtype=np.uint8)
    return Image(header=header(stamp_ns, frame_id), height=height, width=width, encoding="16UC1",
                 is_bigendian=0, step=2 * width, data=data)


def camera_info(stamp_ns: int, frame_id: str, intrinsics: CameraIntrinsics) -> Any:
    """sensor_msgs/CameraInfo of a monocular, unrectified pinhole camera (R = I, P = [K | 0])."""
    k = intrinsics.matrix()
    projection = np.hstack([k, np.zeros((3, 1))])
    return CameraInfo(
        header=header(stamp_ns, frame_id), height=int(intrinsics.height), width=int(intrinsics.width),
        distortion_model=intrinsics.distortion_model, d=np.asarray(intrinsics.distortion, dtype=np.float64),
        k=k.reshape(9), r=np.eye(3).reshape(9), p=projection.reshape(12), binning_x=0, binning_y=0,
        roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def imu(stamp_ns: int, frame_id: str, linear_acceleration: Any, angular_velocity: Any,
        orientation_xyzw: Any = None, orientation_covariance: Any = None,
        angular_velocity_covariance: Any = None, linear_acceleration_covariance: Any = None) -> Any:
    """sensor_msgs/Imu in SI units (m/s^2, rad/s). Covariances: 3x3, None = unknown (zeros).

    Without an orientation the message says so the ROS way (REP 145): identity orientation and
    orientation_covariance[0] = -1.
    """
    if orientation_xyzw is None:
        if orientation_covariance is not None:
            raise ValueError("orientation_covariance was given without an orientation")
        q = np.array([0.0, 0.0, 0.0, 1.0])
        orientation_cov = np.zeros(9)
        orientation_cov[0] = -1.0
    else:
        q = _unit_quaternion_xyzw(orientation_xyzw, "IMU orientation")
        orientation_cov = _covariance(orientation_covariance, 3, "orientation_covariance")
    return Imu(
        header=header(stamp_ns, frame_id),
        orientation=_quaternion_msg(q), orientation_covariance=orientation_cov,
        angular_velocity=_vector3_msg(angular_velocity, "angular_velocity"),
        angular_velocity_covariance=_covariance(angular_velocity_covariance, 3, "angular_velocity_covariance"),
        linear_acceleration=_vector3_msg(linear_acceleration, "linear_acceleration"),
        linear_acceleration_covariance=_covariance(linear_acceleration_covariance, 3, "linear_acceleration_covariance"),
    )


def odometry(stamp_ns: int, frame_id: str, child_frame_id: str, pose: Pose, linear_velocity: Any = None,
             angular_velocity: Any = None, pose_covariance: Any = None, twist_covariance: Any = None) -> Any:
    """nav_msgs/Odometry: `pose` is T_frame_child; velocities are in the child frame (ROS rule).

    Covariances are 6x6 over (x, y, z, rot x, rot y, rot z); None = unknown (zeros).
    """
    twist = Twist(linear=_vector3_msg(np.zeros(3) if linear_velocity is None else linear_velocity, "linear_velocity"),
                  angular=_vector3_msg(np.zeros(3) if angular_velocity is None else angular_velocity, "angular_velocity"))
    return Odometry(
        header=header(stamp_ns, frame_id), child_frame_id=_frame(child_frame_id, "child_frame_id"),
        pose=PoseWithCovariance(pose=_pose_msg(pose), covariance=_covariance(pose_covariance, 6, "pose_covariance")),
        twist=TwistWithCovariance(twist=twist, covariance=_covariance(twist_covariance, 6, "twist_covariance")),
    )


def pose_stamped(stamp_ns: int, frame_id: str, pose: Pose) -> Any:
    """geometry_msgs/PoseStamped: `pose` is T_frame_body (the body's pose in `frame_id`)."""
    return PoseStamped(header=header(stamp_ns, frame_id), pose=_pose_msg(pose))


def transform_stamped(stamp_ns: int, parent_frame_id: str, child_frame_id: str, T_parent_child: Pose) -> Any:
    """geometry_msgs/TransformStamped: maps child coordinates into the parent frame."""
    t = T_parent_child.translation
    transform = Transform(translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                          rotation=_quaternion_msg(T_parent_child.quat_xyzw()))
    return TransformStamped(header=header(stamp_ns, parent_frame_id),
                            child_frame_id=_frame(child_frame_id, "child_frame_id"), transform=transform)


def tf_message(transforms: Sequence[Any]) -> Any:
    """tf2_msgs/TFMessage from TransformStamped messages (see transform_stamped)."""
    transforms = list(transforms)
    for i, item in enumerate(transforms):
        if getattr(item, "__msgtype__", None) != TransformStamped.__msgtype__:
            raise TypeError(f"transforms[{i}] must be a geometry_msgs/msg/TransformStamped, got {type(item).__name__}")
    return TFMessage(transforms=transforms)


def twist_stamped(stamp_ns: int, frame_id: str, linear_velocity: Any, angular_velocity: Any) -> Any:
    """geometry_msgs/TwistStamped: velocities in `frame_id`, m/s and rad/s."""
    return TwistStamped(header=header(stamp_ns, frame_id),
                        twist=Twist(linear=_vector3_msg(linear_velocity, "linear_velocity"),
                                    angular=_vector3_msg(angular_velocity, "angular_velocity")))


def _unknown_or_number(value: Any, what: str) -> float:
    """A measured value, or NaN for one the device does not report (ROS's BatteryState rule)."""
    if value is None:
        return float("nan")
    number = float(value)
    if not np.isfinite(number):
        raise ValueError(f"{what} must be finite or None (unknown), got {value!r}")
    return number


def battery_state(stamp_ns: int, frame_id: str, voltage: float, percentage: float | None = None,
                  current: float | None = None, temperature: float | None = None,
                  technology: int = BatteryState.POWER_SUPPLY_TECHNOLOGY_LION, location: str = "") -> Any:
    """sensor_msgs/BatteryState of a present battery: volts, charge as a fraction 0..1, amperes, degrees
    Celsius; None (unknown) becomes NaN, as ROS asks. Charge and capacity are not reported (NaN)."""
    if percentage is not None and not 0.0 <= percentage <= 1.0:
        raise ValueError(f"battery percentage is a fraction in [0, 1], got {percentage!r}")
    nan = float("nan")
    return BatteryState(
        header=header(stamp_ns, frame_id), voltage=_unknown_or_number(voltage, "battery voltage"),
        temperature=_unknown_or_number(temperature, "battery temperature"),
        current=_unknown_or_number(current, "battery current"), charge=nan, capacity=nan, design_capacity=nan,
        percentage=_unknown_or_number(percentage, "battery percentage"),
        power_supply_status=BatteryState.POWER_SUPPLY_STATUS_UNKNOWN,
        power_supply_health=BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN, power_supply_technology=int(technology),
        present=True, cell_voltage=np.zeros(0, dtype=np.float32), cell_temperature=np.zeros(0, dtype=np.float32),
        location=location, serial_number="",
    )


class DiagnosticLevel(IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass
class Diagnostic:
    """One health report, the typed side of diagnostic_msgs/DiagnosticStatus."""

    name: str
    """What is reported on, e.g. 'edge_agent: /imu/data'."""
    level: DiagnosticLevel = DiagnosticLevel.OK
    """OK, WARN, ERROR or STALE."""
    message: str = ""
    """One human-readable line."""
    hardware_id: str = ""
    """Which device, e.g. the CH110's serial port or the D435 serial number."""
    values: dict[str, str] = field(default_factory=dict)
    """Measured values by name, already formatted as text (e.g. {'rate_hz': '199.8'})."""


def diagnostic_array(stamp_ns: int, statuses: Sequence[Diagnostic], frame_id: str = "") -> Any:
    """diagnostic_msgs/DiagnosticArray from typed Diagnostic entries."""
    converted = []
    for status in statuses:
        if not isinstance(status, Diagnostic):
            raise TypeError(f"statuses must be Diagnostic entries, got {type(status).__name__}")
        level = DiagnosticLevel(status.level)  # ValueError names a level outside 0..3
        for key, value in status.values.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise ValueError(f"diagnostic {status.name!r}: values must map str to str, got {key!r}: {value!r}")
        converted.append(DiagnosticStatusMsg(
            level=int(level), name=status.name, message=status.message, hardware_id=status.hardware_id,
            values=[KeyValue(key=k, value=v) for k, v in status.values.items()],
        ))
    return DiagnosticArray(header=header(stamp_ns, frame_id), status=converted)


# readers ------------------------------------------------------------------------------
def stamp_ns(msg: Any) -> int:
    """The header stamp of a message (or a builtin_interfaces/Time itself) in nanoseconds."""
    stamp = msg if getattr(msg, "__msgtype__", None) == Time.__msgtype__ else getattr(getattr(msg, "header", None), "stamp", None)
    if stamp is None:
        raise TypeError(f"{getattr(msg, '__msgtype__', type(msg).__name__)} has no header stamp")
    return from_ros_time(stamp.sec, stamp.nanosec)


def _pose_from_parts(translation: Any, q: Any, msgtype: str) -> Pose:
    q_xyzw = np.array([q.x, q.y, q.z, q.w], dtype=float)
    if not np.isfinite(q_xyzw).all() or np.linalg.norm(q_xyzw) < 1e-9:
        raise ValueError(f"{msgtype} holds an invalid orientation quaternion (x, y, z, w) = {q_xyzw}")
    return Pose.from_xyzw([translation.x, translation.y, translation.z], q_xyzw)


def pose_from_msg(msg: Any) -> Pose:
    """Pose of a Pose, PoseStamped, PoseWithCovariance, Odometry, Transform or TransformStamped."""
    msgtype = getattr(msg, "__msgtype__", type(msg).__name__)
    if msgtype in (PoseStamped.__msgtype__, PoseWithCovariance.__msgtype__):
        msg = msg.pose
    elif msgtype == Odometry.__msgtype__:
        msg = msg.pose.pose
    elif msgtype == TransformStamped.__msgtype__:
        msg = msg.transform
    inner = getattr(msg, "__msgtype__", None)
    if inner == PoseMsg.__msgtype__:
        return _pose_from_parts(msg.position, msg.orientation, msgtype)
    if inner == Transform.__msgtype__:
        return _pose_from_parts(msg.translation, msg.rotation, msgtype)
    raise TypeError(f"pose_from_msg() cannot read a pose from {msgtype}")


def depth_from_image(msg: Any) -> np.ndarray:
    """A 16UC1 (or mono16) sensor_msgs/Image to an H x W uint16 array of millimetres."""
    if getattr(msg, "__msgtype__", None) != Image.__msgtype__:
        raise TypeError(f"depth_from_image() takes a sensor_msgs/msg/Image, got {getattr(msg, '__msgtype__', type(msg).__name__)}")
    if msg.encoding not in ("16UC1", "mono16"):
        raise ValueError(f"depth image encoding must be 16UC1 (millimetres), got {msg.encoding!r}")
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if height == 0 or width == 0:
        raise ValueError(f"depth image is empty ({width}x{height})")
    if step < 2 * width:
        raise ValueError(f"depth image step {step} is less than 2 * width = {2 * width}")
    if data.size != step * height:
        raise ValueError(f"depth image has {data.size} bytes, expected step * height = {step} * {height} = {step * height}")
    rows = data.reshape(height, step)[:, : 2 * width]
    dtype = ">u2" if msg.is_bigendian else "<u2"
    return np.ascontiguousarray(rows).view(dtype).reshape(height, width).astype(np.uint16)


def intrinsics_from_camera_info(msg: Any) -> CameraIntrinsics:
    """sensor_msgs/CameraInfo to CameraIntrinsics (from K; distortion model and D as given)."""
    if getattr(msg, "__msgtype__", None) != CameraInfo.__msgtype__:
        raise TypeError(f"intrinsics_from_camera_info() takes a sensor_msgs/msg/CameraInfo, got {getattr(msg, '__msgtype__', type(msg).__name__)}")
    k = np.asarray(msg.k, dtype=float).reshape(3, 3)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(f"CameraInfo has no valid focal lengths (uncalibrated camera?): K = {k.tolist()}")
    return CameraIntrinsics(width=int(msg.width), height=int(msg.height), fx=float(k[0, 0]), fy=float(k[1, 1]),
                            cx=float(k[0, 2]), cy=float(k[1, 2]), distortion_model=str(msg.distortion_model),
                            distortion=[float(x) for x in msg.d])


def imu_orientation_xyzw(msg: Any) -> np.ndarray | None:
    """The orientation of a sensor_msgs/Imu in x, y, z, w order, or None where it says it has none."""
    if msg.orientation_covariance[0] == -1.0:
        return None
    q = msg.orientation
    return np.array([q.x, q.y, q.z, q.w], dtype=float)


def vector3_to_array(msg: Any) -> np.ndarray:
    """A geometry_msgs Vector3 / Point to a 3-vector."""
    return np.array([msg.x, msg.y, msg.z], dtype=float)

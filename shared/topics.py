"""The topic contract between the edge agent and the backend, and its Zenoh key expressions.

Each topic carries one ROS 2 message type serialised as CDR (see shared/messages.py); the same
names are used as MCAP channel topics, as ROS 2 topics and, without the leading slash, under
`rag3dsg/<robot>/` as Zenoh keys. A topic's `delivery` tells sinks and transports what they may
do under congestion: "reliable" messages must all arrive (the backend cannot pose frames or
fuse without them); "droppable" ones (images) may be skipped so the reliable ones keep flowing.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from shared.errors import ConfigError


Delivery = Literal["reliable", "droppable"]
RELIABLE: Delivery = "reliable"
DROPPABLE: Delivery = "droppable"

ZENOH_PREFIX = "rag3dsg"
"""First chunk of every Zenoh key this project publishes."""

# A Zenoh key-expression chunk may not contain these: '/' separates chunks, '*' '$' '?' '#'
# are wildcard / selector syntax. Whitespace is legal to Zenoh but never what someone meant.
_FORBIDDEN_IN_CHUNK = re.compile(r"[/*$?#\s]")
_TOPIC_NAME = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


@dataclass(frozen=True)
class Topic:
    """One named stream of ROS 2 messages of a single type."""

    name: str
    """ROS 2 topic name with its leading slash, e.g. '/imu/data'."""
    msgtype: str
    """ROS 2 message type in 'package/msg/Type' form, as rosbags and MCAP schemas name it."""
    delivery: Delivery
    """'reliable' (every message must arrive) or 'droppable' (may be dropped under congestion)."""
    description: str
    """What the stream holds: frames, units, stamping."""
    zenoh_name: str = ""
    """The name its Zenoh key is made of when that is not `name` ('' = `name`): for a topic whose own key
    belongs to someone else (/cmd_vel: the operator's inbound commands), so the stream never publishes there."""

    def __post_init__(self) -> None:
        if not _TOPIC_NAME.match(self.name):
            raise ValueError(f"topic name must look like '/a/b_c' (ROS 2 rules), got {self.name!r}")
        if self.msgtype.count("/") != 2 or "/msg/" not in self.msgtype:
            raise ValueError(f"message type must look like 'package/msg/Type', got {self.msgtype!r}")
        if self.delivery not in (RELIABLE, DROPPABLE):
            raise ValueError(f"delivery must be 'reliable' or 'droppable', got {self.delivery!r}")
        if self.zenoh_name and not _TOPIC_NAME.match(self.zenoh_name):
            raise ValueError(f"zenoh_name must look like '/a/b_c', got {self.zenoh_name!r}")

    @property
    def droppable(self) -> bool:
        return self.delivery == DROPPABLE

    @property
    def stream_name(self) -> str:
        """The name the live stream carries it under (its Zenoh key is `zenoh_key(robot, topic)`)."""
        return self.zenoh_name or self.name


COLOR_IMAGE = Topic(
    "/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage", DROPPABLE,
    "D435 colour image, JPEG; header.stamp is the sensor timestamp, frame camera_color_optical_frame.",
)
DEPTH_IMAGE = Topic(
    "/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", DROPPABLE,
    "D435 depth aligned to the colour image: encoding 16UC1, millimetres, 0 = no measurement.",
)
CAMERA_INFO = Topic(
    "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", RELIABLE,
    "Colour camera intrinsics and distortion; also valid for the aligned depth image.",
)
IMU = Topic(
    "/imu/data", "sensor_msgs/msg/Imu", RELIABLE,
    "CH110 IMU in SI units (m/s^2, rad/s), frame imu_link; orientation in x, y, z, w order.",
)
LIO_ODOMETRY = Topic(
    "/lio/odometry", "nav_msgs/msg/Odometry", RELIABLE,
    "FAST-LIO2 odometry: frame camera_init, child body (the IMU frame), stamped at scan end.",
)
CAMERA_POSE = Topic(
    "/camera/pose", "geometry_msgs/msg/PoseStamped", RELIABLE,
    "Camera optical frame pose in the map frame, stamped with the colour image it belongs to.",
)
CAMERA_POSE_STATUS = Topic(
    "/camera/pose_status", "diagnostic_msgs/msg/DiagnosticArray", RELIABLE,
    "How each colour frame was posed, one status per frame stamped with it: OK = interpolated between "
    "odometry states, WARN = propagated with the IMU across an odometry gap, ERROR = not posed "
    "(no /camera/pose for that frame); values give the method and the gap.",
)
TF = Topic(
    "/tf", "tf2_msgs/msg/TFMessage", RELIABLE,
    "Moving transforms: map -> odom -> base_link.",
)
TF_STATIC = Topic(
    "/tf_static", "tf2_msgs/msg/TFMessage", RELIABLE,
    "Fixed transforms (latched in ROS): base_link -> camera_color_optical_frame, imu_link, lidar_link; "
    "odom -> camera_init and imu_link -> body, identities that put FAST-LIO2's frames in the tree.",
)
CHASSIS_ODOMETRY = Topic(
    "/chassis/odom", "nav_msgs/msg/Odometry", RELIABLE,
    "SCOUT MINI wheel odometry (0x311) integrated with the skid-steer model: frame odom, child base_link, "
    "starting at the origin; twist in base_link from the base's measured velocities (0x221); stamped at CAN receive.",
)
CHASSIS_BATTERY = Topic(
    "/chassis/battery", "sensor_msgs/msg/BatteryState", RELIABLE,
    "SCOUT MINI battery: voltage (BMS 0x361, else 0x211), state of charge, current and temperature when the BMS "
    "reports them (NaN otherwise); once a second and whenever the base's state changes.",
)
CHASSIS_DIAGNOSTICS = Topic(
    "/chassis/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", RELIABLE,
    "SCOUT MINI state: CAN link, vehicle state, control mode, error bits by name, battery voltage and the last "
    "command's source; ERROR for a link down, a fault or an e-stop, WARN outside CAN mode or on a warning bit.",
)
CMD_VEL = Topic(
    "/cmd_vel", "geometry_msgs/msg/TwistStamped", RELIABLE,
    "Velocity commands as applied: every 0x111 sent to the base, clamped to its limits and in its 0.001 steps; "
    "frame base_link, stamped when sent. Streamed as /chassis/cmd_vel_applied: rag3dsg/<robot>/cmd_vel is the "
    "operator's inbound key (shared/teleop.py).",
    zenoh_name="/chassis/cmd_vel_applied",
)
AGENT_HEALTH = Topic(
    "/agent/health", "diagnostic_msgs/msg/DiagnosticArray", RELIABLE,
    "Edge agent health: per-stream rates, drops, queue depths, disk space, clock offsets.",
)

SIM_INSTANCE = Topic(
    "/sim/instance", "sensor_msgs/msg/Image", DROPPABLE,
    "Simulation only: the synthetic world's ground-truth instance ids (16UC1, world.json object ids, 0 = none) "
    "for each colour frame, stamped like it. Real captures never have it; simulated providers require it.",
)

ALL_TOPICS: tuple[Topic, ...] = (
    COLOR_IMAGE, DEPTH_IMAGE, CAMERA_INFO, IMU, LIO_ODOMETRY, CAMERA_POSE, CAMERA_POSE_STATUS, TF, TF_STATIC,
    CHASSIS_ODOMETRY, CHASSIS_BATTERY, CHASSIS_DIAGNOSTICS, CMD_VEL, AGENT_HEALTH, SIM_INSTANCE,
)
_BY_NAME = {topic.name: topic for topic in ALL_TOPICS}
_BY_STREAM_NAME = {topic.stream_name: topic for topic in ALL_TOPICS}


def topic_by_name(name: str) -> Topic:
    """The Topic called `name` (with its leading slash); KeyError listing known topics otherwise."""
    try:
        return _BY_NAME[name]
    except KeyError:
        known = ", ".join(sorted(_BY_NAME))
        raise KeyError(f"unknown topic {name!r}; known topics: {known}") from None


def validate_robot_name(robot: str) -> str:
    """Check that `robot` is one Zenoh key-expression chunk and return it unchanged.

    A robot name comes from the user (a flag or a config file): a bad one is a ConfigError."""
    if not isinstance(robot, str):
        raise ConfigError(f"robot name must be a string, got {robot!r}")
    if not robot:
        raise ConfigError("robot name must not be empty")
    bad = sorted(set(_FORBIDDEN_IN_CHUNK.findall(robot)))
    if bad:
        raise ConfigError(f"robot name {robot!r} may not contain {bad} (it must be a single Zenoh key chunk: "
                         "no '/', '*', '$', '?', '#' or whitespace)")
    return robot


def zenoh_key(robot: str, topic: Topic | str) -> str:
    """The Zenoh key of `topic` on `robot`: 'rag3dsg/<robot>/<topic without leading slash>' (a Topic's
    `stream_name`; a name given as text is taken as it is)."""
    name = topic.stream_name if isinstance(topic, Topic) else topic
    if not isinstance(name, str) or not _TOPIC_NAME.match(name):
        raise ValueError(f"topic name must look like '/a/b_c' (ROS 2 rules), got {name!r}")
    return f"{ZENOH_PREFIX}/{validate_robot_name(robot)}{name}"


def robot_key_expr(robot: str = "*") -> str:
    """Key expression matching every topic of `robot` ('*' matches all robots)."""
    if robot != "*":
        validate_robot_name(robot)
    return f"{ZENOH_PREFIX}/{robot}/**"


def parse_zenoh_key(key: str) -> tuple[str, str]:
    """Inverse of zenoh_key: 'rag3dsg/<robot>/<topic>' -> (robot, '/<topic>'). A key that is a topic's
    own name while the stream carries it under another (rag3dsg/<robot>/cmd_vel, the operator's) is no
    stream key: ValueError."""
    prefix, sep, rest = key.partition("/")
    robot, sep2, topic_path = rest.partition("/")
    if prefix != ZENOH_PREFIX or not sep or not sep2 or not topic_path:
        raise ValueError(f"not a {ZENOH_PREFIX} key: {key!r} (expected '{ZENOH_PREFIX}/<robot>/<topic>')")
    validate_robot_name(robot)
    name = "/" + topic_path
    if not _TOPIC_NAME.match(name):
        raise ValueError(f"key {key!r} does not end in a valid topic name (got {name!r})")
    if name in _BY_NAME and _BY_NAME[name].zenoh_name:
        raise ValueError(f"{key!r} is not part of the robot's stream ({name} is streamed as {_BY_NAME[name].zenoh_name})")
    topic = _BY_STREAM_NAME.get(name)
    return robot, topic.name if topic is not None else name

"""Coordinate frame names and the robot's fixed extrinsics.

The TF tree we publish: map -> odom -> base_link -> {camera_color_optical_frame, imu_link,
lidar_link}. FAST-LIO2 reports the IMU ("body") frame in its own "camera_init" frame, which is
the body frame at start-up: `odom` and `camera_init` are the same frame here, and the body is
the IMU frame. So that the odometry's frames are in the tree too (Foxglove and Rerun look every
frame_id up in TF), /tf_static also carries odom -> camera_init and imu_link -> body as
identities (`static_transforms`):

    map -> odom -> base_link -> camera_color_optical_frame
            |           |-----> imu_link -> body
            |           '-----> lidar_link
            '-> camera_init
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from shared.se3 import R_BODY_OPTICAL, Pose

MAP = "map"
ODOM = "odom"
BASE_LINK = "base_link"
CAMERA_OPTICAL = "camera_color_optical_frame"
IMU = "imu_link"
LIDAR = "lidar_link"
LIO_WORLD = "camera_init"
"""FAST-LIO2's odometry frame (the body frame at start-up); equal to ODOM."""
LIO_BODY = "body"
"""FAST-LIO2's body frame: the IMU frame."""


@dataclass
class MountPose:
    """A fixed transform parent->child as translation and roll/pitch/yaw (ZYX), for configs."""

    xyz: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Child origin in the parent frame, metres."""
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Roll, pitch, yaw of the child in the parent frame, degrees (applied as yaw, then pitch, then roll)."""

    def pose(self) -> Pose:
        r, p, y = np.radians(self.rpy_deg)
        return Pose(Rotation.from_euler("ZYX", [y, p, r]), self.xyz)


@dataclass
class Extrinsics:
    """Where each sensor sits on the robot (parent frame base_link).

    Defaults describe a SCOUT MINI with a mast: the D435 1.05 m above the floor looking
    forward and 10 degrees down, the CH110 on the chassis plate, a MID-360 on the mast.
    """

    base_to_camera_link: MountPose = field(default_factory=lambda: MountPose([0.12, 0.0, 1.05], [0.0, 10.0, 0.0]))
    """base_link -> camera body frame (x forward, y left, z up) of the colour camera."""
    base_to_imu: MountPose = field(default_factory=lambda: MountPose([-0.05, 0.02, 0.18], [0.0, 0.0, 0.0]))
    """base_link -> imu_link (CH110)."""
    base_to_lidar: MountPose = field(default_factory=lambda: MountPose([0.05, 0.0, 0.55], [0.0, 0.0, 0.0]))
    """base_link -> lidar_link (MID-360)."""

    def T_base_camera(self) -> Pose:
        """base_link -> camera_color_optical_frame (optical axes: x right, y down, z forward)."""
        return self.base_to_camera_link.pose() @ Pose(R_BODY_OPTICAL, np.zeros(3))

    def T_base_imu(self) -> Pose:
        return self.base_to_imu.pose()

    def T_base_lidar(self) -> Pose:
        return self.base_to_lidar.pose()

    def T_imu_camera(self) -> Pose:
        """IMU (LIO body) -> camera optical frame: what chains LIO odometry to camera poses."""
        return self.T_base_imu().inverse() @ self.T_base_camera()


def static_transforms(extrinsics: Extrinsics) -> list[tuple[str, str, Pose]]:
    """The fixed edges of the TF tree as (parent, child, T_parent_child), for /tf_static: the sensor
    mounts under base_link, and FAST-LIO2's camera_init and body as what they are, odom and imu_link."""
    return [
        (BASE_LINK, CAMERA_OPTICAL, extrinsics.T_base_camera()),
        (BASE_LINK, IMU, extrinsics.T_base_imu()),
        (BASE_LINK, LIDAR, extrinsics.T_base_lidar()),
        (ODOM, LIO_WORLD, Pose.identity()),
        (IMU, LIO_BODY, Pose.identity()),
    ]


def moving_transforms(T_map_odom: Pose, T_odom_base: Pose) -> list[tuple[str, str, Pose]]:
    """The moving edges of the TF tree as (parent, child, T_parent_child), for /tf."""
    return [(MAP, ODOM, T_map_odom), (ODOM, BASE_LINK, T_odom_base)]

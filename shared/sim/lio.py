"""Simulated FAST-LIO2 odometry: the IMU ("body") pose in "camera_init", stamped at scan end.

camera_init is the IMU frame at t = 0, so the ground truth is
T_camera_init_body(t) = T_map_imu(0)^-1 T_map_imu(t). Odometry drifts like an integrator:
each scan's relative motion is composed with a small error whose variance grows with the
distance (and rotation) of that step,

    T_hat_k = T_hat_{k-1} (T_{k-1}^-1 T_k) E_k,   E_k = (Rz(d_yaw_k), d_p_k)
    var(d_p_k) = translation_drift^2 * step_m (per axis)
    var(d_yaw_k) = yaw_drift_per_m^2 * step_m + yaw_drift_per_rad^2 * step_rad

so the error is a random walk in distance travelled (none while the robot stands still), and
a yaw error also bends every later position, as in a real LIO. White pose noise, not
accumulated, is added on top. With every drift and noise parameter at zero the output is the
ground truth exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from shared.frames import LIO_BODY, LIO_WORLD, Extrinsics
from shared.se3 import Pose
from shared.sim.checks import as_generator, require_duration, require_non_negative, require_range
from shared.sim.clocks import ClockConfig, device_stamps_ns, host_receive_ns, sample_times_ns
from shared.sim.imu import canonical_xyzw
from shared.sim.trajectory import Trajectory
from shared.errors import ConfigError


def _default_lidar_clock() -> ClockConfig:
    # PTP off: the MID-360 stamps from its own power-on, not the Jetson's clock; FAST-LIO2 needs
    # 20-60 ms per scan before it publishes.
    return ClockConfig(offset_s=523.25, drift_ppm=10.0, jitter_s=0.0, latency_s=0.04, latency_jitter_s=0.02)


@dataclass
class SimulatedLioConfig:
    """FAST-LIO2-like odometry: rate, drift, noise and the LiDAR's clock."""

    rate_hz: float = 10.0
    """Scan (and odometry) rate, Hz; the MID-360 runs at 10 Hz."""
    translation_drift_m_per_sqrt_m: float = 0.01
    """Position random walk, metres per sqrt(metre travelled), per axis (0.01: about 10 cm after 100 m)."""
    yaw_drift_rad_per_sqrt_m: float = 5e-4
    """Heading random walk, radians per sqrt(metre travelled)."""
    yaw_drift_rad_per_sqrt_rad: float = 1e-3
    """Heading random walk, radians per sqrt(radian turned)."""
    position_noise_m: float = 0.003
    """White position noise per scan, metres (standard deviation per axis)."""
    rotation_noise_rad: float = 0.001
    """White orientation noise per scan, radians (standard deviation per axis of a rotation vector)."""
    velocity_noise_mps: float = 0.01
    """White noise on the reported body-frame linear velocity, m/s."""
    angular_velocity_noise_radps: float = 0.002
    """White noise on the reported body-frame angular velocity, rad/s."""
    clock: ClockConfig = field(default_factory=_default_lidar_clock)
    """The LiDAR's clock (offset from the host's unless PTP is configured) and the processing delay."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        require_range(owner, "rate_hz", self.rate_hz, 1.0, 50.0)
        for name in ("translation_drift_m_per_sqrt_m", "yaw_drift_rad_per_sqrt_m", "yaw_drift_rad_per_sqrt_rad",
                     "position_noise_m", "rotation_noise_rad", "velocity_noise_mps", "angular_velocity_noise_radps"):
            require_non_negative(owner, name, getattr(self, name))
        if not isinstance(self.clock, ClockConfig):
            raise ConfigError(f"{owner}.clock must be a ClockConfig, got {type(self.clock).__name__}")

    def drifts(self) -> bool:
        return any(v > 0 for v in (self.translation_drift_m_per_sqrt_m, self.yaw_drift_rad_per_sqrt_m,
                                   self.yaw_drift_rad_per_sqrt_rad))


@dataclass(eq=False)
class OdometryStream:
    """N odometry states of the body (IMU) frame in camera_init, with stamps and ground truth."""

    t_true_ns: np.ndarray
    """(N,) int64 true (host clock) scan end times."""
    device_stamp_ns: np.ndarray
    """(N,) int64 scan end in the LiDAR's clock: the stamp FAST-LIO2 publishes."""
    host_receive_ns: np.ndarray
    """(N,) int64 times the host receives each odometry message."""
    position: np.ndarray
    """(N, 3) estimated body position in camera_init, metres."""
    orientation_xyzw: np.ndarray
    """(N, 4) estimated body orientation in camera_init, x y z w, w >= 0."""
    linear_velocity: np.ndarray
    """(N, 3) body-frame linear velocity, m/s."""
    angular_velocity: np.ndarray
    """(N, 3) body-frame angular velocity, rad/s."""
    true_position: np.ndarray
    """(N, 3) ground-truth body position in camera_init, metres."""
    true_orientation_xyzw: np.ndarray
    """(N, 4) ground-truth body orientation in camera_init, x y z w, w >= 0."""
    T_map_camera_init: Pose
    """Ground truth: where camera_init (the IMU frame at t = 0) lies in the map frame."""
    frame_id: str = LIO_WORLD
    """Parent frame of the poses (FAST-LIO2's camera_init)."""
    child_frame_id: str = LIO_BODY
    """Frame whose pose is reported (FAST-LIO2's body: the IMU frame)."""

    def __len__(self) -> int:
        return len(self.t_true_ns)

    @property
    def poses(self) -> list[Pose]:
        """Estimated T_camera_init_body per scan."""
        return [Pose.from_xyzw(p, q) for p, q in zip(self.position, self.orientation_xyzw)]

    @property
    def true_poses(self) -> list[Pose]:
        """Ground-truth T_camera_init_body per scan."""
        return [Pose.from_xyzw(p, q) for p, q in zip(self.true_position, self.true_orientation_xyzw)]


def simulate_lio(trajectory: Trajectory, extrinsics: Extrinsics, config: SimulatedLioConfig, duration_s: float,
                 rng: np.random.Generator | int) -> OdometryStream:
    """Odometry at every scan end k / rate_hz (k >= 1) within [0, duration_s]."""
    duration_s = require_duration(duration_s)
    if duration_s > trajectory.duration_s + 1e-9:
        raise ValueError(f"duration_s {duration_s} is longer than the trajectory ({trajectory.duration_s} s)")
    rng = as_generator(rng)
    t_ns = sample_times_ns(config.rate_hz, duration_s, start_s=1.0 / config.rate_hz)
    n = len(t_ns)
    T_base_imu = extrinsics.T_base_imu()
    T_map_camera_init = trajectory.frame_state(np.array([0.0]), T_base_imu).pose(0)
    truth = trajectory.frame_state(t_ns * 1e-9, T_base_imu)
    init_inv = T_map_camera_init.inverse()
    true_rotation = init_inv.rotation * truth.rotation
    true_position = init_inv.apply(truth.position)

    # Fixed draw order, always drawn, so that changing one parameter leaves the others' noise alone.
    d_position = rng.standard_normal((n, 3))
    d_yaw = rng.standard_normal(n)
    position_white = rng.standard_normal((n, 3)) * config.position_noise_m
    rotation_white = Rotation.from_rotvec(rng.standard_normal((n, 3)) * config.rotation_noise_rad)
    velocity_white = rng.standard_normal((n, 3)) * config.velocity_noise_mps
    angular_white = rng.standard_normal((n, 3)) * config.angular_velocity_noise_radps
    device_ns = device_stamps_ns(t_ns, config.clock, rng)
    host_ns = host_receive_ns(t_ns, config.clock, rng)

    if config.drifts():
        drifted_rotation, drifted_position = _drift(true_rotation, true_position, d_position, d_yaw, config)
    else:
        drifted_rotation, drifted_position = true_rotation, true_position
    rotation = drifted_rotation * rotation_white
    to_body = truth.rotation.inv()
    return OdometryStream(
        t_true_ns=t_ns,
        device_stamp_ns=device_ns,
        host_receive_ns=host_ns,
        position=drifted_position + position_white,
        orientation_xyzw=canonical_xyzw(rotation.as_quat()),
        linear_velocity=to_body.apply(truth.velocity) + velocity_white,
        angular_velocity=to_body.apply(truth.angular_velocity) + angular_white,
        true_position=true_position,
        true_orientation_xyzw=canonical_xyzw(true_rotation.as_quat()),
        T_map_camera_init=T_map_camera_init,
    )


def _drift(rotation: Rotation, position: np.ndarray, unit_dp: np.ndarray, unit_dyaw: np.ndarray,
           config: SimulatedLioConfig) -> tuple[Rotation, np.ndarray]:
    """Chain the true per-scan motions, each followed by a distance-scaled error (see module doc)."""
    true = np.tile(np.eye(4), (len(position) + 1, 1, 1))  # index 0: camera_init itself
    true[1:, :3, :3] = rotation.as_matrix()
    true[1:, :3, 3] = position
    steps = np.linalg.inv(true[:-1]) @ true[1:]
    step_m = np.linalg.norm(steps[:, :3, 3], axis=1)
    step_rad = Rotation.from_matrix(steps[:, :3, :3]).magnitude()
    errors = np.tile(np.eye(4), (len(position), 1, 1))
    yaw_sigma = np.sqrt(config.yaw_drift_rad_per_sqrt_m**2 * step_m + config.yaw_drift_rad_per_sqrt_rad**2 * step_rad)
    errors[:, :3, :3] = Rotation.from_euler("z", (unit_dyaw * yaw_sigma)[:, None]).as_matrix()
    errors[:, :3, 3] = unit_dp * (config.translation_drift_m_per_sqrt_m * np.sqrt(step_m))[:, None]
    estimate = np.empty_like(steps)
    current = np.eye(4)
    for k in range(len(steps)):
        current = current @ steps[k] @ errors[k]
        estimate[k] = current
    # Re-orthonormalise: thousands of products drift off SO(3) by rounding.
    return Rotation.from_matrix(estimate[:, :3, :3]), estimate[:, :3, 3]

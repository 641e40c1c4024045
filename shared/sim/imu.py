"""A simulated HiPNUC CH110: specific force, angular rate, magnetic field and an AHRS estimate.

Measurements come from the ground-truth trajectory of the IMU frame (lever arm included):

    accel = R_map_imu^T (a_imu - g_map) + b_a + n_a,   g_map = (0, 0, -gravity)
    gyro  = R_map_imu^T w + b_g + n_g
    mag   = R_map_imu^T m_map + n_m

White noise per sample is density * sqrt(rate); each bias is a random walk whose step per
sample is random_walk * sqrt(dt). Also the conversion to and from the units the CH110 reports
(g, deg/s, uT, degrees, w-x-y-z quaternion, uint32 ms stamps), which the CH110 parser and its
pseudo-terminal tests use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from shared.frames import IMU, Extrinsics
from shared.se3 import quat_wxyz_to_xyzw, quat_xyzw_to_wxyz
from shared.sim.checks import as_generator, require_duration, require_non_negative, require_positive, require_range, require_vector3
from shared.sim.clocks import ClockConfig, device_stamps_ns, host_receive_ns, sample_times_ns
from shared.sim.trajectory import Trajectory
from shared.errors import ConfigError

CH110_G_MPS2 = 9.8
"""The g the CH110 reports acceleration in: HiPNUC's decoders define 1 g on the wire as
9.8 m/s^2 (not standard gravity), so the simulated device uses the same unit as the driver."""


def _default_imu_clock() -> ClockConfig:
    # The CH110 stamps in ms since its power-on; USB serial adds a few ms of buffering.
    return ClockConfig(offset_s=12.3456, drift_ppm=30.0, jitter_s=5e-5, latency_s=0.003, latency_jitter_s=0.002)


@dataclass
class ImuConfig:
    """A CH110-like IMU: rate, noise, biases, the fields it senses, and its clock."""

    rate_hz: float = 200.0
    """Output rate, Hz (200-400, as the CH110 is configured on the robot)."""
    accel_noise_density: float = 1.5e-3
    """Accelerometer white noise density, m/s^2/sqrt(Hz)."""
    gyro_noise_density: float = 1.0e-4
    """Gyroscope white noise density, rad/s/sqrt(Hz)."""
    accel_bias_random_walk: float = 1.0e-4
    """Accelerometer bias random walk, m/s^3/sqrt(Hz)."""
    gyro_bias_random_walk: float = 1.0e-5
    """Gyroscope bias random walk, rad/s^2/sqrt(Hz)."""
    accel_bias_initial: list[float] = field(default_factory=lambda: [0.02, -0.015, 0.03])
    """Accelerometer bias at t = 0 in the IMU frame, m/s^2."""
    gyro_bias_initial: list[float] = field(default_factory=lambda: [0.0015, -0.001, 0.0008])
    """Gyroscope bias at t = 0 in the IMU frame, rad/s."""
    gravity_mps2: float = 9.80665
    """Magnitude of gravity, m/s^2 (along -z of the map frame)."""
    magnetic_field_ut: list[float] = field(default_factory=lambda: [22.0, 0.0, -42.0])
    """Earth's magnetic field in the map frame, microtesla (here map x points to magnetic north)."""
    mag_noise_ut: float = 0.3
    """Magnetometer white noise per sample, microtesla (standard deviation)."""
    orientation_noise_rad: float = 0.002
    """AHRS orientation error per sample and axis, radians (standard deviation of a rotation vector)."""
    ahrs_yaw_offset_rad: float = 0.0
    """Heading of the AHRS's reference frame in the map frame, radians (its yaw zero is not the map's x)."""
    clock: ClockConfig = field(default_factory=_default_imu_clock)
    """The CH110's clock and the serial delivery delay."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        require_range(owner, "rate_hz", self.rate_hz, 200.0, 400.0)
        for name in ("accel_noise_density", "gyro_noise_density", "accel_bias_random_walk", "gyro_bias_random_walk",
                     "mag_noise_ut", "orientation_noise_rad"):
            require_non_negative(owner, name, getattr(self, name))
        require_positive(owner, "gravity_mps2", self.gravity_mps2)
        for name in ("accel_bias_initial", "gyro_bias_initial", "magnetic_field_ut"):
            require_vector3(owner, name, getattr(self, name))
        require_range(owner, "ahrs_yaw_offset_rad", self.ahrs_yaw_offset_rad, -2 * math.pi, 2 * math.pi)
        if not isinstance(self.clock, ClockConfig):
            raise ConfigError(f"{owner}.clock must be a ClockConfig, got {type(self.clock).__name__}")


@dataclass(eq=False)
class ImuStream:
    """N IMU samples in SI units, IMU frame, with their true time and both stamps."""

    t_true_ns: np.ndarray
    """(N,) int64 true (host clock) sample times."""
    device_stamp_ns: np.ndarray
    """(N,) int64 stamps of the IMU's own clock."""
    host_receive_ns: np.ndarray
    """(N,) int64 times the host receives each sample."""
    accel: np.ndarray
    """(N, 3) specific force, m/s^2 (+gravity on z when level and still)."""
    gyro: np.ndarray
    """(N, 3) angular rate, rad/s."""
    mag: np.ndarray
    """(N, 3) magnetic field, microtesla."""
    orientation_xyzw: np.ndarray
    """(N, 4) AHRS estimate of the IMU's orientation in its reference frame, x y z w, w >= 0."""
    accel_bias: np.ndarray
    """(N, 3) true accelerometer bias, for evaluation."""
    gyro_bias: np.ndarray
    """(N, 3) true gyroscope bias, for evaluation."""
    rate_hz: float = 200.0
    """Nominal sample rate, Hz."""
    frame_id: str = IMU
    """Frame the vectors are expressed in."""

    def __len__(self) -> int:
        return len(self.t_true_ns)


@dataclass(eq=False)
class ImuReadings:
    """IMU samples in SI units as a driver hands them on (device stamps only)."""

    device_stamp_ns: np.ndarray
    """(N,) int64 device stamps."""
    accel: np.ndarray
    """(N, 3) specific force, m/s^2."""
    gyro: np.ndarray
    """(N, 3) angular rate, rad/s."""
    mag: np.ndarray
    """(N, 3) magnetic field, microtesla."""
    orientation_xyzw: np.ndarray
    """(N, 4) orientation, x y z w."""


@dataclass(eq=False)
class Ch110Record:
    """IMU samples in the units and orders the HiPNUC CH110 reports."""

    timestamp_ms: np.ndarray
    """(N,) uint32 milliseconds of the CH110's own clock (wraps after about 49.7 days)."""
    acc_g: np.ndarray
    """(N, 3) specific force in g (CH110_G_MPS2)."""
    gyr_dps: np.ndarray
    """(N, 3) angular rate, degrees per second."""
    mag_ut: np.ndarray
    """(N, 3) magnetic field, microtesla."""
    euler_deg: np.ndarray
    """(N, 3) roll, pitch, yaw in degrees (rotation applied yaw, then pitch, then roll: ZYX)."""
    quat_wxyz: np.ndarray
    """(N, 4) orientation quaternion in w x y z order, w >= 0."""


def simulate_imu(trajectory: Trajectory, extrinsics: Extrinsics, config: ImuConfig, duration_s: float,
                 rng: np.random.Generator | int) -> ImuStream:
    """Sample the IMU at config.rate_hz over [0, duration_s] of `trajectory`."""
    duration_s = require_duration(duration_s)
    if duration_s > trajectory.duration_s + 1e-9:
        raise ValueError(f"duration_s {duration_s} is longer than the trajectory ({trajectory.duration_s} s)")
    rng = as_generator(rng)
    t_ns = sample_times_ns(config.rate_hz, duration_s)
    n, dt = len(t_ns), 1.0 / config.rate_hz
    truth = trajectory.frame_state(t_ns * 1e-9, extrinsics.T_base_imu())
    to_imu = truth.rotation.inv()
    gravity = np.array([0.0, 0.0, -config.gravity_mps2])

    # Draw every random quantity in a fixed order, always, so one setting does not reshuffle others.
    accel_white = rng.standard_normal((n, 3)) * (config.accel_noise_density * math.sqrt(config.rate_hz))
    gyro_white = rng.standard_normal((n, 3)) * (config.gyro_noise_density * math.sqrt(config.rate_hz))
    accel_bias = _random_walk(config.accel_bias_initial, config.accel_bias_random_walk * math.sqrt(dt), n, rng)
    gyro_bias = _random_walk(config.gyro_bias_initial, config.gyro_bias_random_walk * math.sqrt(dt), n, rng)
    mag_white = rng.standard_normal((n, 3)) * config.mag_noise_ut
    attitude_error = Rotation.from_rotvec(rng.standard_normal((n, 3)) * config.orientation_noise_rad)
    device_ns = device_stamps_ns(t_ns, config.clock, rng)
    host_ns = host_receive_ns(t_ns, config.clock, rng)

    reference = Rotation.from_euler("z", config.ahrs_yaw_offset_rad)
    orientation = (reference.inv() * truth.rotation * attitude_error).as_quat()
    return ImuStream(
        t_true_ns=t_ns,
        device_stamp_ns=device_ns,
        host_receive_ns=host_ns,
        accel=to_imu.apply(truth.acceleration - gravity) + accel_bias + accel_white,
        gyro=to_imu.apply(truth.angular_velocity) + gyro_bias + gyro_white,
        mag=to_imu.apply(np.tile(np.asarray(config.magnetic_field_ut, dtype=float), (n, 1))) + mag_white,
        orientation_xyzw=canonical_xyzw(orientation),
        accel_bias=accel_bias,
        gyro_bias=gyro_bias,
        rate_hz=float(config.rate_hz),
    )


def _random_walk(initial: list[float], step_sigma: float, n: int, rng: np.random.Generator) -> np.ndarray:
    steps = rng.standard_normal((n, 3)) * step_sigma
    steps[0] = 0.0  # the configured bias holds at the first sample
    return np.asarray(initial, dtype=float) + np.cumsum(steps, axis=0)


def canonical_xyzw(quat_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4) x y z w quaternions with w >= 0 (q and -q are the same rotation; one form gives stable bytes)."""
    q = np.array(quat_xyzw, dtype=float, copy=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def to_ch110_units(samples: ImuStream | ImuReadings) -> Ch110Record:
    """SI samples (device stamps) to the CH110's units; stamps are floored to whole ms and wrap at 2^32."""
    orientation = Rotation.from_quat(samples.orientation_xyzw)
    yaw_pitch_roll = orientation.as_euler("ZYX", degrees=True)
    stamps = np.asarray(samples.device_stamp_ns, dtype=np.int64)
    return Ch110Record(
        timestamp_ms=np.mod(np.floor_divide(stamps, 1_000_000), 2**32).astype(np.uint32),
        acc_g=np.asarray(samples.accel, dtype=float) / CH110_G_MPS2,
        gyr_dps=np.degrees(np.asarray(samples.gyro, dtype=float)),
        mag_ut=np.array(samples.mag, dtype=float, copy=True),
        euler_deg=yaw_pitch_roll[:, ::-1].copy(),
        quat_wxyz=quat_xyzw_to_wxyz(canonical_xyzw(orientation.as_quat())),
    )


def from_ch110_units(record: Ch110Record) -> ImuReadings:
    """CH110 units back to SI (orientation from the quaternion; stamps as ms * 10^6 ns, not unwrapped)."""
    return ImuReadings(
        device_stamp_ns=np.asarray(record.timestamp_ms, dtype=np.int64) * 1_000_000,
        accel=np.asarray(record.acc_g, dtype=float) * CH110_G_MPS2,
        gyro=np.radians(np.asarray(record.gyr_dps, dtype=float)),
        mag=np.array(record.mag_ut, dtype=float, copy=True),
        orientation_xyzw=canonical_xyzw(quat_wxyz_to_xyzw(record.quat_wxyz).reshape(-1, 4)),
    )

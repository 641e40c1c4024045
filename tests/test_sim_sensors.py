"""Simulated IMU, LIO odometry, clocks and camera timing against analytic answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from shared.frames import Extrinsics, MountPose
from shared.sim.sensors import (
    CH110_G_MPS2,
    PAIRING_BOUND_S,
    CameraTimingConfig,
    ClockConfig,
    ImuConfig,
    SimulatedLioConfig,
    device_stamps_ns,
    from_ch110_units,
    host_receive_ns,
    sample_times_ns,
    simulate_camera_times,
    simulate_imu,
    simulate_lio,
    to_ch110_units,
)
from shared.sim.trajectory import Trajectory, TrajectoryConfig

G = 9.80665
RECTANGLE = [(-3.0, -2.0), (3.0, -2.0), (3.0, 2.0), (-3.0, 2.0)]
EXTRINSICS = Extrinsics()  # IMU 5 cm behind, 2 cm left of and 18 cm above base_link


def noiseless_imu(**overrides) -> ImuConfig:
    values = dict(accel_noise_density=0.0, gyro_noise_density=0.0, accel_bias_random_walk=0.0,
                  gyro_bias_random_walk=0.0, accel_bias_initial=[0.0, 0.0, 0.0], gyro_bias_initial=[0.0, 0.0, 0.0],
                  mag_noise_ut=0.0, orientation_noise_rad=0.0)
    values.update(overrides)
    return ImuConfig(**values)


def exact_lio(**overrides) -> SimulatedLioConfig:
    values = dict(translation_drift_m_per_sqrt_m=0.0, yaw_drift_rad_per_sqrt_m=0.0, yaw_drift_rad_per_sqrt_rad=0.0,
                  position_noise_m=0.0, rotation_noise_rad=0.0, velocity_noise_mps=0.0,
                  angular_velocity_noise_radps=0.0)
    values.update(overrides)
    return SimulatedLioConfig(**values)


@pytest.fixture(scope="module")
def patrol() -> Trajectory:
    # Brisk driving (1 m/s, 0.9 rad/s in corners) with weave and sway: every IMU term is excited.
    return Trajectory.from_loop(RECTANGLE, TrajectoryConfig(nominal_speed_mps=1.0, max_acceleration_mps2=1.0), 25.0)


# IMU -------------------------------------------------------------------------------------
def _integrate(imu, truth, gravity=G):
    """Strapdown integration, second order: mean rate on SO(3), trapezoidal velocity, and
    position exact for an acceleration linear over the step. Returns the worst position (m)
    and rotation (rad) error against the true IMU poses."""
    dt = 1.0 / imu.rate_hz
    steps = Rotation.from_rotvec(0.5 * (imu.gyro[:-1] + imu.gyro[1:]) * dt).as_matrix()
    rotations = np.empty((len(imu), 3, 3))
    rotations[0] = truth.rotation[0].as_matrix()
    for k, step in enumerate(steps):  # body-frame increments compose on the right
        rotations[k + 1] = rotations[k] @ step
    accel = np.einsum("nij,nj->ni", rotations, imu.accel) + [0.0, 0.0, -gravity]
    dv = 0.5 * dt * (accel[:-1] + accel[1:])
    velocity = truth.velocity[0] + np.vstack([np.zeros(3), np.cumsum(dv, axis=0)])
    dp = velocity[:-1] * dt + dt * dt * (accel[:-1] / 3 + accel[1:] / 6)
    position = truth.position[0] + np.vstack([np.zeros(3), np.cumsum(dp, axis=0)])
    rotation_error = (Rotation.from_matrix(rotations).inv() * truth.rotation).magnitude()
    return float(np.linalg.norm(position - truth.position, axis=1).max()), float(rotation_error.max())


def test_integrating_the_noiseless_imu_reproduces_the_trajectory(patrol):
    errors = {}
    for rate in (200.0, 400.0):
        imu = simulate_imu(patrol, EXTRINSICS, noiseless_imu(rate_hz=rate), 25.0, 0)
        truth = patrol.frame_state(imu.t_true_ns * 1e-9, EXTRINSICS.T_base_imu())
        errors[rate] = _integrate(imu, truth)
    # 25 s of driving, two laps of corners. The scheme's own error is about 0.2 mm and 2e-4 deg at
    # 200 Hz. Any modelling bug is far larger: a missing centripetal lever-arm term (0.9^2 rad/s
    # * 5 cm = 0.04 m/s^2 in every corner) or a 0.1 % gravity error gives decimetres, a body/world
    # frame swap of the gyro gives degrees. Hence 5 mm and 0.005 deg after 25 s.
    position_error, rotation_error = errors[200.0]
    assert position_error < 5e-3 and math.degrees(rotation_error) < 5e-3, errors
    # And what is left is discretisation error only: it falls as dt^2 (4x at twice the rate).
    assert errors[400.0][0] < errors[200.0][0] / 3 and errors[400.0][1] < errors[200.0][1] / 3, errors


def test_imu_at_rest_reads_plus_g_on_z_and_no_rate():
    imu = simulate_imu(Trajectory.stationary(2.0, (1.0, 2.0), 0.7), EXTRINSICS, noiseless_imu(), 2.0, 0)
    np.testing.assert_allclose(imu.accel, np.tile([0.0, 0.0, G], (len(imu), 1)), atol=1e-12)
    np.testing.assert_allclose(imu.gyro, 0.0, atol=1e-15)


def test_a_pitched_imu_at_rest_sees_gravity_along_its_x_axis():
    pitch = math.radians(10.0)  # rotation about +y: the x axis tips down towards -z
    extrinsics = Extrinsics(base_to_imu=MountPose([0.0, 0.0, 0.2], [0.0, 10.0, 0.0]))
    imu = simulate_imu(Trajectory.stationary(1.0), extrinsics, noiseless_imu(), 1.0, 0)
    np.testing.assert_allclose(imu.accel[0], [-G * math.sin(pitch), 0.0, G * math.cos(pitch)], atol=1e-12)


def test_gyro_measures_the_turn_rate_in_the_imu_frame():
    # Constant turn at 0.25 rad/s about +z, IMU mounted upside down (rolled 180 deg): it reads -0.25.
    extrinsics = Extrinsics(base_to_imu=MountPose([0.1, 0.0, 0.2], [180.0, 0.0, 0.0]))
    imu = simulate_imu(Trajectory.circle(4.0, 2.0, 0.5), extrinsics, noiseless_imu(), 4.0, 0)
    np.testing.assert_allclose(imu.gyro, np.tile([0.0, 0.0, -0.25], (len(imu), 1)), atol=1e-12)


@pytest.mark.parametrize("rate", [200.0, 400.0])
def test_white_noise_std_is_density_times_sqrt_rate(rate):
    config = noiseless_imu(rate_hz=rate, accel_noise_density=2e-3, gyro_noise_density=3e-4, mag_noise_ut=0.5)
    imu = simulate_imu(Trajectory.stationary(50.0), EXTRINSICS, config, 50.0, 1)
    for measured, density in ((imu.accel, 2e-3), (imu.gyro, 3e-4)):
        std = measured.std(axis=0)
        np.testing.assert_allclose(std, density * math.sqrt(rate), rtol=0.1)
    np.testing.assert_allclose(imu.mag.std(axis=0), 0.5, rtol=0.1)


def test_bias_random_walk_variance_grows_linearly_with_time():
    rw_accel, rw_gyro, duration = 2e-3, 4e-4, 8.0
    config = noiseless_imu(accel_bias_random_walk=rw_accel, gyro_bias_random_walk=rw_gyro,
                           accel_bias_initial=[0.1, 0.2, 0.3])
    trajectory = Trajectory.stationary(duration)
    rng = np.random.default_rng(5)
    runs = [simulate_imu(trajectory, EXTRINSICS, config, duration, rng) for _ in range(150)]
    np.testing.assert_array_equal(runs[0].accel_bias[0], [0.1, 0.2, 0.3])
    for samples, rw in (([r.accel_bias for r in runs], rw_accel), ([r.gyro_bias for r in runs], rw_gyro)):
        walk = np.stack(samples) - np.stack(samples)[:, :1]  # (runs, N, 3) displacement since t = 0
        for t in (2.0, 8.0):
            k = int(round(t * 200))
            # 450 draws of a zero-mean normal: the variance estimate's own spread is 7 %, so 20 % is 3 sigma.
            np.testing.assert_allclose(np.mean(walk[:, k] ** 2), rw**2 * t, rtol=0.2)
    # The measurement carries the bias: at rest, accel minus gravity is exactly the bias.
    np.testing.assert_allclose(runs[0].accel - [0.0, 0.0, G], runs[0].accel_bias, atol=1e-12)


def test_magnetometer_and_ahrs_follow_the_heading():
    yaw = math.radians(60.0)
    config = noiseless_imu(magnetic_field_ut=[20.0, 0.0, -40.0], ahrs_yaw_offset_rad=math.radians(15.0))
    imu = simulate_imu(Trajectory.stationary(1.0, yaw_rad=yaw), EXTRINSICS, config, 1.0, 0)
    # North (map +x) appears at -60 deg in the robot's frame.
    np.testing.assert_allclose(imu.mag[0], [20.0 * math.cos(yaw), -20.0 * math.sin(yaw), -40.0], atol=1e-12)
    ahrs_yaw = Rotation.from_quat(imu.orientation_xyzw[0]).as_euler("ZYX")[0]
    assert ahrs_yaw == pytest.approx(yaw - math.radians(15.0), abs=1e-12)


def test_ch110_units_and_round_trips(patrol):
    imu = simulate_imu(patrol, EXTRINSICS, ImuConfig(), 10.0, 2)
    record = to_ch110_units(imu)
    assert record.timestamp_ms.dtype == np.uint32
    np.testing.assert_array_equal(record.timestamp_ms, imu.device_stamp_ns // 1_000_000)
    np.testing.assert_allclose(record.acc_g * CH110_G_MPS2, imu.accel, rtol=1e-15)
    np.testing.assert_allclose(np.radians(record.gyr_dps), imu.gyro, rtol=1e-15)
    w, x, y, z = record.quat_wxyz.T
    assert np.all(w >= 0)
    roll, pitch, yaw = np.radians(record.euler_deg).T
    np.testing.assert_allclose(yaw, np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)), atol=1e-12)
    np.testing.assert_allclose(roll, np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)), atol=1e-12)
    np.testing.assert_allclose(pitch, np.arcsin(2 * (w * y - x * z)), atol=1e-12)

    back = from_ch110_units(record)  # SI again: exact but for the stamps' ms resolution
    np.testing.assert_allclose(back.accel, imu.accel, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(back.gyro, imu.gyro, rtol=1e-14, atol=1e-18)
    np.testing.assert_array_equal(back.mag, imu.mag)
    np.testing.assert_allclose(back.orientation_xyzw, imu.orientation_xyzw, atol=1e-15)
    assert np.all((imu.device_stamp_ns - back.device_stamp_ns >= 0) & (imu.device_stamp_ns - back.device_stamp_ns < 1_000_000))
    again = to_ch110_units(back)  # and CH110 -> SI -> CH110
    np.testing.assert_array_equal(again.timestamp_ms, record.timestamp_ms)
    for name in ("acc_g", "gyr_dps", "mag_ut", "euler_deg", "quat_wxyz"):
        np.testing.assert_allclose(getattr(again, name), getattr(record, name), rtol=1e-14, atol=1e-12, err_msg=name)


def test_ch110_at_rest_reads_one_g():
    imu = simulate_imu(Trajectory.stationary(0.1), EXTRINSICS, noiseless_imu(), 0.1, 0)
    np.testing.assert_allclose(to_ch110_units(imu).acc_g, np.tile([0.0, 0.0, G / CH110_G_MPS2], (len(imu), 1)), atol=1e-15)


# LIO -------------------------------------------------------------------------------------
def test_exact_lio_is_the_ground_truth_body_pose_in_camera_init(patrol):
    clock = ClockConfig(offset_s=523.25, drift_ppm=40.0, latency_s=0.04, latency_jitter_s=0.02)
    lio = simulate_lio(patrol, EXTRINSICS, exact_lio(clock=clock), 20.0, 3)
    T_base_imu = EXTRINSICS.T_base_imu()
    T_map_init = patrol.frame_state(0.0, T_base_imu).pose(0)
    assert T_map_init.distance_to(patrol.pose(0.0) @ T_base_imu)[0] < 1e-12
    assert lio.frame_id == "camera_init" and lio.child_frame_id == "body"
    truth = patrol.frame_state(lio.t_true_ns * 1e-9, T_base_imu)
    for k, pose in enumerate(lio.poses):
        expected = T_map_init.inverse() @ truth.pose(k)
        dt, dr = pose.distance_to(expected)
        assert dt < 1e-9 and dr < 1e-9
        dt, dr = (lio.T_map_camera_init @ pose).distance_to(truth.pose(k))  # and back to the map
        assert dt < 1e-9 and dr < 1e-9
    np.testing.assert_allclose(lio.linear_velocity, truth.rotation.inv().apply(truth.velocity), atol=1e-12)
    np.testing.assert_allclose(lio.angular_velocity, truth.rotation.inv().apply(truth.angular_velocity), atol=1e-12)
    # 10 Hz, stamped at scan end (the first scan ends at 0.1 s), in the LiDAR's own clock.
    np.testing.assert_array_equal(lio.t_true_ns, np.arange(1, 201) * 100_000_000)
    expected_stamp = lio.t_true_ns + 523_250_000_000 + np.round(lio.t_true_ns * 40e-6).astype(np.int64)
    np.testing.assert_array_equal(lio.device_stamp_ns, expected_stamp)
    latency = lio.host_receive_ns - lio.t_true_ns
    assert latency.min() >= 20_000_000 and latency.max() <= 60_000_000 + len(lio)


def test_lio_drift_is_a_random_walk_in_distance_travelled():
    drift, yaw_drift, speed = 0.05, 0.01, 1.0
    config = exact_lio(translation_drift_m_per_sqrt_m=drift, yaw_drift_rad_per_sqrt_m=yaw_drift)
    trajectory = Trajectory.straight(16.0, speed)
    no_imu_arm = Extrinsics(base_to_imu=MountPose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    rng = np.random.default_rng(11)
    runs = [simulate_lio(trajectory, no_imu_arm, config, 16.0, rng) for _ in range(300)]
    yaw_error = np.stack([Rotation.from_quat(r.orientation_xyzw).as_euler("ZYX")[:, 0] for r in runs])
    for seconds in (4.0, 16.0):
        k = int(seconds * 10) - 1
        distance = speed * seconds
        # Heading error is the sum of independent per-scan errors: variance yaw_drift^2 * distance.
        np.testing.assert_allclose(np.mean(yaw_error[:, k] ** 2), yaw_drift**2 * distance, rtol=0.2)
    # Position error grows with distance (and faster than sqrt once heading errors bend the path).
    sq_error = np.stack([((r.position - r.true_position) ** 2).sum(axis=1) for r in runs]).mean(axis=0)
    assert sq_error[39] > 3 * drift**2 * 4.0 * 0.8
    assert sq_error[159] > 3.5 * sq_error[39]


def test_lio_translation_drift_alone_has_the_configured_density():
    drift = 0.05
    config = exact_lio(translation_drift_m_per_sqrt_m=drift)
    no_imu_arm = Extrinsics(base_to_imu=MountPose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    trajectory = Trajectory.straight(9.0, 1.0)
    rng = np.random.default_rng(12)
    runs = [simulate_lio(trajectory, no_imu_arm, config, 9.0, rng) for _ in range(300)]
    sq_error = np.stack([((r.position - r.true_position) ** 2).sum(axis=1) for r in runs]).mean(axis=0)
    # Three axes, each a random walk of variance drift^2 per metre.
    np.testing.assert_allclose(sq_error[[29, 89]], 3 * drift**2 * np.array([3.0, 9.0]), rtol=0.2)


def test_lio_does_not_drift_while_standing_still():
    config = exact_lio(translation_drift_m_per_sqrt_m=0.05, yaw_drift_rad_per_sqrt_m=0.01, yaw_drift_rad_per_sqrt_rad=0.01)
    lio = simulate_lio(Trajectory.stationary(5.0, (1.0, 1.0), 0.3), EXTRINSICS, config, 5.0, 4)
    np.testing.assert_allclose(lio.position, 0.0, atol=1e-12)
    np.testing.assert_allclose(lio.orientation_xyzw, np.tile([0, 0, 0, 1.0], (len(lio), 1)), atol=1e-12)


# clocks and camera -----------------------------------------------------------------------
def test_device_stamps_apply_offset_and_drift_and_never_go_backwards():
    t = sample_times_ns(200.0, 100.0)
    exact = device_stamps_ns(t, ClockConfig(offset_s=-3.5, drift_ppm=250.0), np.random.default_rng(0))
    np.testing.assert_array_equal(exact, t - 3_500_000_000 + np.round(t * 250e-6).astype(np.int64))
    # Jitter twice the sample period would reorder raw stamps; they stay strictly increasing.
    jittery = device_stamps_ns(t, ClockConfig(jitter_s=0.01), np.random.default_rng(0))
    assert np.all(np.diff(jittery) > 0) and np.all(jittery >= t - 0.06e9)
    # Jitter well below the period is plain white noise of the configured size.
    small = device_stamps_ns(t, ClockConfig(offset_s=1.0, jitter_s=2e-4), np.random.default_rng(0)) - t - 1_000_000_000
    np.testing.assert_allclose([small.mean(), small.std()], [0.0, 2e5], atol=0.03 * 2e5)


def test_host_receive_is_never_before_the_sample_and_stays_in_order():
    clock = ClockConfig(latency_s=0.004, latency_jitter_s=0.004)  # uniform 0-8 ms
    t = sample_times_ns(400.0, 20.0)  # 2.5 ms apart: raw arrivals would often swap
    host = host_receive_ns(t, clock, np.random.default_rng(1))
    assert np.all(host >= t) and np.all(np.diff(host) > 0)
    assert (host - t).max() <= 8_000_001
    # Slower than the spread, nothing needs reordering and the delay is the configured one.
    t = sample_times_ns(50.0, 200.0)
    delay = host_receive_ns(t, clock, np.random.default_rng(2)) - t
    assert delay.min() >= 0 and delay.max() <= 8_000_000
    np.testing.assert_allclose([delay.mean(), delay.std()], [4e6, 8e6 / math.sqrt(12)], rtol=0.05)
    with pytest.raises(ValueError, match="latency_jitter_s"):
        ClockConfig(latency_s=0.001, latency_jitter_s=0.002)


def test_camera_frames_pair_within_the_bound_at_30_hz():
    config = CameraTimingConfig(clock=ClockConfig(offset_s=2.0, jitter_s=5e-4, latency_s=0.03, latency_jitter_s=0.01))
    frames = simulate_camera_times(config, 10.0, 7)
    assert len(frames) == 301
    np.testing.assert_allclose(np.diff(frames.t_true_ns), 1e9 / 30, atol=1)
    gap = np.abs(frames.depth_stamp_ns - frames.color_stamp_ns)
    assert gap.max() < PAIRING_BOUND_S * 1e9 and gap.mean() > 1e6  # a few ms apart, not identical
    assert np.all(np.diff(frames.color_stamp_ns) > 0) and np.all(np.diff(frames.depth_stamp_ns) > 0)
    assert np.all(frames.host_receive_ns >= np.maximum(frames.t_true_ns, frames.t_true_depth_ns))
    assert abs(np.median(frames.color_stamp_ns - frames.t_true_ns) - 2e9) < 1e6


def test_dropped_frames_leave_gaps_in_the_frame_numbers():
    frames = simulate_camera_times(CameraTimingConfig(dropped_fraction=0.2), 100.0, 8)
    n = 3001
    assert abs(len(frames) - 0.8 * n) < 4 * math.sqrt(n * 0.2 * 0.8)
    assert np.all(np.diff(frames.frame_number) >= 1) and np.diff(frames.frame_number).max() > 1
    np.testing.assert_allclose(frames.t_true_ns, frames.frame_number * 1e9 / 30, rtol=0, atol=1)


def test_same_seed_gives_identical_streams_and_another_seed_does_not(patrol):
    def streams(seed):
        return (simulate_imu(patrol, EXTRINSICS, ImuConfig(), 5.0, seed),
                simulate_lio(patrol, EXTRINSICS, SimulatedLioConfig(), 5.0, np.random.default_rng(seed)),
                simulate_camera_times(CameraTimingConfig(dropped_fraction=0.1), 5.0, seed))
    a, b, c = streams(3), streams(3), streams(4)
    for x, y, z in zip(a, b, c):
        for name, value in vars(x).items():
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(value, getattr(y, name), err_msg=name)
        assert not np.array_equal(x.host_receive_ns, z.host_receive_ns)


@pytest.mark.parametrize("make, field_name", [
    (lambda: ImuConfig(rate_hz=100.0), "rate_hz"),
    (lambda: ImuConfig(gyro_noise_density=-1.0), "gyro_noise_density"),
    (lambda: ImuConfig(accel_bias_initial=[0.0, 0.0]), "accel_bias_initial"),
    (lambda: SimulatedLioConfig(translation_drift_m_per_sqrt_m=-0.1), "translation_drift_m_per_sqrt_m"),
    (lambda: SimulatedLioConfig(rate_hz=0.0), "rate_hz"),
    (lambda: ClockConfig(jitter_s=-1e-3), "jitter_s"),
    (lambda: ClockConfig(drift_ppm=float("inf")), "drift_ppm"),
    (lambda: CameraTimingConfig(dropped_fraction=1.5), "dropped_fraction"),
    (lambda: CameraTimingConfig(depth_offset_s=0.06), "depth_offset_s"),
])
def test_bad_sensor_config_values_name_their_field(make, field_name):
    with pytest.raises(ValueError, match=field_name):
        make()


def test_streams_longer_than_the_trajectory_are_refused():
    with pytest.raises(ValueError, match="longer than the trajectory"):
        simulate_imu(Trajectory.stationary(1.0), EXTRINSICS, ImuConfig(), 2.0, 0)

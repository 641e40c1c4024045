"""CameraPoser: exact interpolation on analytic motion, ground truth of the synthetic world,
IMU propagation across odometry gaps, deferral for late odometry, bounded memory."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge_agent.sensors.base import ImuSample, OdometrySample
from edge_agent.sync.poses import IMU_PROPAGATED, INTERPOLATED, UNPOSED, CameraPoser, PoseConfig
from shared.frames import Extrinsics, MountPose
from shared.se3 import Pose
from shared.sim.clocks import ClockConfig, sample_times_ns
from shared.sim.imu import ImuConfig, ImuStream, simulate_imu
from shared.sim.lio import SimulatedLioConfig, OdometryStream, simulate_lio
from shared.sim.scenes import generate_world
from shared.sim.trajectory import Trajectory

needs_gtsam = pytest.mark.skipif(
    importlib.util.find_spec("gtsam") is None,
    reason="gtsam is not installed (no wheels for Python 3.10): IMU propagation is unavailable there",
)

MS = 1_000_000
S = 1_000_000_000
EXTRINSICS = Extrinsics()


# helpers: simulated streams -> edge_agent samples, stamped with their true (host) time ---------------
def odometry_samples(stream: OdometryStream) -> list[OdometrySample]:
    return [OdometrySample(int(d), int(h), int(t), Pose.from_xyzw(p, q), v.copy(), w.copy())
            for t, d, h, p, q, v, w in zip(stream.t_true_ns, stream.device_stamp_ns, stream.host_receive_ns,
                                           stream.position, stream.orientation_xyzw, stream.linear_velocity,
                                           stream.angular_velocity)]


def imu_samples(stream: ImuStream) -> list[ImuSample]:
    return [ImuSample(int(d), int(h), int(t), a.copy(), g.copy())
            for t, d, h, a, g in zip(stream.t_true_ns, stream.device_stamp_ns, stream.host_receive_ns,
                                     stream.accel, stream.gyro)]


def run(poser: CameraPoser, odometry, imu, frame_stamps, frame_latency_ns=30 * MS):
    """Deliver everything in host arrival order, asking for ready estimates after each arrival."""
    events = [(o.host_receive_ns, 0, i) for i, o in enumerate(odometry)]
    events += [(s.host_receive_ns, 1, i) for i, s in enumerate(imu)]
    events += [(int(t) + frame_latency_ns, 2, i) for i, t in enumerate(frame_stamps)]
    out = []
    for now, kind, i in sorted(events):
        if kind == 0:
            poser.add_odometry(odometry[i])
        elif kind == 1:
            poser.add_imu(imu[i])
        else:
            poser.submit(int(frame_stamps[i]))
        out += poser.ready(now)
    return out + poser.flush()


def perfect_lio(trajectory: Trajectory, duration_s: float) -> OdometryStream:
    config = SimulatedLioConfig(translation_drift_m_per_sqrt_m=0.0, yaw_drift_rad_per_sqrt_m=0.0, yaw_drift_rad_per_sqrt_rad=0.0,
                       position_noise_m=0.0, rotation_noise_rad=0.0, velocity_noise_mps=0.0,
                       angular_velocity_noise_radps=0.0, clock=ClockConfig(latency_s=0.04, latency_jitter_s=0.02))
    return simulate_lio(trajectory, EXTRINSICS, config, duration_s, rng=1)


def perfect_imu(trajectory: Trajectory, duration_s: float) -> ImuStream:
    config = ImuConfig(accel_noise_density=0.0, gyro_noise_density=0.0, accel_bias_random_walk=0.0,
                       gyro_bias_random_walk=0.0, accel_bias_initial=[0.0] * 3, gyro_bias_initial=[0.0] * 3,
                       mag_noise_ut=0.0, orientation_noise_rad=0.0, clock=ClockConfig(latency_s=0.003, latency_jitter_s=0.002))
    return simulate_imu(trajectory, EXTRINSICS, config, duration_s, rng=2)


def truth(trajectory: Trajectory, stamp_ns: int) -> Pose:
    return trajectory.pose(stamp_ns / S) @ EXTRINSICS.T_base_camera()


def errors(estimates, trajectory: Trajectory) -> tuple[float, float]:
    """(max translation error m, max rotation error rad) of the posed estimates."""
    worst_t = worst_r = 0.0
    for e in estimates:
        dt, dr = e.T_map_camera.distance_to(truth(trajectory, e.stamp_ns))
        worst_t, worst_r = max(worst_t, dt), max(worst_r, dr)
    return worst_t, worst_r


@pytest.fixture(scope="module")
def office_loop() -> Trajectory:
    return Trajectory.from_loop(generate_world("office", 7).patrol_loop, duration_s=40.0)


# analytic motion: interpolation is exact ---------------------------------------------------------
@pytest.mark.parametrize("velocity, yaw_rate", [((0.5, -0.2, 0.05), 0.0), ((0.0, 0.0, 0.0), 0.8), ((0.3, 0.1, 0.0), -0.6)],
                         ids=["constant-velocity", "yaw-in-place", "both"])
def test_interpolation_is_exact_for_linear_translation_and_constant_yaw_rate(velocity, yaw_rate):
    p0, v = np.array([1.0, 2.0, 0.3]), np.array(velocity)
    tilt = Rotation.from_euler("xy", [0.02, -0.03])  # the body need not be level; the yaw axis stays fixed

    def T_odom_body(t_ns: int) -> Pose:
        t = t_ns / S
        return Pose(Rotation.from_euler("z", yaw_rate * t) * tilt, p0 + v * t)

    odometry = [OdometrySample(t, t, t, T_odom_body(t)) for t in range(100 * MS, 3 * S + 1, 100 * MS)]
    T_map_odom = MountPose([4.0, -1.0, 0.2], [1.0, -2.0, 30.0])
    poser = CameraPoser(PoseConfig(map_to_odom=T_map_odom))
    frames = [int(t) for t in np.linspace(0.1 * S, 3 * S, 97).astype(np.int64) + 12_345]
    estimates = run(poser, odometry, [], frames[:-1])  # the last one would be past the last state
    assert [e.method for e in estimates] == [INTERPOLATED] * len(frames[:-1])
    T_body_camera = EXTRINSICS.T_imu_camera()
    assert np.linalg.norm(T_body_camera.translation) > 0.8  # the camera sits on its mast, far from the IMU
    for e in estimates:
        expected = T_map_odom.pose() @ T_odom_body(e.stamp_ns) @ T_body_camera
        dt, dr = e.T_map_camera.distance_to(expected)
        assert dt < 1e-9 and dr < 1e-9, (e.stamp_ns, dt, dr)
        assert e.gap_ns == 100 * MS
        assert e.T_odom_body.distance_to(T_odom_body(e.stamp_ns))[0] < 1e-9


def test_constant_velocity_from_the_simulated_lio_matches_the_trajectory_exactly():
    trajectory = Trajectory.straight(5.0, 0.7, start_xy=(1.0, -2.0), heading_rad=0.4)
    lio = perfect_lio(trajectory, 5.0)
    poser = CameraPoser(PoseConfig(), T_map_odom=lio.T_map_camera_init)
    frames = sample_times_ns(30.0, 4.9, start_s=0.1)
    estimates = run(poser, odometry_samples(lio), [], frames)
    assert all(e.method == INTERPOLATED for e in estimates)
    worst_t, worst_r = errors(estimates, trajectory)
    assert worst_t < 1e-9 and worst_r < 1e-9


# the synthetic world: within 5 mm and 0.2 degrees of ground truth with 10 Hz odometry --------------
def test_interpolated_camera_poses_match_the_synthetic_world(office_loop):
    duration = 40.0
    lio = perfect_lio(office_loop, duration)
    poser = CameraPoser(T_map_odom=lio.T_map_camera_init)
    frames = sample_times_ns(30.0, duration)
    estimates = run(poser, odometry_samples(lio), imu_samples(perfect_imu(office_loop, duration)), frames)
    assert [e.stamp_ns for e in estimates] == list(frames)
    first_state = int(lio.t_true_ns[0])
    assert all(e.method == UNPOSED and "before the first odometry" in e.reason for e in estimates if e.stamp_ns < first_state)
    posed = [e for e in estimates if e.stamp_ns >= first_state]
    assert posed and all(e.method == INTERPOLATED for e in posed)
    worst_t, worst_r = errors(posed, office_loop)
    print(f"interpolation vs ground truth: max {worst_t * 1e3:.3f} mm, {np.degrees(worst_r):.4f} deg")
    assert worst_t < 0.005 and np.degrees(worst_r) < 0.2
    assert poser.stats.interpolated == len(posed) and poser.stats.unposed == len(estimates) - len(posed)


# gaps: IMU propagation within limits, unposed beyond them --------------------------------------------
def with_gap(odometry: list[OdometrySample], start_s: float, length_s: float) -> list[OdometrySample]:
    return [o for o in odometry if not start_s * S < o.stamp_ns < (start_s + length_s) * S]


@pytest.fixture(scope="module")
def loop_streams(office_loop):
    lio = perfect_lio(office_loop, 30.0)
    return lio, odometry_samples(lio), imu_samples(perfect_imu(office_loop, 30.0))


@needs_gtsam
def test_a_short_gap_is_bridged_by_imu_propagation(office_loop, loop_streams):
    lio, odometry, imu = loop_streams
    gap_start = 21.0  # driving at about 0.5 m/s; no state in (21.0, 21.5): 0.5 s between states
    poser = CameraPoser(T_map_odom=lio.T_map_camera_init)
    frames = sample_times_ns(30.0, 23.0, start_s=19.0)
    estimates = run(poser, with_gap(odometry, gap_start, 0.45), imu, frames)
    inside = [e for e in estimates if gap_start * S < e.stamp_ns < (gap_start + 0.5) * S]
    assert len(inside) == 14 and all(e.method == IMU_PROPAGATED for e in inside)
    assert all(e.method == INTERPOLATED for e in estimates if e not in inside)
    assert max(e.gap_ns for e in inside) < 0.5 * S
    worst_t, worst_r = errors(inside, office_loop)
    print(f"IMU propagation over <= 0.5 s vs ground truth: max {worst_t * 1e3:.3f} mm, {np.degrees(worst_r):.4f} deg")
    # Noiseless IMU, exact start state: only the midpoint rule's discretisation remains (jerk * dt^2 * T, far
    # under a millimetre) and the gravity direction averaged at rest (exact here).
    assert worst_t < 0.001 and np.degrees(worst_r) < 0.01
    assert "accelerometer at rest" in poser.stats.gravity_source


@needs_gtsam
def test_a_short_gap_with_a_realistic_imu_stays_within_two_centimetres(office_loop, loop_streams):
    lio, odometry, _ = loop_streams
    ch110 = ImuConfig(clock=ClockConfig(latency_s=0.003, latency_jitter_s=0.002))  # default noise and biases
    imu = imu_samples(simulate_imu(office_loop, EXTRINSICS, ch110, 30.0, rng=5))
    poser = CameraPoser(T_map_odom=lio.T_map_camera_init)
    estimates = run(poser, with_gap(odometry, 21.0, 0.45), imu, sample_times_ns(30.0, 21.49, start_s=21.01))
    assert len(estimates) == 14 and all(e.method == IMU_PROPAGATED for e in estimates)
    worst_t, worst_r = errors(estimates, office_loop)
    print(f"IMU propagation with CH110 noise and bias: max {worst_t * 1e3:.3f} mm, {np.degrees(worst_r):.4f} deg")
    # Zero-bias integration: the accelerometer bias (|b| = 0.039 m/s^2) gives b T^2 / 2 = 5 mm after 0.5 s, and up
    # to as much again where the rest-time gravity estimate absorbed it in a heading that has since turned;
    # white noise adds about 1.5e-3 * T^1.5 / sqrt(3) = 0.3 mm. 2 cm keeps a factor of two.
    assert worst_t < 0.02 and np.degrees(worst_r) < 0.2


@needs_gtsam
def test_a_long_gap_leaves_frames_unposed_past_the_propagation_limit(office_loop, loop_streams):
    lio, odometry, imu = loop_streams
    poser = CameraPoser(T_map_odom=lio.T_map_camera_init)
    frames = sample_times_ns(30.0, 24.0, start_s=20.0)
    estimates = run(poser, with_gap(odometry, 21.0, 2.0), imu, frames)
    by_time = {e.stamp_ns: e for e in estimates}
    for t, e in by_time.items():
        if 21.0 * S < t <= 21.5 * S:
            assert e.method == IMU_PROPAGATED
        elif 21.5 * S < t < 23.0 * S:
            assert e.method == UNPOSED and e.T_map_camera is None and "exceeds max_propagation_s" in e.reason
            assert e.gap_ns == t - 21 * S
        else:
            assert e.method == INTERPOLATED
    assert errors([e for e in estimates if e.posed], office_loop)[0] < 0.003
    assert poser.stats.unposed_reasons["gap_too_long"] == sum(1 for e in estimates if e.method == UNPOSED)


def test_without_gtsam_gap_frames_are_unposed_with_the_reason(monkeypatch, loop_streams):
    lio, odometry, imu = loop_streams
    monkeypatch.setitem(sys.modules, "gtsam", None)  # `import gtsam` now raises ImportError
    poser = CameraPoser(T_map_odom=lio.T_map_camera_init)
    frames = sample_times_ns(30.0, 22.0, start_s=20.5)
    estimates = run(poser, with_gap(odometry, 21.0, 0.45), imu, frames)
    gap = [e for e in estimates if 21.0 * S < e.stamp_ns < 21.5 * S]
    assert gap and all(e.method == UNPOSED and "gtsam is not installed" in e.reason for e in gap)
    assert all(e.method == INTERPOLATED for e in estimates if e not in gap)


@needs_gtsam
def test_zero_twist_falls_back_to_the_finite_difference_velocity(office_loop, loop_streams):
    lio, odometry, imu = loop_streams
    stock_fast_lio = [OdometrySample(o.device_stamp_ns, o.host_receive_ns, o.stamp_ns, o.pose) for o in odometry]
    poser = CameraPoser(T_map_odom=lio.T_map_camera_init)
    estimates = run(poser, with_gap(stock_fast_lio, 21.0, 0.45), imu, sample_times_ns(30.0, 21.49, start_s=21.01))
    assert all(e.method == IMU_PROPAGATED for e in estimates)
    # The backward difference is the mean velocity of the previous 0.1 s: off by acceleration * 0.05 s
    # (<= 0.5 m/s^2 here) for up to 0.5 s, so at most 1.25 cm.
    assert errors(estimates, office_loop)[0] < 0.0125


def test_frames_with_no_odometry_at_all_are_unposed_after_the_wait():
    poser = CameraPoser(PoseConfig(max_wait_s=0.5))
    poser.submit(1 * S)
    assert poser.ready(1 * S + 400 * MS) == []
    [estimate] = poser.ready(1 * S + 500 * MS)
    assert estimate.method == UNPOSED and "no odometry" in estimate.reason


# deferral and memory --------------------------------------------------------------------------------
def test_a_frame_waits_for_its_late_bracketing_state_and_keeps_submit_order():
    poser = CameraPoser(PoseConfig(max_wait_s=0.5))
    poser.add_odometry(OdometrySample(0, 0, 1_000 * MS, Pose.from_yaw([0, 0, 0], 0.0)))
    poser.submit(1_040 * MS)
    poser.submit(1_070 * MS)
    assert poser.ready(1_150 * MS) == [] and poser.pending == 2  # LIO's next scan end (1.1 s) not here yet
    poser.add_odometry(OdometrySample(0, 0, 1_100 * MS, Pose.from_yaw([1.0, 0, 0], 0.1)))
    first, second = poser.ready(1_160 * MS)
    assert (first.stamp_ns, second.stamp_ns) == (1_040 * MS, 1_070 * MS)
    assert first.method == second.method == INTERPOLATED
    assert first.T_odom_body.translation == pytest.approx([0.4, 0, 0])
    assert first.T_odom_body.yaw() == pytest.approx(0.04)


@needs_gtsam
def test_a_frame_past_the_last_state_is_decided_at_the_deadline_not_before():
    poser = CameraPoser(PoseConfig(max_wait_s=0.3))
    poser.add_odometry(OdometrySample(0, 0, 1 * S, Pose()))
    poser.submit(1 * S + 100 * MS)
    assert poser.ready(1 * S + 399 * MS) == []
    [estimate] = poser.ready(1 * S + 400 * MS)
    assert estimate.method == UNPOSED and "IMU samples do not reach the frame" in estimate.reason


def test_memory_stays_bounded_over_a_long_run():
    trajectory = Trajectory.circle(60.0, 2.0, 0.5)
    lio, imu = perfect_lio(trajectory, 60.0), perfect_imu(trajectory, 60.0)
    config = PoseConfig(history_s=2.0)
    poser = CameraPoser(config, T_map_odom=lio.T_map_camera_init)
    odometry, imu_list = odometry_samples(lio), imu_samples(imu)
    frames = sample_times_ns(30.0, 59.0, start_s=0.1)
    largest = [0, 0, 0]
    original_ready = poser.ready

    def watched_ready(now_ns):
        out = original_ready(now_ns)
        odom_n, imu_n = poser.history_sizes
        largest[:] = max(largest[0], odom_n), max(largest[1], imu_n), max(largest[2], poser.pending)
        return out

    poser.ready = watched_ready
    estimates = run(poser, odometry, imu_list, frames)
    assert len(estimates) == len(frames) and all(e.method == INTERPOLATED for e in estimates)
    assert largest[0] <= 2.0 * 10 + 2  # history_s of 10 Hz states, plus the one kept at the cutoff
    assert largest[1] <= (2.0 + 0.5) * 200 + 2  # history_s of 200 Hz samples, trimmed every half second
    assert largest[2] <= 6  # frames wait at most for the next scan end plus the LIO latency


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="max_interpolation_gap_s"):
        PoseConfig(max_interpolation_gap_s=0.0)
    with pytest.raises(ValueError, match="velocity_source"):
        PoseConfig(velocity_source="guess")
    with pytest.raises(ValueError, match="history_s"):
        PoseConfig(history_s=0.5, max_wait_s=0.5)
    with pytest.raises(ValueError, match="odometry sample .* has no host stamp_ns"):
        CameraPoser().add_odometry(OdometrySample(5, 6, None, Pose()))

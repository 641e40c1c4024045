"""The live synthetic robot's sensors (edge_agent/sensors/sim_live.py) over its simulated base:
the base starts at the scene's start pose, free, with the room's walls where the world has them,
and the IMU and LIO streams follow what the base does when driven over its virtual CAN bus."""

from __future__ import annotations

import math
import threading
import time
import uuid

import can
import numpy as np
import pytest

from edge_agent.sensors.base import ColorFrame, ImuSample, OdometrySample
from edge_agent.sensors.sim_live import LiveSimSensors
from shared.scout_mini import protocol as p
from shared.scout_mini.kinematics import PlanarPose
from shared.sim.scenes import generate_world


@pytest.fixture(scope="module")
def office():
    return generate_world("office", 7)


def test_the_base_starts_free_at_the_scenes_start_pose_and_a_step_through_the_wall_is_refused(office):
    live = LiveSimSensors(office, f"live-{uuid.uuid4().hex[:8]}")
    T_map_base, linear, angular = live._read_base()
    np.testing.assert_allclose(T_map_base.translation, live.start_in_map.translation)
    assert linear == angular == 0.0
    assert live.base.model.blocked(PlanarPose(0.0, 0.0, 0.0)) is None
    assert live.base.model.blocked(PlanarPose(0.0, 0.0, math.pi / 2)) is None  # it may turn where it stands
    assert live.base.model.blocked(PlanarPose(20.0, 0.0, 0.0)) == "the wall"


@pytest.mark.slow
def test_driven_forward_the_imu_and_lio_follow_the_base(office):
    channel = f"live-{uuid.uuid4().hex[:8]}"
    live = LiveSimSensors(office, channel, camera_rate_hz=2.0)
    samples, lock = [], threading.Lock()

    def collect(sample) -> None:
        with lock:
            samples.append(sample)

    live.start(collect)
    bus = can.Bus(interface="virtual", channel=channel)  # another node on the base's bus, as the driver is

    def send(value) -> None:
        frame = p.encode(value)
        bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))

    try:
        send(p.ControlModeConfig(p.ControlMode.CAN))
        end = time.monotonic() + 1.5
        while time.monotonic() < end:  # 0.5 m/s: reached after 0.5 s at the base's 1 m/s^2
            send(p.MotionCommand(0.5, 0.0))
            time.sleep(0.02)
        truth = live.base.pose()
    finally:
        bus.shutdown()
        live.stop()
    with lock:
        imu = [s for s in samples if isinstance(s, ImuSample)]
        lio = [s for s in samples if isinstance(s, OdometrySample)]
        color = [s for s in samples if isinstance(s, ColorFrame)]
    assert 0.6 < truth.x < 0.6 + 0.25 and abs(truth.y) < 0.05  # about 1.0 s at 0.5 m/s after the ramp
    assert len(imu) > 100 and len(lio) > 10 and len(color) >= 2
    gyro = np.array([s.angular_velocity for s in imu])
    assert np.abs(gyro).max() < 0.05  # driving straight: no turn beyond bias and noise
    assert max(abs(s.linear_acceleration[2]) for s in imu) > 9.0  # gravity, the IMU level
    # The LIO odometry of the IMU frame moved as far as the base (the IMU's x is the base's forward,
    # in whatever axes the mount gives it: compare distances).
    assert math.hypot(*lio[-1].pose.translation[:2]) == pytest.approx(math.hypot(truth.x, truth.y), abs=0.1)
    assert max(np.linalg.norm(s.linear_velocity) for s in lio) == pytest.approx(0.5, abs=0.05)


@pytest.mark.slow
def test_driven_at_the_wall_the_live_base_stops_there(office):
    """From the office's start pose (heading +x, the east wall 3.9 m ahead, nothing between),
    5 s at 1 m/s: the base stops with its front at the wall instead of passing through."""
    channel = f"live-{uuid.uuid4().hex[:8]}"
    live = LiveSimSensors(office, channel, camera_rate_hz=1.0)
    live.start(lambda sample: None)
    bus = can.Bus(interface="virtual", channel=channel)

    def send(value) -> None:
        frame = p.encode(value)
        bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))

    try:
        send(p.ControlModeConfig(p.ControlMode.CAN))
        end = time.monotonic() + 5.5
        while time.monotonic() < end:
            send(p.MotionCommand(1.0, 0.0))
            time.sleep(0.02)
        T_map_base, linear, _ = live._read_base()
    finally:
        bus.shutdown()
        live.stop()
    wall_x = office.room.size[0] / 2.0
    front = T_map_base.translation[0] + 0.306 * math.cos(T_map_base.yaw())
    assert live.base.model.blocked_by == "the wall" and live.base.model.blocked_steps > 0
    assert wall_x - 0.1 < front <= wall_x + 1e-6 and linear == 0.0

"""shared/scout_mini: AgileX protocol V2 frames against frames built by hand, the clamping of motion
commands, and the skid-steer kinematics.

The expected bytes are written out here with struct (big-endian, '>'), from the protocol as
ugv_sdk's agilex_protocol_v2.h lays it out, independently of the DBC file they check."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest

from shared.scout_mini import protocol as p
from shared.scout_mini.kinematics import PlanarPose, WheelOdometryIntegrator, advance, body_velocity, int32_step, wheel_speeds

# (value, CAN id, the 8 data bytes built by hand)
HAND_BUILT = [
    (p.MotionCommand(0.5, -0.25), 0x111, struct.pack(">hhhh", 500, -250, 0, 0)),
    (p.MotionCommand(-1.234, 2.5, 0.001, -0.002), 0x111, struct.pack(">hhhh", -1234, 2500, 1, -2)),
    (p.LightCommand(1, p.LightMode.CUSTOM, 80, p.LightMode.CONST_ON, 0, count=9), 0x121,
     struct.pack(">BBBBBxxB", 1, 3, 80, 1, 0, 9)),
    (p.SystemState(p.VehicleState.NORMAL, p.ControlMode.CAN, 25.3, 0x0105, count=42), 0x211,
     struct.pack(">BBHHxB", 0, 1, 253, 0x0105, 42)),
    (p.SystemState(p.VehicleState.ESTOP, p.ControlMode.RC, 22.1, 0xFFFF, count=255), 0x211,
     struct.pack(">BBHHxB", 1, 0, 221, 0xFFFF, 255)),
    (p.MotionState(-1.234, 0.785), 0x221, struct.pack(">hhhh", -1234, 785, 0, 0)),
    (p.LightState(0, p.LightMode.BREATH, 0, p.LightMode.CONST_OFF, 0, count=200), 0x231,
     struct.pack(">BBBBBxxB", 0, 2, 0, 0, 0, 200)),
    (p.ActuatorHighSpeed(1, rpm=-3000, current_a=12.3, pulse_count=-123456), 0x251, struct.pack(">hhi", -3000, 123, -123456)),
    (p.ActuatorHighSpeed(4, rpm=2750, current_a=-0.5, pulse_count=2**31 - 1), 0x254, struct.pack(">hhi", 2750, -5, 2**31 - 1)),
    (p.ActuatorHighSpeed(8, rpm=1, current_a=0.1, pulse_count=-(2**31)), 0x258, struct.pack(">hhi", 1, 1, -(2**31))),
    (p.ActuatorLowSpeed(2, driver_voltage=24.8, driver_temp_c=41, motor_temp_c=-5, driver_state=0x02), 0x262,
     struct.pack(">HhbBxx", 248, 41, -5, 2)),
    (p.WheelOdometry(-1500, 2**31 - 1), 0x311, struct.pack(">ii", -1500, 2**31 - 1)),
    (p.WheelOdometry(123456789, -987654321), 0x311, struct.pack(">ii", 123456789, -987654321)),
    (p.BmsBasic(87, 98, 25.6, -3.2, 31.5), 0x361, struct.pack(">BBhhh", 87, 98, 256, -32, 315)),
    (p.ControlModeConfig(p.ControlMode.CAN), 0x421, struct.pack(">B7x", 1)),
]


def numbers(value) -> tuple:
    return dataclasses.astuple(value)


@pytest.mark.parametrize("value, can_id, data", HAND_BUILT, ids=lambda x: type(x).__name__ if dataclasses.is_dataclass(x) else None)
def test_every_frame_type_encodes_to_the_hand_built_bytes(value, can_id, data):
    assert p.encode(value) == (can_id, data)


@pytest.mark.parametrize("value, can_id, data", HAND_BUILT, ids=lambda x: type(x).__name__ if dataclasses.is_dataclass(x) else None)
def test_every_hand_built_frame_decodes_to_its_values(value, can_id, data):
    decoded = p.decode(can_id, data)
    assert type(decoded) is type(value)
    assert numbers(decoded) == pytest.approx(numbers(value), abs=1e-9)


def test_the_table_covers_every_frame_type_of_the_protocol():
    covered = {type(value) for value, _, _ in HAND_BUILT}
    assert covered == set(p.Frame.__args__)  # type: ignore[attr-defined]
    dbc_ids = {m.frame_id for m in p.database().messages}
    assert {0x111, 0x121, 0x211, 0x221, 0x231, 0x311, 0x361, 0x421} | set(range(0x251, 0x259)) | set(range(0x261, 0x269)) == dbc_ids


def test_motion_commands_at_the_limits_pass_and_past_them_are_clamped():
    # the SCOUT MINI's limits: 3.0 m/s, 2.5235 rad/s, which the 0.001 step holds as 2.523 (never above)
    at_limits = p.encode_motion(p.MAX_LINEAR_MPS, -2.523)
    assert at_limits == (0x111, struct.pack(">hhhh", 3000, -2523, 0, 0))
    assert p.encode_motion(5.0, 10.0) == (0x111, struct.pack(">hhhh", 3000, 2523, 0, 0))
    assert p.encode_motion(-7.5, -p.MAX_ANGULAR_RPS) == (0x111, struct.pack(">hhhh", -3000, -2523, 0, 0))
    assert p.encode_motion(0.0004, -0.0006) == (0x111, struct.pack(">hhhh", 0, -1, 0, 0))
    clamped = p.clamp_motion(9.0, -9.0)
    assert (clamped.linear_mps, clamped.angular_rps) == (3.0, -2.523)
    for bad in (math.nan, math.inf, "1", None, True):
        with pytest.raises(ValueError, match="finite number"):
            p.encode_motion(bad, 0.0)  # type: ignore[arg-type]


def test_decode_ignores_other_ids_and_names_a_short_frame():
    assert p.decode(0x123, bytes(8)) is None
    with pytest.raises(ValueError, match=r"SystemState \(0x211\) with 3 data bytes"):
        p.decode(0x211, bytes(3))
    with pytest.raises(ValueError, match="MotionState cannot carry"):
        p.encode(p.MotionState(40.0, 0.0))  # beyond int16 mm/s
    with pytest.raises(ValueError, match="motor must be 1..8"):
        p.encode(p.ActuatorHighSpeed(9, 0, 0.0, 0))


def test_error_bits_are_named_and_only_the_warning_leaves_the_base_drivable():
    assert p.error_names(0) == []
    assert p.error_names(0x0007) == ["battery under-voltage failure", "battery under-voltage warning", "remote control link lost"]
    assert p.error_names(0x0100) == ["error bit 8"]
    assert p.blocking_errors(p.WARNING_MASK) == 0 and p.blocking_errors(0x0003) == 0x0001


def test_skid_steer_kinematics():
    track = p.TRACK_WIDTH_M
    assert wheel_speeds(0.5, 0.0, track) == (0.5, 0.5)
    left, right = wheel_speeds(0.2, 1.0, track)
    assert body_velocity(left, right, track) == pytest.approx((0.2, 1.0))
    straight = advance(PlanarPose(yaw=math.pi / 2), 1.0, 1.0, track)
    assert (straight.x, straight.y, straight.yaw) == pytest.approx((0.0, 1.0, math.pi / 2))
    # a quarter circle of radius 1 m: the wheels travel (1 -+ B/2) * pi / 2
    quarter = advance(PlanarPose(), (1 - track / 2) * math.pi / 2, (1 + track / 2) * math.pi / 2, track)
    assert (quarter.x, quarter.y, quarter.yaw) == pytest.approx((1.0, 1.0, math.pi / 2))
    spin = advance(PlanarPose(), -track / 2 * math.pi, track / 2 * math.pi, track)
    assert (spin.x, spin.y, spin.yaw) == pytest.approx((0.0, 0.0, math.pi), abs=1e-12)


def test_wheel_counters_wrap_and_a_reset_moves_nothing():
    assert int32_step(2**31 - 10, -(2**31) + 5) == 15
    assert int32_step(5, -3) == -8
    odometry = WheelOdometryIntegrator(p.TRACK_WIDTH_M, max_step_m=0.5)
    assert not odometry.update(2**31 - 200, 2**31 - 200)  # the first frame is the reference
    assert odometry.update(-(2**31) + 99, -(2**31) + 99)  # +0.299 m across the wrap
    assert (odometry.pose.x, odometry.distance_m) == pytest.approx((0.299, 0.299))
    assert not odometry.update(0, 0)  # the base restarted: a jump of 2^31 mm is no travel
    assert odometry.resets == 1 and odometry.pose.x == pytest.approx(0.299)
    assert odometry.update(100, 100) and odometry.pose.x == pytest.approx(0.399)

"""AgileX protocol V2, the SCOUT MINI's CAN protocol: its frames as typed values.

The frames themselves are data: `agilex_v2.dbc` beside this file (ids, byte layout, big-endian
fields, scaling), read with cantools. This module pairs each DBC message with a frozen
dataclass whose fields are the message's signals, and adds the facts of the hardware that a
frame layout does not hold. Sources (facts, not code):

- frame ids and layouts: westonrobot/ugv_sdk src/protocol_v2/agilex_protocol_v2.h (every 16- and
  32-bit field is stored high byte first); scaling and signedness: src/protocol_v2/agilex_msg_parser_v2.c
  (velocities / 1000, battery voltage * 0.1, actuator current * 0.1, BMS voltage, current and
  temperature * 0.1, odometry in mm as int32);
- control modes and vehicle states: ugv_sdk include/ugv_sdk/details/interface/agilex_types.h;
- speed limits: ugv_sdk include/ugv_sdk/details/protocol_v1/robot_limits.hpp (`ScoutMiniLimits`);
- the base's 500 ms command timeout and the 20 ms frame period: the AgileX user manuals' frame
  tables (control frame: cycle 20 ms, receive-timeout 500 ms), and ugv_sdk include/ugv_sdk/agilex_base.hpp
  (a 50 Hz command loop, `timeout_ms_ = 500`);
- error-code bits: the "fault information description" of the AgileX V2 manuals (byte 5 of 0x211,
  the low byte of the big-endian code: bit 0 battery under-voltage failure, bit 1 battery
  under-voltage warning, bit 2 remote-control link lost); other bits are reported by number;
- the track width: agilexrobotics/scout_ros scout_description/urdf/scout_mini.xacro (`track`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple, Union

DBC_PATH = Path(__file__).with_name("agilex_v2.dbc")
BITRATE = 500_000
"""The SCOUT MINI's CAN bit rate (AgileX manual: CAN 2.0B at 500 kbit/s)."""
MAX_LINEAR_MPS = 3.0
"""The SCOUT MINI's top speed (ugv_sdk robot_limits.hpp, ScoutMiniLimits); commands are clamped to it."""
MAX_ANGULAR_RPS = 2.5235
"""The SCOUT MINI's top rotation rate (ugv_sdk robot_limits.hpp, ScoutMiniLimits)."""
TRACK_WIDTH_M = 0.416503
"""Distance between the left and right wheels (scout_mini.xacro). A skid-steer base turns less
than this predicts on grippy floors: calibrate the effective value (deploy/jetson/scout_mini.md)."""
MOTION_COMMAND_TIMEOUT_S = 0.5
"""The base stops by itself when no 0x111 arrives for this long."""
FEEDBACK_PERIOD_S = 0.02
"""The base sends 0x211, 0x221 and 0x311 every 20 ms (50 Hz)."""
ACTUATOR_COUNT = 8
"""Actuator frames the protocol defines (0x251-0x258 and 0x261-0x268); a SCOUT MINI uses motors 1-4."""


class ControlMode(IntEnum):
    """Who drives the base (0x211 byte 1, 0x421 byte 0)."""

    RC = 0
    """The remote controller (also the state before any 0x421)."""
    CAN = 1
    """Commands over CAN: the mode this driver asks for."""
    UART = 2


class VehicleState(IntEnum):
    """0x211 byte 0."""

    NORMAL = 0
    ESTOP = 1
    EXCEPTION = 2


class LightMode(IntEnum):
    """Front and rear light modes of 0x121 / 0x231 (agilex_types.h)."""

    CONST_OFF = 0
    CONST_ON = 1
    BREATH = 2
    CUSTOM = 3


ERROR_BITS = {0: "battery under-voltage failure", 1: "battery under-voltage warning", 2: "remote control link lost"}
"""Named bits of the 16-bit 0x211 error code (bit 0 is the lowest bit of byte 5)."""
WARNING_MASK = 1 << 1
"""Bits that warn but leave the base drivable (the under-voltage warning: the buzzer sounds, it still drives)."""


def error_names(error_code: int) -> list[str]:
    """Every set bit of `error_code`, by name where the manual names it, else 'error bit N'."""
    return [ERROR_BITS.get(bit, f"error bit {bit}") for bit in range(16) if error_code >> bit & 1]


def blocking_errors(error_code: int) -> int:
    """The bits of `error_code` that are faults, not warnings."""
    return error_code & ~WARNING_MASK & 0xFFFF


# frames as values --------------------------------------------------------------------------
@dataclass(frozen=True)
class MotionCommand:
    """0x111, host -> base."""

    linear_mps: float
    angular_rps: float
    """Counter-clockwise positive, seen from above."""
    lateral_mps: float = 0.0
    steering_rad: float = 0.0


@dataclass(frozen=True)
class LightCommand:
    """0x121, host -> base."""

    enable_cmd_ctrl: int
    """1: the host controls the lights; 0: the base does."""
    front_mode: int
    front_custom: int
    rear_mode: int
    rear_custom: int
    count: int = 0


@dataclass(frozen=True)
class SystemState:
    """0x211, base -> host."""

    vehicle_state: int
    control_mode: int
    battery_voltage: float
    """Volts."""
    error_code: int
    count: int = 0
    """Rolling 0-255 counter."""


@dataclass(frozen=True)
class MotionState:
    """0x221, base -> host: the measured velocities."""

    linear_mps: float
    angular_rps: float
    lateral_mps: float = 0.0
    steering_rad: float = 0.0


@dataclass(frozen=True)
class LightState:
    """0x231, base -> host: the layout of 0x121."""

    enable_cmd_ctrl: int
    front_mode: int
    front_custom: int
    rear_mode: int
    rear_custom: int
    count: int = 0


@dataclass(frozen=True)
class ActuatorHighSpeed:
    """0x251 + motor - 1, base -> host."""

    motor: int
    """1-8 (the frame id says which)."""
    rpm: int
    current_a: float
    pulse_count: int
    """Encoder pulses, int32."""


@dataclass(frozen=True)
class ActuatorLowSpeed:
    """0x261 + motor - 1, base -> host."""

    motor: int
    driver_voltage: float
    driver_temp_c: int
    motor_temp_c: int
    driver_state: int
    """Driver status bits."""


@dataclass(frozen=True)
class WheelOdometry:
    """0x311, base -> host: cumulative wheel travel, forward positive."""

    left_wheel_mm: int
    right_wheel_mm: int


@dataclass(frozen=True)
class BmsBasic:
    """0x361, base -> host."""

    soc_pct: int
    soh_pct: int
    voltage: float
    current_a: float
    temperature_c: float


@dataclass(frozen=True)
class ControlModeConfig:
    """0x421, host -> base: `ControlMode.CAN` asks for CAN command mode."""

    mode: int
    """The ControlMode asked for."""


Frame = Union[MotionCommand, LightCommand, SystemState, MotionState, LightState, ActuatorHighSpeed,
              ActuatorLowSpeed, WheelOdometry, BmsBasic, ControlModeConfig]
_PLAIN = {cls.__name__: cls for cls in (MotionCommand, LightCommand, SystemState, MotionState, LightState,
                                        WheelOdometry, BmsBasic, ControlModeConfig)}
_PER_MOTOR = {"ActuatorHighSpeed": ActuatorHighSpeed, "ActuatorLowSpeed": ActuatorLowSpeed}


class CanFrame(NamedTuple):
    """A classic CAN frame: 11-bit id and its data bytes."""

    arbitration_id: int
    data: bytes


@lru_cache(maxsize=1)
def database():
    """The protocol's cantools database (loaded once)."""
    import cantools

    return cantools.database.load_file(str(DBC_PATH))


def _message_name(value: Frame) -> str:
    if isinstance(value, (ActuatorHighSpeed, ActuatorLowSpeed)):
        if not 1 <= value.motor <= ACTUATOR_COUNT:
            raise ValueError(f"{type(value).__name__}.motor must be 1..{ACTUATOR_COUNT}, got {value.motor!r}")
        return f"{type(value).__name__}{value.motor}"
    if type(value).__name__ not in _PLAIN:
        raise TypeError(f"encode() takes a protocol frame value (e.g. MotionCommand), got {type(value).__name__}")
    return type(value).__name__


def frame_id(message_name: str) -> int:
    """The CAN id of a DBC message ('MotionCommand' -> 0x111)."""
    return database().get_message_by_name(message_name).frame_id


def encode(value: Frame) -> CanFrame:
    """The frame carrying `value`; ValueError names a field the frame cannot hold (out of range, not finite)."""
    import cantools

    message = database().get_message_by_name(_message_name(value))
    signals = {f.name: getattr(value, f.name) for f in dataclasses.fields(value) if f.name != "motor"}
    for name, number in signals.items():
        if not math.isfinite(number):
            raise ValueError(f"{message.name}.{name} must be finite, got {number!r}")
    try:
        data = message.encode(signals, scaling=True, strict=True)
    except cantools.database.EncodeError as error:
        raise ValueError(f"{message.name} cannot carry {signals}: {error}") from None
    return CanFrame(message.frame_id, bytes(data))


def decode(arbitration_id: int, data: bytes) -> Frame | None:
    """The value a frame carries; None for an id outside the protocol (the bus carries others too).
    ValueError for a frame of a known id that is too short."""
    import cantools

    db = database()
    try:
        message = db.get_message_by_frame_id(arbitration_id)
    except KeyError:
        return None
    try:
        signals: dict[str, Any] = message.decode(bytes(data), scaling=True, decode_choices=False)
    except (cantools.database.DecodeError, ValueError) as error:
        raise ValueError(f"{message.name} (0x{arbitration_id:03X}) with {len(data)} data bytes: {error}") from None
    for prefix, cls in _PER_MOTOR.items():
        if message.name.startswith(prefix):
            return cls(motor=int(message.name[len(prefix):]), **signals)
    return _PLAIN[message.name](**signals)


def _wire_speed(name: str, speed: float, limit: float) -> float:
    """`speed` clamped to +-limit and rounded to the frame's 0.001 step, never past the limit."""
    if isinstance(speed, bool) or not isinstance(speed, numbers.Real) or not math.isfinite(speed):
        raise ValueError(f"{name} speed must be a finite number, got {speed!r}")
    value = float(speed)
    most = math.floor(limit * 1000 + 1e-9)
    return max(-most, min(most, round(value * 1000))) / 1000


def clamp_motion(linear_mps: float, angular_rps: float) -> MotionCommand:
    """A motion command within the SCOUT MINI's limits, in the frame's 0.001 steps (so it is exactly
    what the base receives); ValueError for a speed that is not a finite number."""
    return MotionCommand(linear_mps=_wire_speed("linear", linear_mps, MAX_LINEAR_MPS),
                         angular_rps=_wire_speed("angular", angular_rps, MAX_ANGULAR_RPS))


def encode_motion(linear_mps: float, angular_rps: float) -> CanFrame:
    """The 0x111 for a velocity, clamped to the hardware's limits first."""
    return encode(clamp_motion(linear_mps, angular_rps))


def enable_can_control() -> CanFrame:
    """The 0x421 that puts the base in CAN command mode."""
    return encode(ControlModeConfig(mode=ControlMode.CAN))

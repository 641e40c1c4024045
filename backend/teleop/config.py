"""`rag3dsg teleop`'s typed config (every field a flag; see backend/teleop/__init__.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from shared.errors import ConfigError
from shared.topics import validate_robot_name
from shared.zenoh_session import ZenohConfig


@dataclass
class GamepadConfig:
    """Driving from a gamepad through evdev (Linux; `pip install evdev`). Names are evdev's codes."""

    device: str = ""
    """The gamepad's event device, e.g. /dev/input/event5; empty: the first device with the axes and the deadman button."""
    deadman_button: str = "BTN_TL"
    """Hold this button (the left shoulder) to drive; released, the client sends zero and then stops publishing."""
    linear_axis: str = "ABS_Y"
    """Stick axis for forward (pushed up) and backward speed."""
    angular_axis: str = "ABS_X"
    """Stick axis for the turn rate (pushed left: counter-clockwise)."""
    estop_button: str = "BTN_EAST"
    """Latch the robot's emergency stop."""
    clear_button: str = "BTN_START"
    """Clear the emergency stop."""
    deadzone: float = 0.1
    """Stick deflection (fraction of full travel) read as zero."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.deadzone < 1.0:
            raise ConfigError(f"gamepad.deadzone must be in [0, 1), got {self.deadzone!r}")


@dataclass
class TeleopClientConfig:
    """Drive a robot from this machine: Twists on rag3dsg/<robot>/cmd_vel, through its command gate."""

    robot: str = "scout"
    """The robot's name (its chunk in the Zenoh keys, as `edge-agent run --robot`)."""
    input: Literal["keyboard", "gamepad"] = "keyboard"
    """Drive from the terminal's keyboard, or from a gamepad (evdev; e, c, space and q still work in the terminal)."""
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    """How to reach the robot: peer on the LAN, or client of a router."""
    operator: str = ""
    """Your name as other operators see it when you hold the robot; empty: user@host."""
    max_linear_mps: float = 1.0
    """Forward speed at the top speed step (m/s); the robot's gate applies its own limit as well."""
    max_angular_rps: float = 1.0
    """Turn rate at the top speed step (rad/s); the robot's gate applies its own limit as well."""
    speed_steps: int = 5
    """Speed steps (keys 1..N, or + and -): step k drives at k/N of the maximum speeds."""
    start_step: int = 2
    """The speed step at start."""
    hold_s: float = 0.3
    """A key's command lasts this long after its latest auto-repeat; a released key stops the robot within it."""
    first_hold_s: float = 0.6
    """A fresh key press lasts this long: longer than a terminal's delay before auto-repeat (typically 0.25-0.6 s)."""
    rate_hz: float = 20.0
    """Twists per second while a key is held or the deadman is down."""
    renew_s: float = 0.5
    """Seconds between lease renewals (the robot's gate lets a lease lapse after its lease_timeout_s, 2 s)."""
    query_timeout_s: float = 1.0
    """How long to wait for the gate's answer to a claim, renew, e-stop or clear."""
    connect_timeout_s: float = 10.0
    """How long to keep asking for the robot at start before giving up (Zenoh may take a moment to find it)."""
    gamepad: GamepadConfig = field(default_factory=GamepadConfig)
    """The gamepad (--input gamepad)."""

    def __post_init__(self) -> None:
        validate_robot_name(self.robot)
        for name in ("max_linear_mps", "max_angular_rps", "hold_s", "first_hold_s", "rate_hz", "renew_s",
                     "query_timeout_s", "connect_timeout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"{name} must be a positive number, got {value!r}")
        if self.speed_steps < 1:
            raise ConfigError(f"speed_steps must be at least 1, got {self.speed_steps!r}")
        if not 1 <= self.start_step <= self.speed_steps:
            raise ConfigError(f"start_step must be in 1..speed_steps ({self.speed_steps}), got {self.start_step!r}")
        if len(self.operator) > 64 or not self.operator.isprintable():
            raise ConfigError(f"operator must be at most 64 printable characters, got {self.operator!r}")

"""Driving from a gamepad through evdev (Linux): the stick while the deadman button is held.

evdev is optional and imported only for `--input gamepad` (`pip install evdev`). `GamepadMapping`
turns raw input events (type, code, value) into the stick's state in `GamepadDrive` and button
actions; it is pure, so it is tested without a device. `GamepadReader` reads the device in a
thread of its own; a device that disappears releases the deadman (the robot stops).
"""

from __future__ import annotations

import logging
import threading
from typing import Callable, Optional

from backend.teleop.config import GamepadConfig
from backend.teleop.intent import GamepadDrive
from shared.errors import ConfigError, UserError

log = logging.getLogger(__name__)

EV_KEY, EV_ABS = 1, 3
"""Linux input event types (linux/input-event-codes.h), as evdev reports them."""


class GamepadMapping:
    """Events of one gamepad to `drive` and to button actions ('estop', 'clear')."""

    def __init__(self, drive: GamepadDrive, codes: dict[str, int], ranges: dict[int, tuple[int, int]]) -> None:
        """`codes`: each GamepadConfig name (deadman_button, linear_axis, ...) -> its evdev code;
        `ranges`: axis code -> (min, max) raw value."""
        self.drive, self.codes, self.ranges = drive, codes, ranges
        self._buttons = {codes["estop_button"]: "estop", codes["clear_button"]: "clear"}

    def event(self, event_type: int, code: int, value: int) -> Optional[str]:
        """Apply one event; the action of a button pressed, else None."""
        if event_type == EV_KEY:
            if code == self.codes["deadman_button"]:
                self.drive.set_deadman(value != 0)
            elif value == 1 and code in self._buttons:
                return self._buttons[code]
        elif event_type == EV_ABS and code in self.ranges:
            low, high = self.ranges[code]
            unit = 0.0 if high <= low else 2.0 * (value - low) / (high - low) - 1.0
            if code == self.codes["linear_axis"]:
                self.drive.set_axes(linear_axis=unit)
            if code == self.codes["angular_axis"]:
                self.drive.set_axes(angular_axis=unit)
        return None


def _evdev():
    try:
        import evdev
    except ImportError:
        raise UserError("--input gamepad needs the evdev package (Linux): pip install evdev") from None
    return evdev


def resolve_codes(config: GamepadConfig) -> dict[str, int]:
    """The evdev code of each configured button and axis name; a ConfigError names an unknown one."""
    names = evdev_names()
    codes = {}
    for field_name in ("deadman_button", "linear_axis", "angular_axis", "estop_button", "clear_button"):
        name = getattr(config, field_name)
        if name not in names:
            raise ConfigError(f"gamepad.{field_name}: {name!r} is not an evdev code name (e.g. BTN_TL, ABS_Y)")
        codes[field_name] = names[name]
    return codes


def evdev_names() -> dict[str, int]:
    return dict(_evdev().ecodes.ecodes)


def open_gamepad(config: GamepadConfig, codes: dict[str, int]):
    """The configured device, or the first that has both axes and the deadman button."""
    evdev = _evdev()
    axes, deadman = {codes["linear_axis"], codes["angular_axis"]}, codes["deadman_button"]

    def fits(device) -> bool:
        capabilities = device.capabilities()  # EV_ABS entries are (code, AbsInfo), EV_KEY entries codes
        abs_codes = {entry[0] if isinstance(entry, tuple) else entry for entry in capabilities.get(EV_ABS, [])}
        return axes <= abs_codes and deadman in capabilities.get(EV_KEY, [])

    if config.device:
        try:
            device = evdev.InputDevice(config.device)
        except OSError as error:
            raise UserError(f"cannot open gamepad {config.device}: {error.strerror or error} (is it readable? "
                            "add yourself to the 'input' group)") from None
        if not fits(device):
            raise UserError(f"{config.device} ({device.name}) lacks {config.linear_axis}, {config.angular_axis} or "
                            f"{config.deadman_button}: set --gamepad.linear-axis etc. to its codes")
        return device
    for path in evdev.list_devices():
        try:
            device = evdev.InputDevice(path)
        except OSError:
            continue
        if fits(device):
            return device
        device.close()
    raise UserError(f"no readable input device has {config.linear_axis}, {config.angular_axis} and "
                    f"{config.deadman_button}: plug in a gamepad, or name one with --gamepad.device /dev/input/eventN "
                    "(the 'input' group can read them)")


class GamepadReader:
    """Reads `device` in a thread, feeding `mapping`; button actions go to `on_action`."""

    def __init__(self, device, mapping: GamepadMapping) -> None:
        self.device, self.mapping = device, mapping
        self.on_action: Callable[[str], object] = lambda action: None
        self.lost: Optional[str] = None
        self._thread = threading.Thread(target=self._run, name="teleop-gamepad", daemon=True)

    @classmethod
    def open(cls, config: GamepadConfig, drive: GamepadDrive) -> GamepadReader:
        """Find and open the gamepad (not yet reading): a missing evdev or device is a UserError."""
        codes = resolve_codes(config)
        device = open_gamepad(config, codes)
        ranges = {}
        for code in (codes["linear_axis"], codes["angular_axis"]):
            info = device.absinfo(code)
            ranges[code] = (info.min, info.max)
        log.info("teleop: gamepad %s (%s)", device.path, device.name)
        return cls(device, GamepadMapping(drive, codes, ranges))

    def start(self, on_action: Callable[[str], object]) -> GamepadReader:
        self.on_action = on_action
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            for event in self.device.read_loop():
                action = self.mapping.event(event.type, event.code, event.value)
                if action is not None:
                    self.on_action(action)
        except OSError as error:  # unplugged, or closed by close()
            self.lost = f"gamepad lost: {error.strerror or error}"
        finally:
            self.mapping.drive.set_deadman(False)

    def close(self) -> None:
        try:
            self.device.close()
        except Exception:
            pass

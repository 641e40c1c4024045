"""What the operator asks for, moment by moment: a velocity, or nothing (the client then goes quiet).

A terminal reports key presses, never releases: a held key arrives once, then, after the
terminal's repeat delay (typically 0.25 to 0.6 s), as a stream of repeats (about 30 a second).
`KeyDrive` therefore holds a key's velocity for `first_hold_s` after a fresh press (longer than
the repeat delay, so a held key drives without a gap) and for `hold_s` after each repeat; a
released key stops within `hold_s` of its last repeat. Another motion key replaces the current
one at once; space stops at once. Each motion key sets the whole twist (w forward, a turn in
place), since a terminal repeats only the last key held.

`GamepadDrive` follows the stick while the deadman button is held and asks for nothing when it
is released. Both are pure: they take the time from the caller.
"""

from __future__ import annotations

import threading
from typing import Optional

Velocity = tuple[float, float]
"""(linear m/s, angular rad/s)."""

MOTIONS: dict[str, Velocity] = {
    "forward": (1.0, 0.0),
    "backward": (-1.0, 0.0),
    "left": (0.0, 1.0),  # counter-clockwise, the ROS convention
    "right": (0.0, -1.0),
}
"""Unit twist of each motion key (scaled by the speed step)."""


class SpeedSteps:
    """Speed step k of n drives at k/n of the maximum speeds."""

    def __init__(self, max_linear_mps: float, max_angular_rps: float, steps: int, start: int) -> None:
        self.max_linear_mps, self.max_angular_rps, self.steps = max_linear_mps, max_angular_rps, steps
        self.step = start

    def set(self, step: int) -> None:
        self.step = max(1, min(self.steps, step))

    def scale(self, unit: Velocity) -> Velocity:
        fraction = self.step / self.steps
        return unit[0] * self.max_linear_mps * fraction, unit[1] * self.max_angular_rps * fraction

    def describe(self) -> str:
        linear, angular = self.scale((1.0, 1.0))
        return f"step {self.step}/{self.steps} ({linear:.2f} m/s, {angular:.2f} rad/s)"


class KeyDrive:
    """The keyboard's velocity with the press/repeat hold model of the module docstring. Thread-safe."""

    def __init__(self, speeds: SpeedSteps, hold_s: float, first_hold_s: float) -> None:
        self.speeds, self.hold_s, self.first_hold_s = speeds, hold_s, first_hold_s
        self._lock = threading.Lock()
        self._motion: Optional[str] = None
        self._until = 0.0

    def press(self, motion: str, now: float) -> None:
        """A motion key arrived: a repeat of the active one extends it, anything else starts afresh."""
        if motion not in MOTIONS:
            raise ValueError(f"unknown motion {motion!r}; expected one of {', '.join(MOTIONS)}")
        with self._lock:
            if motion == self._motion and now < self._until:
                self._until = max(self._until, now + self.hold_s)
            else:
                self._motion, self._until = motion, now + self.first_hold_s

    def stop(self) -> None:
        with self._lock:
            self._motion = None

    def velocity(self, now: float) -> Optional[Velocity]:
        """The velocity asked for at `now`, None when no key is active."""
        with self._lock:
            if self._motion is None or now >= self._until:
                self._motion = None
                return None
            return self.speeds.scale(MOTIONS[self._motion])


class GamepadDrive:
    """The stick's velocity while the deadman is held (None otherwise). Axes are in [-1, 1],
    pushed up and pushed left negative, as evdev reports most gamepads. Thread-safe."""

    def __init__(self, speeds: SpeedSteps, deadzone: float) -> None:
        self.speeds, self.deadzone = speeds, deadzone
        self._lock = threading.Lock()
        self.deadman = False
        self._linear_axis = self._angular_axis = 0.0

    def set_deadman(self, held: bool) -> None:
        with self._lock:
            self.deadman = held

    def set_axes(self, linear_axis: Optional[float] = None, angular_axis: Optional[float] = None) -> None:
        with self._lock:
            if linear_axis is not None:
                self._linear_axis = max(-1.0, min(1.0, linear_axis))
            if angular_axis is not None:
                self._angular_axis = max(-1.0, min(1.0, angular_axis))

    def _shaped(self, value: float) -> float:
        """Deadzone, then rescaled so the edge of the deadzone is zero and full travel is full speed."""
        if abs(value) <= self.deadzone:
            return 0.0
        return (abs(value) - self.deadzone) / (1.0 - self.deadzone) * (1.0 if value > 0 else -1.0)

    def velocity(self, now: float) -> Optional[Velocity]:
        with self._lock:
            if not self.deadman:
                return None
            unit = (-self._shaped(self._linear_axis), -self._shaped(self._angular_axis))
        return self.speeds.scale(unit)

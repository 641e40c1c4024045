"""The robot's speed, battery and base state as the operator sees them, from its live stream.

The agent streams the chassis topics under `rag3dsg/<robot>/chassis/...` when it runs with
`--stream.enabled` (shared/stream.py); this subscribes to that prefix and keeps the latest
wheel odometry (nav_msgs/Odometry: speed), battery (sensor_msgs/BatteryState) and base
diagnostics (diagnostic_msgs/DiagnosticArray: the worst status), by their types in the topic
table (shared/topics.py: /chassis/odom, /chassis/battery, /chassis/diagnostics); anything else
under the prefix (the applied commands) is ignored. It is for display only: stream tags are not
checked here. Without any of it (an agent without the base, or not streaming) the line says
"no base data yet".
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Callable, Optional

from shared import messages
from shared.topics import ZENOH_PREFIX, parse_zenoh_key, topic_by_name, validate_robot_name

log = logging.getLogger(__name__)

ODOMETRY, BATTERY, DIAGNOSTICS = "nav_msgs/msg/Odometry", "sensor_msgs/msg/BatteryState", "diagnostic_msgs/msg/DiagnosticArray"
STALE_AFTER_S = 2.0
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def chassis_key_expr(robot: str) -> str:
    """Every chassis topic of `robot`: 'rag3dsg/<robot>/chassis/**'."""
    return f"{ZENOH_PREFIX}/{validate_robot_name(robot)}/chassis/**"


def chassis_msgtype(topic: str) -> Optional[str]:
    """The type of `topic` when it is one this status shows, else None."""
    try:
        msgtype = topic_by_name(topic).msgtype
    except KeyError:
        return None
    return msgtype if msgtype in (ODOMETRY, BATTERY, DIAGNOSTICS) else None


class RobotStatus:
    """The latest chassis readings, fed by Zenoh samples (thread-safe), described in one short text."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self._speed: Optional[tuple[float, float, float]] = None  # (time, linear, angular)
        self._battery: Optional[tuple[float, float, float]] = None  # (time, volts, fraction or nan)
        self._base: Optional[tuple[float, int, str]] = None  # (time, level, text)
        self.bad_samples = 0

    def on_sample(self, sample) -> None:
        """Zenoh's callback for `chassis_key_expr(robot)`."""
        try:
            _, topic = parse_zenoh_key(str(sample.key_expr))
            msgtype = chassis_msgtype(topic)
            if msgtype is not None:
                self.update(msgtype, messages.decode(sample.payload.to_bytes(), msgtype))
        except (ValueError, KeyError) as error:
            with self._lock:
                self.bad_samples += 1
            log.debug("teleop: unreadable chassis sample on %s: %s", sample.key_expr, error)

    def update(self, msgtype: str, msg: Any) -> None:
        now = self.clock()
        with self._lock:
            if msgtype == ODOMETRY:
                twist = msg.twist.twist
                self._speed = (now, float(twist.linear.x), float(twist.angular.z))
            elif msgtype == BATTERY:
                self._battery = (now, float(msg.voltage), float(msg.percentage))
            elif msgtype == DIAGNOSTICS and len(msg.status):
                worst = max(msg.status, key=lambda status: int(status.level))
                self._base = (now, int(worst.level), str(worst.message))

    def describe(self) -> str:
        """'robot +0.38 m/s +0.00 rad/s | battery 25.1 V 87% | base OK', or 'no base data yet'."""
        now = self.clock()
        with self._lock:
            speed, battery, base = self._speed, self._battery, self._base
        parts = []
        if speed is not None:
            parts.append(f"robot {speed[1]:+.2f} m/s {speed[2]:+.2f} rad/s" + _age(now, speed[0]))
        if battery is not None:
            percent = f" {battery[2] * 100:.0f}%" if math.isfinite(battery[2]) else ""
            parts.append(f"battery {battery[1]:.1f} V{percent}" + _age(now, battery[0]))
        if base is not None:
            text = f"base {LEVELS.get(base[1], str(base[1]))}" + (f": {base[2]}" if base[2] and base[1] else "")
            parts.append(text + _age(now, base[0]))
        return " | ".join(parts) if parts else "no base data yet"


def _age(now: float, at: float) -> str:
    return f" ({now - at:.0f} s old)" if now - at > STALE_AFTER_S else ""

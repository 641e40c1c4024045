"""The SCOUT MINI's recorded messages, built from the driver's status (edge_agent/sensors/scout_mini.py).

/chassis/odom (nav_msgs/Odometry, odom -> base_link), /chassis/battery (sensor_msgs/BatteryState),
/chassis/diagnostics (diagnostic_msgs/DiagnosticArray) and /cmd_vel (geometry_msgs/TwistStamped);
the same status also becomes the base's entry in /agent/health.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from shared import frames, messages
from shared.messages import Diagnostic, DiagnosticLevel
from shared.scout_mini import protocol as p
from shared.scout_mini.kinematics import PlanarPose
from shared.se3 import Pose


@dataclass(frozen=True)
class BaseStatus:
    """What the driver knows of the base now (a snapshot; `ScoutMini.status()`)."""

    link_up: bool
    """The bus is open and the base's frames arrive."""
    link_problem: str = ""
    """Why the link is down ('' while up)."""
    error_code: int = 0
    """0x211's 16-bit error code as the base sent it (0 before the first frame)."""
    errors: tuple[str, ...] = ()
    """The set error bits by name (shared/scout_mini/protocol.py ERROR_BITS)."""
    control_mode: Optional[int] = None
    """protocol.ControlMode value; None before the first 0x211."""
    vehicle_state: Optional[int] = None
    """protocol.VehicleState value; None before the first 0x211."""
    battery_voltage: Optional[float] = None
    """Volts, from 0x211."""
    battery_soc_pct: Optional[int] = None
    """State of charge from the BMS (0x361); None without one."""
    linear_mps: float = 0.0
    """Measured linear velocity (0x221)."""
    angular_rps: float = 0.0
    """Measured angular velocity (0x221)."""
    odometry: PlanarPose = field(default_factory=PlanarPose)
    """The wheel odometry's pose in `odom` (the origin is where the driver first heard the base)."""
    odometry_distance_m: float = 0.0
    """Path length the wheel odometry has integrated."""
    last_command: Optional[tuple[float, float]] = None
    """(linear, angular) of the last 0x111 sent, as on the wire (clamped, 0.001 steps)."""
    command_source: str = ""
    """Who sent it: 'teleop' (the gate), 'driver' (the zero on (re)connect and stop), ... ('' before any)."""
    command_age_s: Optional[float] = None
    """Seconds since it was sent."""

    @property
    def fault(self) -> bool:
        """The base reports an e-stop, an exception or an error bit that is not only a warning."""
        return (self.vehicle_state not in (None, p.VehicleState.NORMAL)) or p.blocking_errors(self.error_code) != 0

    @property
    def can_drive(self) -> bool:
        """Commands would move the base: link up, CAN mode, no fault."""
        return self.link_up and self.control_mode == p.ControlMode.CAN and not self.fault


def _name(enum: type, value: Optional[int]) -> str:
    if value is None:
        return "unknown"
    try:
        return enum(value).name.lower()
    except ValueError:
        return f"0x{value:02x}"


def level_and_summary(status: BaseStatus) -> tuple[DiagnosticLevel, str]:
    """ERROR for a link down, a fault or an e-stop; WARN outside CAN mode or on a warning bit; OK otherwise."""
    if not status.link_up:
        return DiagnosticLevel.ERROR, f"CAN link down: {status.link_problem or 'no frames yet'}"
    if status.fault:
        what = ", ".join(status.errors) or f"vehicle state {_name(p.VehicleState, status.vehicle_state)}"
        return DiagnosticLevel.ERROR, what
    if status.control_mode != p.ControlMode.CAN:
        return DiagnosticLevel.WARN, f"control mode {_name(p.ControlMode, status.control_mode)}, not CAN (SWB switch?)"
    if status.errors:
        return DiagnosticLevel.WARN, ", ".join(status.errors)
    return DiagnosticLevel.OK, "ok"


def status_values(status: BaseStatus) -> dict[str, str]:
    """The status as diagnostic key/values (text)."""
    volts = f"{status.battery_voltage:.1f}" if status.battery_voltage is not None else "unknown"
    command = status.last_command
    return {
        "link_up": str(status.link_up).lower(),
        "vehicle_state": _name(p.VehicleState, status.vehicle_state),
        "control_mode": _name(p.ControlMode, status.control_mode),
        "error_code": f"0x{status.error_code:04x}",
        "errors": ", ".join(status.errors) or "none",
        "battery_voltage": volts,
        "battery_soc_pct": str(status.battery_soc_pct) if status.battery_soc_pct is not None else "unknown",
        "linear_mps": f"{status.linear_mps:.3f}",
        "angular_rps": f"{status.angular_rps:.3f}",
        "command_source": status.command_source or "none",
        "last_command": f"{command[0]:.3f} m/s, {command[1]:.3f} rad/s" if command else "none",
        "command_age_s": f"{status.command_age_s:.2f}" if status.command_age_s is not None else "none",
    }


def health_values(status: BaseStatus) -> tuple[dict[str, str], DiagnosticLevel]:
    """The base's /agent/health entry: the status values with a one-line summary as its message."""
    level, summary = level_and_summary(status)
    volts = f"{status.battery_voltage:.1f} V" if status.battery_voltage is not None else "? V"
    source = status.command_source or "no commands"
    return {"message": f"{summary}; battery {volts}; commands: {source}", **status_values(status)}, level


def diagnostics(stamp_ns: int, status: BaseStatus, hardware_id: str) -> Any:
    """/chassis/diagnostics."""
    level, summary = level_and_summary(status)
    return messages.diagnostic_array(stamp_ns, [Diagnostic("scout_mini: base", level, summary, hardware_id,
                                                           status_values(status))], frame_id=frames.BASE_LINK)


def battery(stamp_ns: int, status: BaseStatus, bms: Optional[p.BmsBasic]) -> Any:
    """/chassis/battery: the BMS's values when it reports, else the voltage of 0x211."""
    if bms is not None:
        return messages.battery_state(stamp_ns, frames.BASE_LINK, bms.voltage,
                                      percentage=min(max(bms.soc_pct / 100, 0.0), 1.0), current=bms.current_a,
                                      temperature=bms.temperature_c, location="scout_mini")
    return messages.battery_state(stamp_ns, frames.BASE_LINK, status.battery_voltage, location="scout_mini")


def odometry(stamp_ns: int, pose: PlanarPose, linear_mps: float, angular_rps: float) -> Any:
    """/chassis/odom: the integrated pose, the measured twist in base_link."""
    return messages.odometry(stamp_ns, frames.ODOM, frames.BASE_LINK, Pose.from_yaw([pose.x, pose.y, 0.0], pose.yaw),
                             [linear_mps, 0.0, 0.0], [0.0, 0.0, angular_rps])


def applied_command(stamp_ns: int, command: p.MotionCommand) -> Any:
    """/cmd_vel: the command as the base received it."""
    return messages.twist_stamped(stamp_ns, frames.BASE_LINK, [command.linear_mps, 0.0, 0.0],
                                  [0.0, 0.0, command.angular_rps])

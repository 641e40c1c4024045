"""The Agilex SCOUT MINI on CAN (python-can; AgileX protocol V2, shared/scout_mini/protocol.py).

`ScoutMini` is a SensorSource and the base the teleop gate drives (edge_agent/teleop/gate.py):

- `send_motion(linear_mps, angular_rps, source="teleop")` sends one 0x111 at once, clamped to the
  hardware's limits; it raises `BaseLinkDown` (a ConnectionError) while the link is down or when the
  send fails. The driver never repeats a command by itself: the base's own 500 ms timeout stays the
  last line of defence, and the gate sends at its own rate.
- `status()` is a `BaseStatus` snapshot: link, error code and bits, control mode, vehicle state,
  battery, measured velocities, wheel odometry, the last command and its source.

A reader thread opens the bus (SocketCAN `can0` on the Jetson, python-can's `virtual` bus in tests
and the simulation), asks for CAN command mode (0x421, again every `enable_retry_s` while the base
reports another mode) and sends a zero velocity; then it decodes the base's frames: wheel odometry
(0x311) integrated with the skid-steer model becomes /chassis/odom at 50 Hz with the twist of 0x221;
0x211 and the BMS (0x361) become /chassis/battery and /chassis/diagnostics once a second and at
once when the base's state changes; every command sent is recorded as /cmd_vel.

The link is down when send or receive raise (bus-off, adapter unplugged: CanError / OSError) or
when the base has been silent for `link_timeout_s`. Either way it is logged, reported (status,
diagnostics, health) and the recording of everything else goes on; a broken bus is reopened with
exponential backoff, and as soon as the base is heard again it gets CAN mode and zero velocity.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional

import can

from edge_agent.sensors import scout_mini_messages as msgs
from edge_agent.sensors.base import DeviceUnavailable, SampleCallback, SensorSource, TopicMessage
from edge_agent.sensors.scout_mini_messages import BaseStatus
from shared import topics
from shared.errors import ConfigError
from shared.scout_mini import protocol as p
from shared.scout_mini.kinematics import PlanarPose, WheelOdometryIntegrator
from shared.timeutil import wall_clock_ns

log = logging.getLogger(__name__)

_FROM_BASE = (p.SystemState, p.MotionState, p.LightState, p.ActuatorHighSpeed, p.ActuatorLowSpeed, p.WheelOdometry,
              p.BmsBasic)
"""Frames only the base sends: hearing one means the link works (a 0x111 from another node does not)."""


class BaseLinkDown(ConnectionError):
    """The command did not reach the base: the CAN link is down, or sending failed."""


@dataclass
class ScoutBaseConfig:
    """The Agilex SCOUT MINI on CAN (off unless enabled)."""

    enabled: bool = False
    """Drive and record the base: /chassis/odom, /chassis/battery, /chassis/diagnostics and /cmd_vel."""
    interface: str = "socketcan"
    """python-can interface: socketcan on the Jetson (gs_usb adapter, deploy/jetson/scout_mini.md); virtual in tests and the simulation."""
    channel: str = "can0"
    """CAN channel: the SocketCAN interface name, or the virtual bus's name."""
    bitrate: int = p.BITRATE
    """Bit rate for interfaces that set it when opened; SocketCAN takes it from `ip link` (deploy/jetson/scout_mini.md)."""
    track_width_m: float = p.TRACK_WIDTH_M
    """Effective track width of the skid-steer odometry, metres (calibrate it: deploy/jetson/scout_mini.md)."""
    odometry_max_step_m: float = 0.5
    """A wheel step longer than this between two 0x311 is a counter reset (base restart), not travel, metres."""
    status_period_s: float = 1.0
    """Seconds between /chassis/battery and /chassis/diagnostics messages (also sent when the base's state changes)."""
    link_timeout_s: float = 0.5
    """With no frame from the base for this long the link is reported down, seconds (the base sends every 20 ms)."""
    enable_retry_s: float = 1.0
    """While the base reports another control mode than CAN, ask for CAN mode (0x421) this often, seconds."""
    reconnect_initial_s: float = 0.5
    """First wait before reopening a broken bus, seconds; it doubles on every failure up to reconnect_max_s."""
    reconnect_max_s: float = 5.0
    """Longest wait between attempts to reopen the bus, seconds."""
    receive_timeout_s: float = 0.05
    """Longest a single receive blocks, seconds; bounds how fast stop() and the periodic messages happen."""
    send_timeout_s: float = 0.05
    """Longest a send waits for room in the transmit queue, seconds (a full queue means nobody acknowledges)."""
    require_device_at_start: bool = True
    """`edge-agent run` fails (one line, no capture) when the SocketCAN interface is missing or down at the start;
    False starts anyway and keeps trying in the background."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("interface", "channel"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name).strip():
                raise ConfigError(f"{owner}.{name} must be a non-empty string, got {getattr(self, name)!r}")
        if isinstance(self.bitrate, bool) or not isinstance(self.bitrate, int) or self.bitrate <= 0:
            raise ConfigError(f"{owner}.bitrate must be a positive integer, got {self.bitrate!r}")
        for name in ("track_width_m", "odometry_max_step_m", "status_period_s", "link_timeout_s", "enable_retry_s",
                     "reconnect_initial_s", "reconnect_max_s", "receive_timeout_s", "send_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{owner}.{name} must be a positive number, got {value!r}")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ConfigError(f"{owner}.reconnect_max_s must be >= reconnect_initial_s")


def _frame_stamp_ns(msg: can.Message) -> int:
    """The frame's receive time: SocketCAN's kernel stamp (python-can's timestamp, epoch seconds) when it has one."""
    return int(msg.timestamp * 1e9) if msg.timestamp > 1e9 else wall_clock_ns()


class ScoutMini(SensorSource):
    """The SCOUT MINI driver (see the module docstring). `bus_factory` opens the bus (tests pass doubles)."""

    name = "scout_mini"

    def __init__(self, config: ScoutBaseConfig | None = None,
                 bus_factory: Optional[Callable[[], can.BusABC]] = None) -> None:
        super().__init__()
        self.config = config or ScoutBaseConfig()
        self.hardware_id = f"{self.config.interface}:{self.config.channel}"
        self._bus_factory = bus_factory or self._open_configured_bus
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._bus: Optional[can.BusABC] = None
        self._callback: Optional[SampleCallback] = None
        self._thread: Optional[threading.Thread] = None
        self._link_up = False
        self._link_problem = "not started"
        self._down_since = time.monotonic()
        self._broken: Optional[str] = None
        self._last_heard = 0.0
        self._system: Optional[p.SystemState] = None
        self._motion = p.MotionState(0.0, 0.0)
        self._bms: Optional[p.BmsBasic] = None
        self._odometry = WheelOdometryIntegrator(self.config.track_width_m, self.config.odometry_max_step_m)
        self._last_command: Optional[p.MotionCommand] = None
        self._command_source = ""
        self._command_at = 0.0
        self._next_status = 0.0
        self._next_enable = 0.0
        self._ever_opened = False
        self.open_failures = 0
        """Attempts to open the bus that failed."""
        self.link_losses = 0
        """Times the link went down (bus errors and silences)."""
        self.bad_frames = 0
        """Frames of a protocol id that did not decode (wrong length)."""
        self.callback_errors = 0
        """Messages the consumer's callback raised on (not recorded)."""

    # SensorSource ------------------------------------------------------------------------------
    def require_present(self) -> None:
        """DeviceUnavailable when the SocketCAN interface is missing or not up (other interfaces: nothing to check)."""
        if self.config.interface != "socketcan" or not self.config.require_device_at_start:
            return
        channel = self.config.channel
        flags = f"/sys/class/net/{channel}/flags"
        if not os.path.exists(flags):
            raise DeviceUnavailable(f"SCOUT MINI: CAN interface {channel} does not exist; plug in the USB-CAN adapter "
                                    "and load gs_usb (deploy/jetson/scout_mini.md), or record without the base")
        with open(flags) as file:
            up = int(file.read().strip(), 16) & 1
        if not up:
            raise DeviceUnavailable(f"SCOUT MINI: CAN interface {channel} is down; bring it up: sudo ip link set {channel} "
                                    f"up type can bitrate {self.config.bitrate} (deploy/jetson/scout_mini.md)")

    def start(self, callback: SampleCallback) -> None:
        if self._thread is not None:
            raise RuntimeError("ScoutMini already started")
        self._callback = callback
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="scout-mini-can", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
            self._thread = None
        if self._bus is not None and self._link_up:
            try:  # the base would stop by itself after 500 ms; tell it now
                self._transmit_motion(p.MotionCommand(0.0, 0.0), "driver: stop")
            except BaseLinkDown:
                pass
        self._close()

    def health_report(self) -> tuple[dict[str, str], int]:
        return msgs.health_values(self.status())

    # the base as the gate drives it -----------------------------------------------------------
    def send_motion(self, linear_mps: float, angular_rps: float, source: str = "teleop") -> None:
        """Send one 0x111 (clamped to the hardware's limits) and record it on /cmd_vel.
        BaseLinkDown while the link is down or when the send fails; ValueError for a speed that is not finite."""
        command = p.clamp_motion(linear_mps, angular_rps)
        with self._lock:
            up, problem = self._link_up and not self._broken, self._broken or self._link_problem
        if not up:
            raise BaseLinkDown(f"SCOUT MINI: CAN link down ({problem}); command not sent")
        self._transmit_motion(command, source)

    def status(self) -> BaseStatus:
        with self._lock:
            system, command = self._system, self._last_command
            pose = self._odometry.pose
            return BaseStatus(
                link_up=self._link_up, link_problem="" if self._link_up else self._link_problem,
                error_code=system.error_code if system else 0,
                errors=tuple(p.error_names(system.error_code)) if system else (),
                control_mode=system.control_mode if system else None,
                vehicle_state=system.vehicle_state if system else None,
                battery_voltage=system.battery_voltage if system else None,
                battery_soc_pct=self._bms.soc_pct if self._bms else None,
                linear_mps=self._motion.linear_mps, angular_rps=self._motion.angular_rps,
                odometry=PlanarPose(pose.x, pose.y, pose.yaw), odometry_distance_m=self._odometry.distance_m,
                last_command=(command.linear_mps, command.angular_rps) if command else None,
                command_source=self._command_source,
                command_age_s=time.monotonic() - self._command_at if command else None,
            )

    # sending ------------------------------------------------------------------------------------
    def _transmit(self, frame: p.CanFrame) -> None:
        bus = self._bus
        if bus is None:
            raise BaseLinkDown("SCOUT MINI: the CAN bus is not open")
        message = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False)
        with self._send_lock:
            try:
                bus.send(message, timeout=self.config.send_timeout_s)
            except (can.CanError, OSError) as error:
                with self._lock:  # the reader thread takes the link down and reopens the bus
                    self._broken = self._broken or f"send failed: {type(error).__name__}: {error}"
                raise BaseLinkDown(f"SCOUT MINI: sending 0x{frame.arbitration_id:03X} failed: {error}") from error

    def _transmit_motion(self, command: p.MotionCommand, source: str) -> None:
        self._transmit(p.encode(command))
        now_ns = wall_clock_ns()
        with self._lock:
            self._last_command, self._command_source, self._command_at = command, source, time.monotonic()
        self._emit(topics.CMD_VEL, msgs.applied_command(now_ns, command), now_ns)

    def _command_zero(self, why: str) -> None:
        """CAN mode and zero velocity: after (re)opening the bus and when the base is heard again."""
        try:
            self._transmit(p.enable_can_control())
            self._next_enable = time.monotonic() + self.config.enable_retry_s
            self._transmit_motion(p.MotionCommand(0.0, 0.0), f"driver: {why}")
        except BaseLinkDown as error:
            log.debug("SCOUT MINI: zero after %s not sent: %s", why, error)

    # the reader thread --------------------------------------------------------------------------
    def _open_configured_bus(self) -> can.BusABC:
        cfg = self.config
        return can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate)

    def _run(self) -> None:
        backoff = self.config.reconnect_initial_s
        while not self._stop.is_set():
            if self._bus is None:
                if not self._open():
                    self._housekeeping(time.monotonic())
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2, self.config.reconnect_max_s)
                    continue
                backoff = self.config.reconnect_initial_s
            if self._broken:
                self._lost(self._broken)
                continue
            try:
                message = self._bus.recv(timeout=self.config.receive_timeout_s)
            except (can.CanError, OSError) as error:
                self._lost(f"receive failed: {type(error).__name__}: {error}")
                continue
            now = time.monotonic()
            if message is not None:
                self._on_message(message, now)
            self._housekeeping(now)

    def _open(self) -> bool:
        try:
            bus = self._bus_factory()
        except Exception as error:  # CanError, OSError (no such interface), ValueError: all mean "not now"
            self.open_failures += 1
            self.stats.last_error = f"cannot open {self.hardware_id}: {type(error).__name__}: {error}"
            if self.open_failures in (1, 10) or self.open_failures % 100 == 0:
                log.warning("SCOUT MINI: %s (failure %d; retrying with backoff up to %g s)", self.stats.last_error,
                            self.open_failures, self.config.reconnect_max_s)
            return False
        with self._lock:
            self._bus, self._broken = bus, None
            self._link_problem = "bus open, waiting for the base's frames"
            if self._ever_opened:
                self.stats.reconnects += 1
            self._ever_opened = True
            self.stats.connected = True
        log.info("SCOUT MINI: CAN bus %s open", self.hardware_id)
        self._command_zero("bus opened")
        return True

    def _lost(self, reason: str) -> None:
        """A broken bus: close it (the reader thread reopens it with backoff)."""
        self._set_link_down(reason)
        self._close()

    def _close(self) -> None:
        with self._lock:
            bus, self._bus = self._bus, None
            self.stats.connected = False
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # a vanished adapter may fail to close; it is gone either way
                pass

    def _set_link_down(self, reason: str) -> None:
        with self._lock:
            was_up, self._link_up = self._link_up, False
            self._link_problem = reason
            self.stats.last_error = reason
            if was_up:
                self._down_since = time.monotonic()
                self.link_losses += 1
        if was_up:
            self.stats.errors += 1
            log.warning("SCOUT MINI: CAN link down (%s); the base stops by itself within 500 ms, recording goes on",
                        reason)
            self._publish_status(wall_clock_ns())

    def _on_message(self, message: can.Message, now: float) -> None:
        if message.is_error_frame or message.is_remote_frame:
            return
        try:
            frame = p.decode(message.arbitration_id, bytes(message.data))
        except ValueError as error:
            self.bad_frames += 1
            self.stats.errors += 1
            self.stats.last_error = str(error)
            return
        if not isinstance(frame, _FROM_BASE):
            return
        self._last_heard = now
        if not self._link_up:
            with self._lock:
                self._link_up, self._link_problem = True, ""
            log.info("SCOUT MINI: hearing the base on %s (after %.1f s without); commanding zero", self.hardware_id,
                     now - self._down_since)
            self._command_zero("link back")
            self._publish_status(wall_clock_ns())
        stamp, received = _frame_stamp_ns(message), wall_clock_ns()
        if isinstance(frame, p.SystemState):
            with self._lock:
                old, self._system = self._system, frame
            if old is None or (old.vehicle_state, old.control_mode, old.error_code) != (
                    frame.vehicle_state, frame.control_mode, frame.error_code):
                self._publish_status(stamp)
            if frame.control_mode != p.ControlMode.CAN and now >= self._next_enable:
                self._next_enable = now + self.config.enable_retry_s
                try:
                    self._transmit(p.enable_can_control())
                except BaseLinkDown:
                    pass
        elif isinstance(frame, p.MotionState):
            with self._lock:
                self._motion = frame
        elif isinstance(frame, p.BmsBasic):
            with self._lock:
                self._bms = frame
        elif isinstance(frame, p.WheelOdometry):
            with self._lock:
                self._odometry.update(frame.left_wheel_mm, frame.right_wheel_mm)
                pose, motion = self._odometry.pose, self._motion
            self._emit(topics.CHASSIS_ODOMETRY, msgs.odometry(stamp, pose, motion.linear_mps, motion.angular_rps),
                       received, stamp)

    def _housekeeping(self, now: float) -> None:
        if self._link_up and now - self._last_heard > self.config.link_timeout_s:
            self._set_link_down(f"no frame from the base for {self.config.link_timeout_s:g} s")
        if now >= self._next_status:
            self._next_status = now + self.config.status_period_s
            self._publish_status(wall_clock_ns())

    def _publish_status(self, stamp_ns: int) -> None:
        status = self.status()
        if status.battery_voltage is not None:
            self._emit(topics.CHASSIS_BATTERY, msgs.battery(stamp_ns, status, self._bms), wall_clock_ns(), stamp_ns)
        self._emit(topics.CHASSIS_DIAGNOSTICS, msgs.diagnostics(stamp_ns, status, self.hardware_id), wall_clock_ns(),
                   stamp_ns)

    def _emit(self, topic: topics.Topic, message: Any, received_ns: int, stamp_ns: Optional[int] = None) -> None:
        callback = self._callback
        if callback is None:
            return
        try:
            callback(TopicMessage(received_ns, received_ns if stamp_ns is None else stamp_ns, topic, message))
        except Exception as error:  # a consumer bug must not stop the base's reader
            self.stats.errors += 1
            self.stats.last_error = f"callback failed: {type(error).__name__}: {error}"
            self.callback_errors += 1
            if self.callback_errors == 1 or self.callback_errors % 1000 == 0:
                log.exception("SCOUT MINI: the callback raised (%d time(s) so far)", self.callback_errors)
            return
        self.stats.samples += 1

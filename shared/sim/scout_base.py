"""A simulated SCOUT MINI: a skid-steer base that answers AgileX protocol V2 frames like the real one.

It is a simulation, named as one: the driver's tests and the synthetic robot talk to it over
python-can's `virtual` bus exactly as they would talk to the real base over SocketCAN.

What it does, in the real base's terms (sources in shared/scout_mini/protocol.py):
- it starts in RC mode and ignores 0x111 until a 0x421 asks for CAN mode (refused while
  `rc_holds_control`, the remote controller's SWB switch in its RC position);
- it obeys 0x111 within the hardware's speed limits and the acceleration limits of its config,
  and stops by itself when no 0x111 has come for 500 ms; a fault (`set_fault`) stops it too;
- given a `blocked` check (the live synthetic world: shared/sim/collision.py), it refuses a step
  into a wall or furniture and stops there (logged once per contact, counted in `blocked_steps`);
- it integrates the skid-steer model: the wheels' encoders count their commanded travel, the
  ground takes each wheel's travel times (1 + seeded slip noise), so the wheel odometry drifts
  from the true pose the way a real one does;
- it sends 0x211, 0x221 and 0x311 every 20 ms, and 0x361 (BMS) once a second.

`ScoutBaseModel` is the base on its own clock: `receive` a frame, `step` one tick, get the frames
that tick sends. Given a seed and the frames at each tick it is deterministic. `SimulatedScoutBase`
runs a model on a bus in a thread, one tick per `tick_s` of wall time.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from shared.scout_mini import protocol as p
from shared.scout_mini.kinematics import PlanarPose, advance, body_velocity, wheel_speeds
from shared.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass
class SimBaseConfig:
    """The simulated SCOUT MINI's behaviour."""

    seed: int = 0
    """Seed of the wheel-slip noise."""
    tick_s: float = 0.01
    """Integration step, seconds of simulated time (the feedback period must be a whole number of ticks)."""
    feedback_period_s: float = p.FEEDBACK_PERIOD_S
    """Period of 0x211, 0x221 and 0x311, seconds (the real base: 20 ms)."""
    bms_period_s: float = 1.0
    """Period of the 0x361 BMS frame, seconds (a simulation choice)."""
    command_timeout_s: float = p.MOTION_COMMAND_TIMEOUT_S
    """Without a 0x111 for this long the base stops (the real base: 500 ms)."""
    linear_accel_mps2: float = 1.0
    """Largest change of linear speed per second (a simulation choice; the manuals give none)."""
    angular_accel_rps2: float = 2.0
    """Largest change of angular speed per second (a simulation choice)."""
    track_m: float = p.TRACK_WIDTH_M
    """Track width of the skid-steer model, metres."""
    slip_std: float = 0.02
    """Standard deviation of each wheel's relative slip per tick (ground travel = wheel travel * (1 + noise))."""
    battery_voltage: float = 25.6
    """Battery voltage the base reports, volts (a 24 V pack, charged)."""
    battery_soc_pct: int = 90
    """State of charge the BMS reports, percent."""
    rc_holds_control: bool = False
    """The remote controller's SWB switch holds RC mode: 0x421 is refused, 0x111 ignored."""

    def __post_init__(self) -> None:
        for name in ("tick_s", "feedback_period_s", "bms_period_s", "command_timeout_s", "linear_accel_mps2",
                     "angular_accel_rps2", "track_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"SimBaseConfig.{name} must be positive, got {getattr(self, name)!r}")
        for name in ("feedback_period_s", "bms_period_s"):
            ticks = getattr(self, name) / self.tick_s
            if abs(ticks - round(ticks)) > 1e-6:
                raise ConfigError(f"SimBaseConfig.{name} must be a whole number of ticks of {self.tick_s} s")
        if self.slip_std < 0:
            raise ConfigError(f"SimBaseConfig.slip_std must be >= 0, got {self.slip_std!r}")


def _approach(current: float, target: float, max_step: float) -> float:
    return current + max(-max_step, min(max_step, target - current))


class ScoutBaseModel:
    """The base on its own clock (see the module docstring)."""

    def __init__(self, config: SimBaseConfig | None = None) -> None:
        self.config = config or SimBaseConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._feedback_every = round(self.config.feedback_period_s / self.config.tick_s)
        self._bms_every = round(self.config.bms_period_s / self.config.tick_s)
        self.ticks = 0
        self.pose = PlanarPose()
        """The true pose (ground truth), in the frame of the start pose."""
        self.wheel_travel_m = [0.0, 0.0]
        """What the left and right encoders have counted, metres."""
        self.linear_mps = 0.0
        self.angular_rps = 0.0
        self.control_mode = p.ControlMode.RC
        self.vehicle_state = p.VehicleState.NORMAL
        self.error_code = 0
        self.commands_obeyed = 0
        self.commands_ignored = 0
        """0x111 frames ignored: not in CAN mode, or faulted."""
        self.timeouts = 0
        """Times the base stopped because 0x111 stopped coming."""
        self.blocked: Optional[Callable[[PlanarPose], Optional[str]]] = None
        """Asked before every step with the pose it would reach: what is in the way (a step that would
        collide is refused and the base stops, as against a wall), or None. None: nothing is in the way."""
        self.blocked_steps = 0
        """Steps refused because something was in the way."""
        self.blocked_by: Optional[str] = None
        """What stopped the latest step ('the wall', 'desk 12'); None once a step goes through."""
        self._target = (0.0, 0.0)
        self._last_command_s: Optional[float] = None
        self._count = 0

    @property
    def time_s(self) -> float:
        return self.ticks * self.config.tick_s

    @property
    def faulted(self) -> bool:
        return self.vehicle_state != p.VehicleState.NORMAL or p.blocking_errors(self.error_code) != 0

    def set_fault(self, error_code: int = 0, vehicle_state: int = p.VehicleState.NORMAL) -> None:
        """Report `error_code` and `vehicle_state` from now on; a fault stops the base and it ignores 0x111."""
        self.error_code = int(error_code) & 0xFFFF
        self.vehicle_state = p.VehicleState(vehicle_state)

    def receive(self, arbitration_id: int, data: bytes) -> None:
        """Take one frame at the current time (frames not for the base, or damaged, are ignored)."""
        try:
            frame = p.decode(arbitration_id, data)
        except ValueError:
            return
        if isinstance(frame, p.ControlModeConfig):
            if frame.mode == p.ControlMode.CAN and not self.config.rc_holds_control:
                self.control_mode = p.ControlMode.CAN
        elif isinstance(frame, p.MotionCommand):
            if self.control_mode != p.ControlMode.CAN or self.config.rc_holds_control or self.faulted:
                self.commands_ignored += 1
                return
            command = p.clamp_motion(frame.linear_mps, frame.angular_rps)
            self._target = (command.linear_mps, command.angular_rps)
            self._last_command_s = self.time_s
            self.commands_obeyed += 1

    def step(self) -> list[p.CanFrame]:
        """Advance one tick; the frames the base sends at its end."""
        cfg = self.config
        self.ticks += 1
        if self._last_command_s is not None and self.time_s - self._last_command_s > cfg.command_timeout_s + 1e-9:
            self._target, self._last_command_s = (0.0, 0.0), None
            self.timeouts += 1
        if self.faulted or self.config.rc_holds_control:
            self._target = (0.0, 0.0)
        self.linear_mps = _approach(self.linear_mps, self._target[0], cfg.linear_accel_mps2 * cfg.tick_s)
        self.angular_rps = _approach(self.angular_rps, self._target[1], cfg.angular_accel_rps2 * cfg.tick_s)
        left, right = wheel_speeds(self.linear_mps, self.angular_rps, cfg.track_m)
        slip = [float(s) for s in self._rng.normal(0.0, cfg.slip_std, size=2)]  # drawn every tick, moving or not
        d_left, d_right = left * cfg.tick_s, right * cfg.tick_s
        pose = advance(self.pose, d_left * (1 + slip[0]), d_right * (1 + slip[1]), cfg.track_m)
        obstacle = self.blocked(pose) if self.blocked is not None and (d_left or d_right) else None
        if obstacle is not None:  # it stops against the obstacle: no travel, no speed, the command dropped
            if self.blocked_by is None:
                log.info("simulated base: stopped by %s at (%.2f, %.2f) in its start frame", obstacle, pose.x, pose.y)
            self.blocked_steps += 1
            self.blocked_by, self._target = obstacle, (0.0, 0.0)
            self.linear_mps = self.angular_rps = 0.0
        else:
            if d_left or d_right:
                self.blocked_by = None
            self.wheel_travel_m[0] += d_left
            self.wheel_travel_m[1] += d_right
            self.pose = pose
        frames: list[p.CanFrame] = []
        if self.ticks % self._feedback_every == 0:
            frames += self._feedback()
        if self.ticks % self._bms_every == 0:
            frames.append(p.encode(p.BmsBasic(soc_pct=cfg.battery_soc_pct, soh_pct=100, voltage=cfg.battery_voltage,
                                              current_a=-round(0.5 + 2.0 * abs(self.linear_mps), 1), temperature_c=28.0)))
        return frames

    def _feedback(self) -> list[p.CanFrame]:
        measured = body_velocity(*wheel_speeds(self.linear_mps, self.angular_rps, self.config.track_m), self.config.track_m)
        self._count = (self._count + 1) % 256
        return [
            p.encode(p.SystemState(vehicle_state=self.vehicle_state, control_mode=self.control_mode,
                                   battery_voltage=self.config.battery_voltage, error_code=self.error_code, count=self._count)),
            p.encode(p.MotionState(linear_mps=round(measured[0], 3), angular_rps=round(measured[1], 3))),
            p.encode(p.WheelOdometry(left_wheel_mm=_int32(self.wheel_travel_m[0] * 1000),
                                     right_wheel_mm=_int32(self.wheel_travel_m[1] * 1000))),
        ]


def _int32(mm: float) -> int:
    value = int(math.floor(mm + 0.5)) % 2**32
    return value - 2**32 if value >= 2**31 else value


class SimulatedScoutBase:
    """A `ScoutBaseModel` on a python-can bus, stepped in real time by its own thread."""

    MAX_CATCH_UP_S = 0.5
    """Further behind the wall clock than this (the machine stalled), the clock jumps instead of racing."""

    def __init__(self, channel: str, interface: str = "virtual", config: SimBaseConfig | None = None) -> None:
        self.channel = channel
        self.interface = interface
        self.model = ScoutBaseModel(config)
        self.lock = threading.Lock()
        """Held while the model steps: hold it to read or change the model from another thread."""
        self.frames_received = 0
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._bus = None

    def start(self) -> SimulatedScoutBase:
        import can

        if self._thread is not None:
            raise RuntimeError("the simulated base is already running")
        self._bus = can.Bus(interface=self.interface, channel=self.channel)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"sim-scout-{self.channel}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> SimulatedScoutBase:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def pose(self) -> PlanarPose:
        """The true pose now (a copy)."""
        with self.lock:
            return PlanarPose(self.model.pose.x, self.model.pose.y, self.model.pose.yaw)

    def _run(self) -> None:
        import can

        tick = self.model.config.tick_s
        next_tick = time.monotonic()
        while not self._stop.is_set():
            delay = next_tick - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif -delay > self.MAX_CATCH_UP_S:
                log.warning("simulated base %s: %.2f s behind the wall clock, skipping ahead", self.channel, -delay)
                next_tick = time.monotonic()
            next_tick += tick
            with self.lock:
                while (msg := self._bus.recv(timeout=0)) is not None:
                    self.frames_received += 1
                    if not msg.is_error_frame and not msg.is_remote_frame:
                        self.model.receive(msg.arbitration_id, bytes(msg.data))
                frames = self.model.step()
            for frame in frames:
                try:
                    self._bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))
                except can.CanError as error:  # a bus without listeners or a closed one: the base talks on
                    log.debug("simulated base %s: send failed: %s", self.channel, error)

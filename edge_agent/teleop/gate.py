"""The command safety gate: what an operator's velocity commands must pass before the base gets them.

The gate sits between the operator's commands (edge_agent/teleop/zenoh_commands.py feeds it
from Zenoh) and the base (`BaseControl`, the SCOUT MINI driver). It holds the whole decision,
driven by an injectable clock, so every rule is a unit test; `GateRunner` ticks it in real time.

Rules:
- One operator at a time: a session claims a lease and only its commands are applied. A second
  session's claim is refused while the lease lives; it ends on release, or `lease_timeout_s`
  after the holder's last claim, renew or command.
- No command for `command_timeout_s` (250 ms): zero velocity.
- Speeds are clamped to `max_linear_mps` / `max_angular_rps`. Speeding up is limited to
  `max_linear_accel_mps2` / `max_angular_accel_rps2`; slowing down and stopping are applied at
  once (a limited deceleration would delay every stop), and a reversal passes through zero.
- An emergency stop (from any session) latches: zero, and every command refused, until the
  holder clears it explicitly. A clear needs a fresh command before the robot moves again.
- While the base reports a fault (the driver's `status().fault`: an error bit that is not only a
  warning, or an e-stop; a status without it: any error code), is out of CAN command mode
  (`can_drive`) or its CAN link is down, commands are refused and zero
  is sent (so the base gets zero as soon as it is back).
- The gate sends to the base on every tick, `rate_hz` (50 Hz) whether or not anyone drives, so
  the base's own command timeout never fires under an operator; it also ticks at once when a
  command or an e-stop arrives, and exactly when the command timeout falls due.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional, Protocol

from shared.errors import ConfigError
from shared.teleop import OPS, TeleopReply, validate_session_id

log = logging.getLogger(__name__)


class BaseStatus(Protocol):
    """What the gate reads of the base's state (the driver's status dataclass has more)."""

    @property
    def link_up(self) -> bool: ...

    @property
    def error_code(self) -> int: ...


class BaseControl(Protocol):
    """The base as the gate drives it (edge_agent/sensors/scout_mini.py provides it)."""

    def send_motion(self, linear_mps: float, angular_rps: float) -> None: ...

    def status(self) -> BaseStatus: ...


@dataclass
class GateConfig:
    """The safety limits the gate applies to an operator's commands (indoor defaults)."""

    max_linear_mps: float = 1.0
    """Fastest forward or backward speed passed to the base (m/s); faster commands are clamped."""
    max_angular_rps: float = 1.0
    """Fastest turn rate passed to the base (rad/s); faster commands are clamped."""
    max_linear_accel_mps2: float = 1.0
    """Fastest speed-up (m/s^2): 0 to 1 m/s in one second. Slowing down is never limited."""
    max_angular_accel_rps2: float = 2.0
    """Fastest turn-rate speed-up (rad/s^2): 0 to 1 rad/s in half a second. Slowing is never limited."""
    command_timeout_s: float = 0.25
    """No command from the operator for this long: zero velocity."""
    lease_timeout_s: float = 2.0
    """The operator's lease lapses this long after its last claim, renew or command (a crashed client frees the robot)."""
    rate_hz: float = 50.0
    """How often the gate sends to the base, driven or not (the SCOUT MINI stops by itself without commands)."""

    def __post_init__(self) -> None:
        for name in ("max_linear_mps", "max_angular_rps", "max_linear_accel_mps2", "max_angular_accel_rps2",
                     "command_timeout_s", "lease_timeout_s", "rate_hz"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"teleop.{name} must be a positive number, got {value!r}")
        if self.lease_timeout_s < self.command_timeout_s:
            raise ConfigError(f"teleop.lease_timeout_s ({self.lease_timeout_s}) must be at least "
                              f"teleop.command_timeout_s ({self.command_timeout_s})")


@dataclass(frozen=True)
class GateState:
    """A snapshot of the gate."""

    holder: Optional[str]
    """The session holding the lease (None: free)."""
    estop: bool
    """The emergency stop is latched."""
    estop_by: Optional[str]
    """Which session latched it."""
    base_problem: Optional[str]
    """Why the base refuses commands ('CAN link down', 'base error 0x0004'), None when it is fine."""
    linear_mps: float
    """The last linear velocity sent to the base."""
    angular_rps: float
    """The last angular velocity sent to the base."""
    accepted: int
    """Commands applied so far."""
    refused: int
    """Commands refused so far (not the holder, e-stop, base problem)."""
    last_refusal: str
    """Why the latest refused command was refused."""
    send_errors: int
    """send_motion calls that raised (link down mid-send)."""


def _ramp(current: float, target: float, max_step: float) -> float:
    """The next velocity toward `target`: at once when slowing or stopping, by at most `max_step` when speeding up."""
    if target == 0.0 or (current * target > 0 and abs(target) <= abs(current)):
        return target
    if current * target < 0:
        current = 0.0  # a reversal stops first, then speeds up the other way
    return current + max(-max_step, min(max_step, target - current))


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


class CommandGate:
    """The rules of the module docstring over one base. Thread-safe: Zenoh callbacks call the
    operator side (`request`, `command`), one thread calls `tick`."""

    def __init__(self, base: BaseControl, config: GateConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.base = base
        self.config = config or GateConfig()
        self.clock = clock
        self.on_change: Optional[Callable[[], None]] = None
        """Called (outside the lock) after an accepted command, an e-stop or a release: `GateRunner` ticks at once."""
        self._lock = threading.Lock()
        self._holder: Optional[str] = None
        self._holder_seen = 0.0
        self._estop_by: Optional[str] = None
        self._target = (0.0, 0.0)
        self._last_command: Optional[float] = None
        self._sent = (0.0, 0.0)
        self._last_tick: Optional[float] = None
        self._base_problem: Optional[str] = "no base status yet"
        self._accepted = self._refused = self._send_errors = 0
        self._last_refusal = ""

    # the operator side ------------------------------------------------------------------------
    def request(self, op: str, session: str) -> TeleopReply:
        """Do one `shared.teleop` op for `session`; the reply says whether, why not, and the state after."""
        if op not in OPS:
            return self._reply(False, str(op), f"unknown op {op!r}; expected one of {', '.join(OPS)}")
        try:
            validate_session_id(session)
        except ValueError as error:
            return self._reply(False, op, str(error))
        ok, reason = getattr(self, f"_{op}")(session)
        if op in ("estop", "release") and ok:
            self._changed()
        return self._reply(ok, op, reason)

    def command(self, session: str, linear_mps: float, angular_rps: float) -> Optional[str]:
        """Offer one velocity command: None when it is applied (clamped), else why it is refused."""
        if not (math.isfinite(linear_mps) and math.isfinite(angular_rps)):
            return self._refuse(f"non-finite velocity ({linear_mps}, {angular_rps})")
        with self._lock:
            now = self.clock()
            self._expire(now)
            if session != self._holder:
                reason = "no operator holds the robot: claim it first" if self._holder is None \
                    else f"the robot is held by {self._holder}"
            elif self._estop_by is not None:
                reason = "emergency stop latched: clear it first"
            elif self._base_problem is not None:
                reason = f"the base refuses commands: {self._base_problem}"
            else:
                reason = None
            if session == self._holder:
                self._holder_seen = now  # a live operator keeps its lease even while refused
            if reason is None:
                self._target = (_clamp(linear_mps, self.config.max_linear_mps),
                                _clamp(angular_rps, self.config.max_angular_rps))
                self._last_command = now
                self._accepted += 1
        if reason is not None:
            return self._refuse(reason)
        self._changed()
        return None

    def _claim(self, session: str) -> tuple[bool, str]:
        with self._lock:
            now = self.clock()
            self._expire(now)
            if self._holder not in (None, session):
                left = self._holder_seen + self.config.lease_timeout_s - now
                return False, (f"the robot is held by {self._holder} (its lease lapses {left:.1f} s from now unless "
                               "it renews; it renews while it runs)")
            if self._holder is None:
                log.info("teleop: %s holds the robot", session)
            self._holder, self._holder_seen = session, now
            return True, ""

    def _renew(self, session: str) -> tuple[bool, str]:
        with self._lock:
            now = self.clock()
            self._expire(now)
            if self._holder != session:
                return False, "this session does not hold the robot (lease lapsed or never claimed): claim it"
            self._holder_seen = now
            return True, ""

    def _release(self, session: str) -> tuple[bool, str]:
        with self._lock:
            self._expire(self.clock())
            if self._holder != session:
                return False, "this session does not hold the robot"
            log.info("teleop: %s released the robot", session)
            self._drop_holder()
            return True, ""

    def _estop(self, session: str) -> tuple[bool, str]:
        with self._lock:
            if self._estop_by is None:
                log.warning("teleop: emergency stop latched by %s", session)
                self._estop_by = session
            self._target, self._last_command = (0.0, 0.0), None
            return True, ""

    def _clear(self, session: str) -> tuple[bool, str]:
        with self._lock:
            self._expire(self.clock())
            if self._estop_by is None:
                return True, ""
            if self._holder != session:
                who = "claim the robot first" if self._holder is None else f"it is held by {self._holder}"
                return False, f"only the operator holding the robot may clear the emergency stop: {who}"
            log.warning("teleop: emergency stop cleared by %s", session)
            self._estop_by = None
            self._target, self._last_command = (0.0, 0.0), None
            return True, ""

    def _state(self, session: str) -> tuple[bool, str]:
        with self._lock:
            self._expire(self.clock())
        return True, ""

    # the base side ----------------------------------------------------------------------------
    def tick(self) -> tuple[float, float]:
        """Read the base, apply every rule, send one motion command; returns what was sent."""
        problem = self._read_base()
        with self._lock:
            now = self.clock()
            self._expire(now)
            if problem != self._base_problem:
                (log.warning if problem else log.info)("teleop: base %s", problem or "ready")
                if problem is not None:
                    self._target, self._last_command = (0.0, 0.0), None
            self._base_problem = problem
            if self._last_command is not None and now - self._last_command >= self.config.command_timeout_s:
                self._target, self._last_command = (0.0, 0.0), None
            stopped = problem is not None or self._estop_by is not None or self._holder is None
            target = (0.0, 0.0) if stopped else self._target
            period = 1.0 / self.config.rate_hz
            dt = period if self._last_tick is None else min(max(now - self._last_tick, 0.0), 2 * period)
            linear = _ramp(self._sent[0], target[0], self.config.max_linear_accel_mps2 * dt)
            angular = _ramp(self._sent[1], target[1], self.config.max_angular_accel_rps2 * dt)
            self._sent, self._last_tick = (linear, angular), now
        try:
            self.base.send_motion(linear, angular)
        except Exception as error:  # the link went down mid-send: the next tick tries again
            with self._lock:
                self._send_errors += 1
                first = self._send_errors == 1
            (log.warning if first else log.debug)("teleop: send_motion failed: %s", error)
        return linear, angular

    def next_deadline(self) -> Optional[float]:
        """When (gate clock) the command timeout falls due, None while no command is pending."""
        with self._lock:
            return None if self._last_command is None else self._last_command + self.config.command_timeout_s

    def state(self) -> GateState:
        with self._lock:
            return GateState(self._holder, self._estop_by is not None, self._estop_by, self._base_problem,
                             self._sent[0], self._sent[1], self._accepted, self._refused, self._last_refusal,
                             self._send_errors)

    # pieces -----------------------------------------------------------------------------------
    def _read_base(self) -> Optional[str]:
        try:
            status = self.base.status()
            link_up, error_code = bool(status.link_up), int(status.error_code)
            # The driver's status knows which bits are faults (an under-voltage warning still drives);
            # a status without `fault` is judged by its error code alone.
            faulted = bool(getattr(status, "fault", error_code != 0))
            can_drive = bool(getattr(status, "can_drive", True))
        except Exception as error:  # a driver that cannot say is a base we cannot trust
            return f"base status unavailable ({error})"
        if not link_up:
            return "CAN link down"
        if faulted:
            return f"base error 0x{error_code:04x}"
        return None if can_drive else "base not in CAN command mode"

    def _expire(self, now: float) -> None:
        """Lock held: drop a lease not renewed for lease_timeout_s."""
        if self._holder is not None and now - self._holder_seen > self.config.lease_timeout_s:
            log.warning("teleop: the lease of %s lapsed (%.1f s without a message)", self._holder, now - self._holder_seen)
            self._drop_holder()

    def _drop_holder(self) -> None:
        self._holder = None
        self._target, self._last_command = (0.0, 0.0), None

    def _refuse(self, reason: str) -> str:
        with self._lock:
            self._refused += 1
            first = reason != self._last_refusal
            self._last_refusal = reason
        (log.info if first else log.debug)("teleop: command refused: %s", reason)
        return reason

    def _reply(self, ok: bool, op: str, reason: str) -> TeleopReply:
        state = self.state()
        return TeleopReply(ok=ok, op=op, reason=reason, holder=state.holder, estop=state.estop,
                           base=state.base_problem or "ok", lease_timeout_s=self.config.lease_timeout_s)

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change()


class GateRunner:
    """Ticks a gate in a thread of its own: every 1/rate_hz, at once after a command or an
    e-stop, and when the command timeout falls due. `close` sends a last zero."""

    def __init__(self, gate: CommandGate) -> None:
        self.gate = gate
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="teleop-gate", daemon=True)
        gate.on_change = self._wake.set

    def start(self) -> GateRunner:
        self._thread.start()
        return self

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        try:
            self.gate.base.send_motion(0.0, 0.0)
        except Exception as error:
            log.info("teleop: the last zero to the base failed (a stopped driver sends its own): %s", error)

    def _run(self) -> None:
        period = 1.0 / self.gate.config.rate_hz
        next_tick = time.monotonic()
        while not self._stop.is_set():
            wait = next_tick - time.monotonic()
            deadline = self.gate.next_deadline()
            if deadline is not None:
                wait = min(wait, deadline - self.gate.clock() + 0.0005)  # just past it, not just before
            if wait > 0:
                self._wake.wait(wait)
            self._wake.clear()
            if self._stop.is_set():
                return
            try:
                self.gate.tick()
            except Exception:  # never let the thread die: the base would lose its keep-alive
                log.exception("teleop: gate tick failed")
            now = time.monotonic()
            if now >= next_tick:
                next_tick = max(next_tick + period, now)

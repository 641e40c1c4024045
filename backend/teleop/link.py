"""The operator's Zenoh side (the contract is shared/teleop.py): session queries to the robot's
gate, a lease keeper that renews every `renew_s`, and the Twist streamer.

`TwistStreamer` publishes what the intent asks for (backend/teleop/intent.py) at `rate_hz`
while it asks for something, at once when `kick`ed (a key press goes out without waiting for
the next tick), then a few zeros when it stops asking (so the gate stops before its 250 ms
timeout) and then nothing. Twists go with congestion control DROP and express: a late one is
worth nothing, the next supersedes it.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Optional

from backend.teleop.intent import Velocity
from shared.teleop import TeleopReply, TeleopRequest, cmd_vel_key, encode_twist, teleop_key

log = logging.getLogger(__name__)

ZERO_REPEATS = 3
"""Zero Twists sent when the operator stops asking, before going quiet."""


class OperatorLink:
    """One operator session on one robot: its queries, its lease, its Twists."""

    def __init__(self, session, robot: str, session_id: str, query_timeout_s: float = 1.0) -> None:
        import zenoh

        self.robot, self.session_id, self.query_timeout_s = robot, session_id, query_timeout_s
        self._session = session
        self._key = teleop_key(robot)
        self._attachment = session_id.encode()
        self._publisher = session.declare_publisher(cmd_vel_key(robot), congestion_control=zenoh.CongestionControl.DROP,
                                                    priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        self._lock = threading.Lock()
        self.last_reply: Optional[TeleopReply] = None
        """The gate's latest answer (its state: holder, e-stop, base)."""
        self.unanswered = 0
        """Queries in a row that no gate answered."""
        self._stop = threading.Event()
        self._keeper: Optional[threading.Thread] = None

    # queries ----------------------------------------------------------------------------------
    def request(self, op: str) -> Optional[TeleopReply]:
        """Ask the gate; its reply, or None when none came within query_timeout_s."""
        payload = TeleopRequest(op, self.session_id).to_json()
        reply = None
        try:
            for answer in self._session.get(self._key, payload=payload, timeout=self.query_timeout_s):
                if answer.ok is None:
                    log.warning("teleop: the gate answered %s with an error: %s", op, answer.err.payload.to_string())
                    continue
                try:
                    reply = TeleopReply.from_json(answer.ok.payload.to_bytes())
                except ValueError as error:
                    log.warning("teleop: unreadable reply to %s: %s", op, error)
        except Exception as error:  # the session is closing
            log.debug("teleop: %s query failed: %s", op, error)
        with self._lock:
            if reply is None:
                self.unanswered += 1
            else:
                self.unanswered, self.last_reply = 0, reply
        return reply

    def claim(self, timeout_s: float) -> Optional[TeleopReply]:
        """Claim the robot, asking again until a gate answers or `timeout_s` passes (discovery takes
        a moment); the first answer, granted or not, or None when no gate answered."""
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self.request("claim")
            if reply is not None or time.monotonic() >= deadline:
                return reply
            time.sleep(0.1)

    def start_lease_keeper(self, renew_s: float) -> None:
        """Renew every `renew_s` in a thread; a lapsed lease is claimed again when the robot is free."""
        def keep() -> None:
            while not self._stop.wait(renew_s):
                reply = self.request("renew")
                if reply is not None and not reply.ok and reply.holder is None:
                    self.request("claim")

        self._keeper = threading.Thread(target=keep, name="teleop-lease", daemon=True)
        self._keeper.start()

    @property
    def holds_robot(self) -> bool:
        with self._lock:
            return self.last_reply is not None and self.last_reply.holder == self.session_id

    @property
    def estopped(self) -> bool:
        """The gate's e-stop is latched, as its latest reply said."""
        with self._lock:
            return self.last_reply is not None and self.last_reply.estop

    # motion -----------------------------------------------------------------------------------
    def put_twist(self, linear_mps: float, angular_rps: float) -> None:
        self._publisher.put(encode_twist(linear_mps, angular_rps), attachment=self._attachment)

    def close(self) -> None:
        """Stop renewing and give the robot back (best effort: an unreachable gate lets the lease lapse)."""
        self._stop.set()
        if self._keeper is not None:
            self._keeper.join(timeout=self.query_timeout_s + 1.0)
        if self.holds_robot:
            self.request("release")
        try:
            self._publisher.undeclare()
        except Exception:
            pass


class TwistStreamer:
    """Publishes `source(now)` at `rate_hz` while it is not None, then ZERO_REPEATS zeros."""

    def __init__(self, link: OperatorLink, source: Callable[[float], Optional[Velocity]], rate_hz: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.link, self.source, self.period, self.clock = link, source, 1.0 / rate_hz, clock
        self.last_sent: Velocity = (0.0, 0.0)
        self.sent = 0
        self._zeros_left = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="teleop-twists", daemon=True)

    def start(self) -> TwistStreamer:
        self._thread.start()
        return self

    def kick(self) -> None:
        """Publish now (a key was pressed) instead of at the next tick."""
        self._wake.set()

    def close(self) -> None:
        """Stop; a robot still being driven gets its zeros first."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        if self.last_sent != (0.0, 0.0) or self._zeros_left:
            for _ in range(ZERO_REPEATS):
                self._put((0.0, 0.0))

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.period)
            self._wake.clear()
            if self._stop.is_set():
                return
            wanted = self.source(self.clock())
            if wanted is not None:
                self._put(wanted)
                self._zeros_left = ZERO_REPEATS
            elif self._zeros_left:
                self._put((0.0, 0.0))
                self._zeros_left -= 1

    def _put(self, velocity: Velocity) -> None:
        try:
            self.link.put_twist(*velocity)
        except Exception as error:  # the session is closing
            log.debug("teleop: put failed: %s", error)
            return
        self.last_sent = velocity
        self.sent += 1

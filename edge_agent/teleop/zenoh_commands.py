"""The gate's Zenoh side: the operator's Twists and its session / e-stop queries (shared/teleop.py).

`TeleopServer` subscribes to `cmd_vel_key(robot)` ('rag3dsg/<robot>/cmd_vel') and offers each
Twist to the gate under the session id its attachment names; it declares the queryable
`teleop_key(robot)` ('rag3dsg/<robot>/@teleop') and answers each JSON request (claim, renew,
release, estop, clear, state) with the gate's JSON reply. Both run in Zenoh's callback threads:
the gate only takes a lock there, and its own thread (`GateRunner`) talks to the base.

`RobotTeleop` starts the three together (the gate, its runner, the server, on a session of its
own unless given one): what `edge-agent run --teleop.enabled` runs beside the recording.
The agent never publishes on the cmd_vel key (what it applied is recorded, not streamed there).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

from edge_agent.teleop.gate import BaseControl, CommandGate, GateConfig, GateRunner
from shared.teleop import TeleopReply, TeleopRequest, cmd_vel_key, decode_twist, teleop_key, validate_session_id
from shared.topics import validate_robot_name
from shared.zenoh_session import ZenohConfig, open_session

log = logging.getLogger(__name__)


@dataclass
class TeleopConfig(GateConfig):
    """Teleoperation on the robot: the gate's limits, and whether and where it listens."""

    enabled: bool = False
    """Accept an operator's commands (`rag3dsg teleop`) and drive the base through the gate."""
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    """The Zenoh session the operator reaches (peer on the LAN, or client of a router)."""


@dataclass
class TeleopServerStats:
    """What arrived from operators (a snapshot)."""

    twists: int = 0
    """Twists received (applied or refused by the gate)."""
    bad_twists: int = 0
    """Samples on the cmd_vel key that were not a Twist with a session id attachment."""
    queries: int = 0
    """Session and e-stop queries answered."""
    bad_queries: int = 0
    """Queries whose request could not be read (answered with ok false and the reason)."""


class TeleopServer:
    """The cmd_vel subscriber and the @teleop queryable of one robot, feeding one gate."""

    def __init__(self, session, robot: str, gate: CommandGate) -> None:
        self.robot = validate_robot_name(robot)
        self.gate = gate
        self.stats = TeleopServerStats()
        self._lock = threading.Lock()
        self._key = teleop_key(robot)
        self._subscriber = session.declare_subscriber(cmd_vel_key(robot), self._on_twist)
        self._queryable = session.declare_queryable(self._key, self._on_query)

    def close(self) -> None:
        for declared in (self._subscriber, self._queryable):
            try:
                declared.undeclare()
            except Exception:  # the session may already be closed
                pass

    def _on_twist(self, sample) -> None:
        try:
            if sample.attachment is None:
                raise ValueError("a Twist without a session id attachment")
            session = validate_session_id(sample.attachment.to_bytes().decode("utf-8", errors="replace"))
            linear, angular = decode_twist(sample.payload.to_bytes())
        except ValueError as error:
            with self._lock:
                self.stats.bad_twists += 1
                first = self.stats.bad_twists == 1
            (log.warning if first else log.debug)("teleop: ignored a sample on %s: %s", sample.key_expr, error)
            return
        with self._lock:
            self.stats.twists += 1
        self.gate.command(session, linear, angular)

    def _on_query(self, query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else None
        try:
            request = TeleopRequest.from_json(payload)
        except ValueError as error:
            with self._lock:
                self.stats.bad_queries += 1
            reply = TeleopReply(ok=False, op="?", reason=f"bad teleop request: {error}")
        else:
            with self._lock:
                self.stats.queries += 1
            reply = self.gate.request(request.op, request.session)
        try:
            with query:
                query.reply(self._key, reply.to_json())
        except Exception as error:  # the querier gave up (timeout) or the session closes
            log.debug("teleop: reply to %s failed: %s", query.selector, error)


class RobotTeleop:
    """The gate over `base`, ticking, and answering operators on Zenoh, until `close`."""

    def __init__(self, config: TeleopConfig, robot: str, base: BaseControl, session=None) -> None:
        self.config = config
        self.gate = CommandGate(base, config)
        self._own_session = session is None
        self._session = open_session(config.zenoh) if session is None else session
        self.runner = GateRunner(self.gate).start()
        try:
            self.server = TeleopServer(self._session, robot, self.gate)
        except Exception:
            self.runner.close()
            if self._own_session:
                self._session.close()
            raise
        log.info("teleop: the gate listens on %s and %s (max %.2f m/s, %.2f rad/s)", cmd_vel_key(robot),
                 teleop_key(robot), config.max_linear_mps, config.max_angular_rps)

    def close(self) -> None:
        self.server.close()
        self.runner.close()
        if self._own_session:
            self._session.close()

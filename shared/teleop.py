"""The teleoperation contract over Zenoh between an operator (`rag3dsg teleop`) and the robot's
command gate (edge_agent/teleop/).

Motion: the operator puts geometry_msgs/msg/Twist (ROS 2 CDR, as every other message;
linear.x in m/s, angular.z in rad/s, counter-clockwise positive, the rest zero) on
`cmd_vel_key(robot)` = 'rag3dsg/<robot>/cmd_vel', with its session id (UTF-8) as the Zenoh
attachment. The gate applies a Twist only from the session that holds the robot's lease;
anything else is counted and ignored. The agent never publishes on that key itself (what it
applied is recorded, not streamed back there).

Session and e-stop: a queryable on `teleop_key(robot)` = 'rag3dsg/<robot>/@teleop' (a verbatim
chunk, so a `rag3dsg/<robot>/**` subscriber never sees it) takes one JSON request as the query's
payload, `{"op": OP, "session": ID}`, and answers one JSON reply on the same key (`TeleopReply`):
- `claim`: take the lease. Refused while another live session holds it (the reply names it).
- `renew`: keep the lease (the operator does it every half second; an accepted Twist renews too).
- `release`: give it back (on exit). A lease not renewed for the gate's `lease_timeout_s` lapses.
- `estop`: latch the emergency stop, from any session, holder or not: zero goes to the base and
  every Twist is refused until `clear`.
- `clear`: unlatch it; only the holder may (another operator cannot undo someone's e-stop).
- `state`: the gate's state, changing nothing.
Queries are reliable and answered, so the operator knows its e-stop arrived; a Twist is a
best-effort put, since the next one (50 ms later) supersedes it.

Trust: as with a stream without a key, nothing authenticates the operator: anyone who reaches
the robot's Zenoh can claim an idle robot or e-stop it. Restrict who reaches it (TLS and access
control in the Zenoh config).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Literal, Optional

from shared import messages
from shared.topics import ZENOH_PREFIX, validate_robot_name, zenoh_key

CMD_VEL_TOPIC = "/cmd_vel"
"""The operator's velocity commands, geometry_msgs/msg/Twist."""
TWIST_TYPE = "geometry_msgs/msg/Twist"
Op = Literal["claim", "renew", "release", "estop", "clear", "state"]
OPS: tuple[str, ...] = ("claim", "renew", "release", "estop", "clear", "state")
MAX_SESSION_CHARS = 128


def cmd_vel_key(robot: str) -> str:
    """Where the operator puts its Twists: 'rag3dsg/<robot>/cmd_vel'."""
    return zenoh_key(robot, CMD_VEL_TOPIC)


def teleop_key(robot: str) -> str:
    """The gate's session and e-stop queryable: 'rag3dsg/<robot>/@teleop'."""
    return f"{ZENOH_PREFIX}/{validate_robot_name(robot)}/@teleop"


def validate_session_id(session: object) -> str:
    """A session id is printable text of 1 to 128 characters; ValueError saying what is wrong otherwise."""
    if not isinstance(session, str) or not session:
        raise ValueError(f"a teleop session id must be a non-empty string, got {session!r}")
    if len(session) > MAX_SESSION_CHARS or not session.isprintable():
        raise ValueError(f"a teleop session id must be at most {MAX_SESSION_CHARS} printable characters, got {session!r}")
    return session


def encode_twist(linear_mps: float, angular_rps: float) -> bytes:
    """A planar Twist (linear.x, angular.z) as CDR bytes."""
    for name, value in (("linear", linear_mps), ("angular", angular_rps)):
        if not math.isfinite(value):
            raise ValueError(f"twist {name} velocity must be finite, got {value!r}")
    msg = messages.Twist(linear=messages.Vector3(x=float(linear_mps), y=0.0, z=0.0),
                         angular=messages.Vector3(x=0.0, y=0.0, z=float(angular_rps)))
    return messages.encode(msg)


def decode_twist(data: bytes) -> tuple[float, float]:
    """(linear.x, angular.z) of a Twist's CDR bytes; ValueError for bytes that are not one or hold a non-finite value.

    A planar base ignores the other four components."""
    msg = messages.decode(data, TWIST_TYPE)
    linear, angular = float(msg.linear.x), float(msg.angular.z)
    if not (math.isfinite(linear) and math.isfinite(angular)):
        raise ValueError(f"twist holds a non-finite velocity (linear {linear}, angular {angular})")
    return linear, angular


@dataclass(frozen=True)
class TeleopRequest:
    """One query to the gate's `teleop_key` queryable."""

    op: Op
    """What to do: claim, renew, release, estop, clear or state."""
    session: str
    """The operator's session id (the attachment of its Twists)."""

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise ValueError(f"unknown teleop op {self.op!r}; expected one of {', '.join(OPS)}")
        validate_session_id(self.session)

    def to_json(self) -> bytes:
        return json.dumps({"op": self.op, "session": self.session}).encode()

    @classmethod
    def from_json(cls, data: bytes | str | None) -> TeleopRequest:
        """Read a request; ValueError naming the problem for anything else."""
        if data is None or not data:
            raise ValueError('a teleop request needs a JSON payload {"op": ..., "session": ...}')
        try:
            value = json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"a teleop request must be JSON: {error}") from None
        if not isinstance(value, dict) or set(value) != {"op", "session"}:
            raise ValueError(f'a teleop request is {{"op": ..., "session": ...}}, got {value!r}'[:200])
        return cls(value["op"], value["session"])


@dataclass(frozen=True)
class TeleopReply:
    """The gate's answer to a `TeleopRequest`: whether it was done, and the gate's state after it."""

    ok: bool
    """True when the request was done (claim granted, e-stop latched, ...)."""
    op: str
    """The request's op."""
    reason: str = ""
    """Why not, when ok is False (one line, for the operator)."""
    holder: Optional[str] = None
    """The session holding the lease now (None: free)."""
    estop: bool = False
    """The emergency stop is latched."""
    base: str = "ok"
    """The base as the gate sees it: 'ok', or why commands are refused ('CAN link down', 'base error 0x0004')."""
    lease_timeout_s: float = 0.0
    """How long the lease lasts without a renew or a command."""

    def to_json(self) -> bytes:
        return json.dumps(asdict(self)).encode()

    @classmethod
    def from_json(cls, data: bytes | str) -> TeleopReply:
        try:
            value = json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"the gate's reply is not JSON: {error}") from None
        if not isinstance(value, dict):
            raise ValueError(f"the gate's reply is not a JSON object: {value!r}"[:200])
        known = {f.name for f in fields(cls)}
        missing = {"ok", "op"} - set(value)
        if missing:
            raise ValueError(f"the gate's reply lacks {sorted(missing)}: {value!r}"[:200])
        return cls(**{k: v for k, v in value.items() if k in known})

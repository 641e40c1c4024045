"""The streaming contract over Zenoh between the edge agent and the backend (live captures).

Data: every message the agent records is also put on `zenoh_key(robot, topic)` (shared/topics.py)
with the same CDR bytes as in the MCAP file and a `StreamAttachment`: the capture's id (a random
64-bit number per recording, so a restarted agent's capture is never mistaken for the previous
one), the message's sequence number in the capture (0, 1, 2, ... across all topics, in the order the agent writes messages
to its MCAP files, so file order and stream order are one order) and its log time (the MCAP log
time, integer nanoseconds). A gap in the sequence numbers is a lost message (images are sent
with congestion control DROP), which the backend asks for again; with every gap filled the
backend holds exactly the file's messages in the file's order.

Backfill: the agent declares a queryable on `backfill_key(robot)`. A query names an inclusive
range of sequence numbers, or of log times optionally restricted to some topics
(`BackfillRequest.to_parameters`); the agent answers one reply per stored message in the range,
in sequence order, each on the topic's data key with its CDR payload and attachment, from every
file of the current capture, including the file being written. The replies' keys are not the
query's, and many share a key, so the querier must ask with `accept_replies=ReplyKeyExpr.ANY`
(the agent answers anything else with an error reply saying so) and
`consolidation=ConsolidationMode.NONE` (Zenoh's default keeps only the latest reply per key).
Zenoh's own selector parameters (names starting with '_', such as the '_anyke' that
accept_replies=ANY adds) are ignored by `BackfillRequest.from_parameters`.

End of capture: when the recording closes, the agent puts a `CaptureEnd` (the capture's message
count, so the last seq is count - 1) on `end_of_capture_key(robot)`, reliably, and answers a
query on that key with it (an error reply while still recording), for as long as it lingers
after the recording; a backend that missed the put asks there.

Presence: the agent holds a liveliness token on `liveliness_key(robot)` while it runs, so the
backend sees robots come and go.

The control keys use Zenoh "verbatim" chunks (starting with '@'), which wildcards never match:
a subscriber on `robot_key_expr(robot)` (rag3dsg/<robot>/**) receives data only.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Optional

from shared.topics import ZENOH_PREFIX, topic_by_name, validate_robot_name

ATTACHMENT_VERSION = 2
_ATTACHMENT = struct.Struct("<BQqQ")  # version, sequence number, log time (ns), capture id


def new_capture_id() -> int:
    """A fresh 64-bit capture id (random): an agent that restarts under the same robot name starts
    a new capture, and its sequence numbers, which restart at 0, must not be read as the old ones'."""
    import secrets

    return secrets.randbits(64)


@dataclass(frozen=True)
class StreamAttachment:
    """What travels with every streamed message besides its CDR bytes."""

    seq: int
    """Position of the message in the capture, from 0, across all topics, in the order the agent recorded it."""
    log_time_ns: int
    """The message's MCAP log time, integer nanoseconds since the epoch."""
    capture_id: int = 0
    """Which capture of the robot the message belongs to (`new_capture_id`, one per recording)."""

    def __post_init__(self) -> None:
        if self.seq < 0:
            raise ValueError(f"sequence numbers start at 0, got {self.seq}")
        if not 0 <= self.capture_id < 2**64:
            raise ValueError(f"capture id must be an unsigned 64-bit integer, got {self.capture_id}")

    def to_bytes(self) -> bytes:
        return _ATTACHMENT.pack(ATTACHMENT_VERSION, self.seq, self.log_time_ns, self.capture_id)

    @classmethod
    def from_bytes(cls, data: bytes) -> StreamAttachment:
        data = bytes(data)
        if len(data) != _ATTACHMENT.size:
            raise ValueError(f"stream attachment must be {_ATTACHMENT.size} bytes, got {len(data)}")
        version, seq, log_time_ns, capture_id = _ATTACHMENT.unpack(data)
        if version != ATTACHMENT_VERSION:
            raise ValueError(f"stream attachment version {version}; this build reads version {ATTACHMENT_VERSION}")
        return cls(seq, log_time_ns, capture_id)


_CAPTURE_END = struct.Struct("<BQQ")  # version, message count, capture id


@dataclass(frozen=True)
class CaptureEnd:
    """Announced when the agent's recording closes."""

    message_count: int
    """Messages in the capture: they are seq 0 .. message_count - 1."""
    capture_id: int = 0
    """The capture that ended (as in its messages' attachments)."""

    def __post_init__(self) -> None:
        if self.message_count < 0:
            raise ValueError(f"a capture holds at least 0 messages, got {self.message_count}")
        if not 0 <= self.capture_id < 2**64:
            raise ValueError(f"capture id must be an unsigned 64-bit integer, got {self.capture_id}")

    def to_bytes(self) -> bytes:
        return _CAPTURE_END.pack(ATTACHMENT_VERSION, self.message_count, self.capture_id)

    @classmethod
    def from_bytes(cls, data: bytes) -> CaptureEnd:
        data = bytes(data)
        if len(data) != _CAPTURE_END.size:
            raise ValueError(f"capture end must be {_CAPTURE_END.size} bytes, got {len(data)}")
        version, count, capture_id = _CAPTURE_END.unpack(data)
        if version != ATTACHMENT_VERSION:
            raise ValueError(f"capture end version {version}; this build reads version {ATTACHMENT_VERSION}")
        return cls(count, capture_id)


def end_of_capture_key(robot: str) -> str:
    """Where the agent announces (put, and a queryable) that its recording closed: 'rag3dsg/<robot>/@end'."""
    return f"{ZENOH_PREFIX}/{validate_robot_name(robot)}/@end"


def backfill_key(robot: str) -> str:
    """The agent's backfill queryable: 'rag3dsg/<robot>/@backfill'."""
    return f"{ZENOH_PREFIX}/{validate_robot_name(robot)}/@backfill"


def liveliness_key(robot: str) -> str:
    """The agent's liveliness token: 'rag3dsg/<robot>/@alive'."""
    return f"{ZENOH_PREFIX}/{validate_robot_name(robot)}/@alive"


@dataclass(frozen=True)
class BackfillRequest:
    """Stored messages in an inclusive range of sequence numbers, or of log times (optionally of some topics only)."""

    first_seq: Optional[int] = None
    last_seq: Optional[int] = None
    """Inclusive sequence-number range (both set), or None."""
    start_ns: Optional[int] = None
    end_ns: Optional[int] = None
    """Inclusive log-time range in nanoseconds (both set), or None."""
    topics: tuple[str, ...] = ()
    """With a log-time range: only these topics (names with the leading slash); empty = all."""

    def __post_init__(self) -> None:
        by_seq = self.first_seq is not None or self.last_seq is not None
        by_time = self.start_ns is not None or self.end_ns is not None
        if by_seq == by_time or (self.first_seq is None) != (self.last_seq is None) or (self.start_ns is None) != (self.end_ns is None):
            raise ValueError("a backfill request gives either first_seq and last_seq or start_ns and end_ns")
        if by_seq and not 0 <= self.first_seq <= self.last_seq:
            raise ValueError(f"need 0 <= first_seq <= last_seq, got {self.first_seq}..{self.last_seq}")
        if by_time and self.start_ns > self.end_ns:
            raise ValueError(f"need start_ns <= end_ns, got {self.start_ns}..{self.end_ns}")
        if by_seq and self.topics:
            raise ValueError("topics restrict log-time requests only; a sequence range already names its messages")
        for topic in self.topics:
            topic_by_name(topic)

    def to_parameters(self) -> str:
        """Selector parameters, e.g. 'first_seq=10;last_seq=19' or 'start_ns=1;end_ns=2;topics=/imu/data,/tf'."""
        if self.first_seq is not None:
            return f"first_seq={self.first_seq};last_seq={self.last_seq}"
        text = f"start_ns={self.start_ns};end_ns={self.end_ns}"
        return text + (f";topics={','.join(self.topics)}" if self.topics else "")

    @classmethod
    def from_parameters(cls, parameters: str) -> BackfillRequest:
        values: dict[str, str] = {}
        for part in str(parameters).split(";"):
            if not part:
                continue
            name, sep, value = part.partition("=")
            if name.startswith("_"):
                continue  # Zenoh's own selector parameters (_anyke, _time)
            if not sep:
                raise ValueError(f"backfill parameter {part!r} is not name=value")
            values[name] = value
        unknown = set(values) - {"first_seq", "last_seq", "start_ns", "end_ns", "topics"}
        if unknown:
            raise ValueError(f"unknown backfill parameters {sorted(unknown)} in {parameters!r}")
        try:
            number = {k: int(v) for k, v in values.items() if k != "topics"}
        except ValueError:
            raise ValueError(f"backfill range bounds must be integers, got {parameters!r}") from None
        topics = tuple(t for t in values.get("topics", "").split(",") if t)
        return cls(number.get("first_seq"), number.get("last_seq"), number.get("start_ns"), number.get("end_ns"), topics)

    def contains(self, seq: int, topic: str, log_time_ns: int) -> bool:
        if self.first_seq is not None:
            return self.first_seq <= seq <= self.last_seq
        return self.start_ns <= log_time_ns <= self.end_ns and (not self.topics or topic in self.topics)


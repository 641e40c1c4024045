"""The streaming contract over Zenoh between the edge agent and the backend (live captures).

Data: every message the agent records is also put on `zenoh_key(robot, topic)` (shared/topics.py)
with the same CDR bytes as in the MCAP file and a `StreamAttachment`: the capture's id (a random
64-bit number per recording, so a restarted agent's capture is never mistaken for the previous
one), the message's sequence number in the capture (0, 1, 2, ... across all topics, in the order
the agent writes messages to its MCAP files, so file order and stream order are one order), its
log time (the MCAP log time, integer nanoseconds) and a tag: HMAC-SHA256 of all of these, the
topic and the bytes under the robot's stream key (`load_stream_key`; zeros when the agent has
none). A gap in the sequence numbers is a lost message (images are sent with congestion control
DROP), which the backend asks for again; with every gap filled the backend holds exactly the
file's messages in the file's order.

Trust: the protocol alone cannot tell the robot from a peer that publishes on its keys. With a
stream key on both sides it can: an untagged or badly tagged message or end is dropped. Without
one the backend still detects what contradicts the capture (two versions of one sequence number,
messages past the announced end, an end that does not match what arrived) and then never calls
the capture complete.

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
count, so the last seq is count - 1, the messages per topic, and a SHA-256 digest of all the
messages in order, `CaptureDigest`; tagged like the messages) on `end_of_capture_key(robot)`,
reliably, and answers a query on that key with it (an error reply while still recording), for
as long as it lingers after the recording; a backend that missed the put asks there.

Presence: the agent holds a liveliness token on `liveliness_key(robot)` while it runs, so the
backend sees robots come and go.

The control keys use Zenoh "verbatim" chunks (starting with '@'), which wildcards never match:
a subscriber on `robot_key_expr(robot)` (rag3dsg/<robot>/**) receives data only.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from shared.topics import ZENOH_PREFIX, topic_by_name, validate_robot_name
from shared.errors import InputError

log = logging.getLogger(__name__)

ATTACHMENT_VERSION = 3
TAG_BYTES = 16
_ATTACHMENT = struct.Struct(f"<BQqQ{TAG_BYTES}s")  # version, sequence number, log time (ns), capture id, tag
_NO_TAG = bytes(TAG_BYTES)
MIN_KEY_BYTES = 16


class UnauthenticatedError(ValueError):
    """A message or end whose tag does not verify with the stream key (forged, or the sender has another key or none)."""


def new_capture_id() -> int:
    """A fresh 64-bit capture id (random): an agent that restarts under the same robot name starts
    a new capture, and its sequence numbers, which restart at 0, must not be read as the old ones'."""
    import secrets

    return secrets.randbits(64)


def load_stream_key(path: str | Path) -> bytes:
    """The robot's stream key from `path`: at least 16 random bytes, raw or as hex text (for example
    `python -c "import secrets; print(secrets.token_hex(32))" > stream.key`). The same file goes on
    the robot and on the server; anyone who can read it can sign messages as the robot."""
    path = Path(path).expanduser()
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(f"stream key {path} cannot be read: {error.strerror or error}") from None
    text = data.strip()
    try:
        key = bytes.fromhex(text.decode("ascii")) if text else b""
    except (UnicodeDecodeError, ValueError):
        key = data  # not hex text: the raw bytes are the key
    if len(key) < MIN_KEY_BYTES:
        raise InputError(f"stream key {path} holds {len(key)} bytes; it needs at least {MIN_KEY_BYTES} random bytes "
                         "(e.g. the output of `python -c \"import secrets; print(secrets.token_hex(32))\"`)")
    if hasattr(os, "getuid") and path.stat().st_mode & 0o007:  # the service group (rag3dsg) may read it
        log.warning("stream key %s can be read by other users (mode %o): chmod 600 it", path, path.stat().st_mode & 0o777)
    return key


def message_tag(key: Optional[bytes], capture_id: int, seq: int, log_time_ns: int, topic: str, payload: bytes) -> bytes:
    """HMAC-SHA256 (truncated to 16 bytes) of a message's identity and bytes under the stream key;
    16 zero bytes without a key. Binding the capture id, seq, log time and topic means a signed
    message cannot be replayed as another message or into another capture."""
    if key is None:
        return _NO_TAG
    mac = hmac.new(key, struct.pack("<QQq", capture_id, seq, log_time_ns) + topic.encode() + b"\0", hashlib.sha256)
    mac.update(payload)
    return mac.digest()[:TAG_BYTES]


@dataclass(frozen=True)
class StreamAttachment:
    """What travels with every streamed message besides its CDR bytes."""

    seq: int
    """Position of the message in the capture, from 0, across all topics, in the order the agent recorded it."""
    log_time_ns: int
    """The message's MCAP log time, integer nanoseconds since the epoch."""
    capture_id: int = 0
    """Which capture of the robot the message belongs to (`new_capture_id`, one per recording)."""
    tag: bytes = _NO_TAG
    """`message_tag` of the message under the stream key (zeros when the agent has no key)."""

    def __post_init__(self) -> None:
        if self.seq < 0:
            raise ValueError(f"sequence numbers start at 0, got {self.seq}")
        if not 0 <= self.capture_id < 2**64:
            raise ValueError(f"capture id must be an unsigned 64-bit integer, got {self.capture_id}")
        if len(self.tag) != TAG_BYTES:
            raise ValueError(f"a message tag is {TAG_BYTES} bytes, got {len(self.tag)}")

    @classmethod
    def signed(cls, key: Optional[bytes], capture_id: int, seq: int, log_time_ns: int, topic: str,
               payload: bytes) -> StreamAttachment:
        """The attachment of one message, tagged under `key` (None: untagged)."""
        return cls(seq, log_time_ns, capture_id, message_tag(key, capture_id, seq, log_time_ns, topic, payload))

    def verify(self, key: Optional[bytes], topic: str, payload: bytes) -> None:
        """Raise UnauthenticatedError unless the tag is the message's under `key` (no key: nothing to check)."""
        if key is not None and not hmac.compare_digest(
                self.tag, message_tag(key, self.capture_id, self.seq, self.log_time_ns, topic, payload)):
            raise UnauthenticatedError(f"{topic} seq {self.seq}: tag does not verify with the stream key")

    def to_bytes(self) -> bytes:
        return _ATTACHMENT.pack(ATTACHMENT_VERSION, self.seq, self.log_time_ns, self.capture_id, self.tag)

    @classmethod
    def from_bytes(cls, data: bytes) -> StreamAttachment:
        data = bytes(data)
        if len(data) != _ATTACHMENT.size:
            raise ValueError(f"stream attachment must be {_ATTACHMENT.size} bytes, got {len(data)}")
        version, seq, log_time_ns, capture_id, tag = _ATTACHMENT.unpack(data)
        if version != ATTACHMENT_VERSION:
            raise ValueError(f"stream attachment version {version}; this build reads version {ATTACHMENT_VERSION}")
        return cls(seq, log_time_ns, capture_id, tag)


class CaptureDigest:
    """A running SHA-256 over a capture's messages in sequence order, and the count per topic: the
    agent's and the backend's agree exactly when they hold the same messages in the same order."""

    def __init__(self) -> None:
        self._hash = hashlib.sha256()
        self.count = 0
        self.topic_counts: dict[str, int] = {}

    def add(self, seq: int, topic: str, log_time_ns: int, payload: bytes) -> None:
        self._hash.update(struct.pack("<QqQ", seq, log_time_ns, len(payload)) + topic.encode() + b"\0")
        self._hash.update(payload)
        self.count += 1
        self.topic_counts[topic] = self.topic_counts.get(topic, 0) + 1

    def digest(self) -> bytes:
        return self._hash.digest()

    def end(self, capture_id: int) -> CaptureEnd:
        """The end of a capture holding exactly the messages added so far."""
        return CaptureEnd(self.count, capture_id, self.digest(), tuple(sorted(self.topic_counts.items())))


_CAPTURE_END = struct.Struct("<BQQ32sH")  # version, message count, capture id, digest, topics; then topics, tag
_TOPIC_COUNT = struct.Struct("<BQ")  # name length, count (then the name)


@dataclass(frozen=True)
class CaptureEnd:
    """Announced when the agent's recording closes: what the capture holds, so the backend can
    check that it has exactly that."""

    message_count: int
    """Messages in the capture: they are seq 0 .. message_count - 1."""
    capture_id: int = 0
    """The capture that ended (as in its messages' attachments)."""
    digest: bytes = bytes(32)
    """`CaptureDigest.digest()` over all the capture's messages."""
    topic_counts: tuple[tuple[str, int], ...] = ()
    """Messages per topic, sorted by topic name."""

    def __post_init__(self) -> None:
        if self.message_count < 0:
            raise ValueError(f"a capture holds at least 0 messages, got {self.message_count}")
        if not 0 <= self.capture_id < 2**64:
            raise ValueError(f"capture id must be an unsigned 64-bit integer, got {self.capture_id}")
        if len(self.digest) != 32:
            raise ValueError(f"a capture digest is 32 bytes, got {len(self.digest)}")
        if sum(n for _, n in self.topic_counts) not in (0, self.message_count) or any(n < 0 for _, n in self.topic_counts):
            raise ValueError(f"topic counts {dict(self.topic_counts)} do not add up to {self.message_count} messages")

    def to_bytes(self, key: Optional[bytes] = None) -> bytes:
        """The end as sent, tagged under `key` (HMAC-SHA256 of the rest, 16 bytes; zeros without a key)."""
        body = bytearray(_CAPTURE_END.pack(ATTACHMENT_VERSION, self.message_count, self.capture_id, self.digest,
                                           len(self.topic_counts)))
        for name, count in self.topic_counts:
            encoded = name.encode()
            body += _TOPIC_COUNT.pack(len(encoded), count) + encoded
        tag = _NO_TAG if key is None else hmac.new(key, bytes(body), hashlib.sha256).digest()[:TAG_BYTES]
        return bytes(body) + tag

    @classmethod
    def from_bytes(cls, data: bytes, key: Optional[bytes] = None) -> CaptureEnd:
        """Read an end; with `key`, raise UnauthenticatedError unless its tag verifies."""
        data = bytes(data)
        if len(data) < _CAPTURE_END.size + TAG_BYTES:
            raise ValueError(f"capture end must be at least {_CAPTURE_END.size + TAG_BYTES} bytes, got {len(data)}")
        version, count, capture_id, digest, n_topics = _CAPTURE_END.unpack_from(data)
        if version != ATTACHMENT_VERSION:
            raise ValueError(f"capture end version {version}; this build reads version {ATTACHMENT_VERSION}")
        offset, topics = _CAPTURE_END.size, []
        for _ in range(n_topics):
            if offset + _TOPIC_COUNT.size > len(data) - TAG_BYTES:
                raise ValueError("capture end is cut short in its topic counts")
            length, topic_count = _TOPIC_COUNT.unpack_from(data, offset)
            offset += _TOPIC_COUNT.size
            name = data[offset:offset + length]
            offset += length
            if len(name) != length or offset > len(data) - TAG_BYTES:
                raise ValueError("capture end is cut short in its topic names")
            try:
                topics.append((name.decode(), topic_count))
            except UnicodeDecodeError:
                raise ValueError("capture end holds a topic name that is not UTF-8") from None
        if offset != len(data) - TAG_BYTES:
            raise ValueError(f"capture end has {len(data) - TAG_BYTES - offset} bytes too many")
        if key is not None and not hmac.compare_digest(
                data[offset:], hmac.new(key, data[:offset], hashlib.sha256).digest()[:TAG_BYTES]):
            raise UnauthenticatedError("capture end: tag does not verify with the stream key")
        return cls(count, capture_id, digest, tuple(topics))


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


"""Backfill: the agent answers Zenoh queries for any stored range of the capture (shared/stream.py).

`BackfillStore` listens to the recorder (shared/capture/recorder.py) and keeps an index
of where every message lives, so a query reads only the part of the capture it asks for:

- on disk: each byte range the recorder hands to the operating system (a closed chunk and its
  message indexes, or a finished file's last chunk and summary) becomes a segment that knows
  the sequence numbers of its messages, their topics (one byte each) and their log-time span.
  A segment is read with mcap's StreamReader from its own offsets, so the open file needs no
  footer and a finished split file is read like any other. Messages are numbered in file
  order within a segment, which is the recorder's write order: the seq of the live stream.
- in memory: every message written but not yet on disk (the recorder's open chunk: at most
  `RecorderConfig.chunk_size_bytes` plus one message, and at most `fsync_interval_s` old) is
  always kept, since no file holds it yet; beyond those, the most recent messages are kept up
  to `memory_tail_bytes`, so the usual short dropout is answered without reading the disk.

The store also runs the capture's digest (`CaptureDigest`) over every message, for its end.
`BackfillServer` (edge_agent/sinks/backfill_server.py) answers the queries from it.
"""

from __future__ import annotations

import io
import logging
import threading
from array import array
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

from mcap.exceptions import EndOfFile
from mcap.records import DataEnd, Message
from mcap.stream_reader import StreamReader

from shared.capture.recorder import RecorderListener
from shared.stream import BackfillRequest, CaptureDigest, CaptureEnd, new_capture_id
from shared.topics import Topic
from shared.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass
class BackfillConfig:
    """How the agent keeps and serves the capture for backends that missed messages."""

    memory_tail_bytes: int = 64 * 1024 * 1024
    """Recent messages kept in memory besides the unflushed ones (bytes of CDR); older ones are read from disk."""
    linger_s: float = 5.0
    """After the recording closes, keep answering backfill this long (seconds, from the close; queries do not extend it)."""
    max_query_messages: int = 2000
    """Most messages one backfill query is answered with; the reply then ends with an error reply
    saying where to ask again (the backend asks for 200 at a time)."""
    max_query_bytes: int = 64 * 1024 * 1024
    """Most CDR bytes one backfill query is answered with (at least one message is always sent)."""
    max_pending_queries: int = 4
    """Backfill queries waiting to be answered; beyond it the widest waiting range (or the new one,
    if it is no narrower) gets a 'busy' error reply at once. Narrow ranges are answered first."""
    worker_niceness: int = 10
    """Nice increment of the thread that answers backfill (Linux), so recording and live streaming
    get the CPU first; 0 leaves it at the agent's priority."""

    def __post_init__(self) -> None:
        for name, low in (("memory_tail_bytes", 0), ("max_query_messages", 1), ("max_query_bytes", 1),
                          ("max_pending_queries", 1), ("worker_niceness", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"BackfillConfig.{name} must be an integer >= {low}, got {value!r}")
        if not self.linger_s >= 0:
            raise ConfigError(f"BackfillConfig.linger_s must be >= 0 seconds, got {self.linger_s!r}")


@dataclass(frozen=True)
class StoredMessage:
    """One recorded message as backfill returns it."""

    seq: int
    """Its sequence number in the capture."""
    topic: Topic
    """Its topic."""
    cdr: bytes
    """The CDR bytes, exactly as in the MCAP file."""
    log_time_ns: int
    """Its MCAP log time."""


class BackfillError(RuntimeError):
    """The capture on disk does not hold what the index says (a file changed under the agent)."""


@dataclass(frozen=True)
class _Segment:
    path: Path
    start_offset: int
    end_offset: int
    first_seq: int
    topic_codes: bytes
    """One byte per message, in seq order: its topic's index in the store's topic list."""
    min_log_ns: int
    max_log_ns: int

    @property
    def end_seq(self) -> int:
        return self.first_seq + len(self.topic_codes)


class BackfillStore(RecorderListener):
    """Where each recorded message can be found again; see the module docstring. Thread-safe."""

    def __init__(self, config: BackfillConfig | None = None, capture_id: Optional[int] = None) -> None:
        self.config = config or BackfillConfig()
        self.capture_id = new_capture_id() if capture_id is None else int(capture_id)
        """This capture's id, carried by every streamed and backfilled message and by its end."""
        self._lock = threading.Lock()
        self._topics: list[Topic] = []
        self._codes: dict[str, int] = {}
        self._segments: list[_Segment] = []
        self._memory: deque[StoredMessage] = deque()
        self._memory_bytes = 0
        self._next_seq = 0
        self._disk_seq = 0
        self._unflushed_codes = bytearray()
        self._unflushed_log_ns: array = array("q")
        self._closed_count: Optional[int] = None
        self._digest = CaptureDigest()
        self._end: Optional[CaptureEnd] = None

    # recorder side (writer thread) ------------------------------------------------------
    def on_message(self, seq: int, topic: Topic, cdr: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        with self._lock:
            if seq != self._next_seq:
                raise BackfillError(f"recorder sequence jumped from {self._next_seq - 1} to {seq}")
            code = self._codes.get(topic.name)
            if code is None:
                if len(self._topics) >= 256:
                    raise BackfillError("more than 256 topics in one capture")
                code = self._codes[topic.name] = len(self._topics)
                self._topics.append(topic)
            self._next_seq += 1
            self._digest.add(seq, topic.name, log_time_ns, cdr)
            self._unflushed_codes.append(code)
            self._unflushed_log_ns.append(log_time_ns)
            self._memory.append(StoredMessage(seq, topic, cdr, log_time_ns))
            self._memory_bytes += len(cdr)
            self._evict_locked()

    def on_flushed(self, path: Path, start_offset: int, end_offset: int, messages_on_disk: int, finished: bool) -> None:
        with self._lock:
            count = messages_on_disk - self._disk_seq
            if count < 0 or count > len(self._unflushed_codes):
                raise BackfillError(f"recorder reports {messages_on_disk} messages on disk; the store knows "
                                    f"{self._disk_seq} on disk and {self._next_seq} written")
            if count:
                times = self._unflushed_log_ns[:count]
                self._segments.append(_Segment(Path(path), start_offset, end_offset, self._disk_seq,
                                               bytes(self._unflushed_codes[:count]), min(times), max(times)))
                del self._unflushed_codes[:count]
                del self._unflushed_log_ns[:count]
                self._disk_seq = messages_on_disk
            self._evict_locked()

    def on_closed(self, message_count: int) -> None:
        with self._lock:
            if message_count != self._digest.count:
                raise BackfillError(f"recorder closed with {message_count} messages; the store saw {self._digest.count}")
            self._closed_count = message_count
            self._end = self._digest.end(self.capture_id)

    def _evict_locked(self) -> None:
        memory = self._memory
        while memory and self._memory_bytes > self.config.memory_tail_bytes and memory[0].seq < self._disk_seq:
            self._memory_bytes -= len(memory.popleft().cdr)

    # query side -------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        """Messages recorded so far."""
        with self._lock:
            return self._next_seq

    @property
    def capture_end(self) -> Optional[CaptureEnd]:
        """The capture's end (count, digest, topic counts) once the recording closed, else None."""
        with self._lock:
            return self._end

    def memory_usage(self) -> tuple[int, int]:
        """(messages, CDR bytes) held in memory now."""
        with self._lock:
            return len(self._memory), self._memory_bytes

    def messages(self, request: BackfillRequest) -> Iterator[StoredMessage]:
        """Every stored message in `request`'s range, in sequence order (from memory where it can, else disk)."""
        with self._lock:
            memory = list(self._memory)
            segments = list(self._segments)
            topics = list(self._topics)
            codes = dict(self._codes)
            # Messages from memory_first on are all in memory (unflushed ones are never evicted).
            memory_first = memory[0].seq if memory else self._next_seq
        if request.first_seq is not None:
            first, last = request.first_seq, request.last_seq
            for segment in segments:
                if segment.end_seq <= first or segment.first_seq > last or segment.first_seq >= memory_first:
                    continue
                for message in self._read_segment(segment, topics):
                    if first <= message.seq <= last and message.seq < memory_first:
                        yield message
            for message in memory:
                if first <= message.seq <= last:
                    yield message
            return
        wanted = {codes[name] for name in request.topics if name in codes} if request.topics else None
        if wanted is not None and not wanted:
            return
        for segment in segments:
            if (segment.first_seq >= memory_first or segment.max_log_ns < request.start_ns
                    or segment.min_log_ns > request.end_ns
                    or (wanted is not None and not wanted.intersection(segment.topic_codes))):
                continue
            for message in self._read_segment(segment, topics):
                if message.seq < memory_first and request.contains(message.seq, message.topic.name, message.log_time_ns):
                    yield message
        for message in memory:
            if request.contains(message.seq, message.topic.name, message.log_time_ns):
                yield message

    @staticmethod
    def _read_segment(segment: _Segment, topics: list[Topic]) -> Iterator[StoredMessage]:
        with open(segment.path, "rb") as stream:
            stream.seek(segment.start_offset)
            data = stream.read(segment.end_offset - segment.start_offset)
        if len(data) != segment.end_offset - segment.start_offset:
            raise BackfillError(f"{segment.path} is shorter than the {segment.end_offset} bytes the recorder wrote")
        reader = StreamReader(io.BytesIO(data), skip_magic=True, record_size_limit=max(len(data), 1))
        index = 0
        records = reader.records
        while True:
            try:
                record = next(records)
            except (StopIteration, EndOfFile):
                break  # the range ends where the recorder's last record ended
            if isinstance(record, DataEnd):
                break
            if not isinstance(record, Message):
                continue
            if index >= len(segment.topic_codes):
                raise BackfillError(f"{segment.path} bytes {segment.start_offset}..{segment.end_offset} hold more "
                                    f"messages than the {len(segment.topic_codes)} the recorder wrote there")
            yield StoredMessage(segment.first_seq + index, topics[segment.topic_codes[index]], bytes(record.data),
                                record.log_time)
            index += 1
        if index != len(segment.topic_codes):
            raise BackfillError(f"{segment.path} bytes {segment.start_offset}..{segment.end_offset} hold {index} "
                                f"messages; the recorder wrote {len(segment.topic_codes)} there")

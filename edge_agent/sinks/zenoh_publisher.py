"""Stream the capture over Zenoh while it is recorded (the contract is shared/stream.py).

`EdgeStreamer` is a recorder listener (shared/capture/recorder.py). For every message
the recorder writes it gets the capture sequence number and the exact CDR bytes, hands them to
the backfill store (edge_agent/sinks/backfill.py) and to a queue, and returns: a streamer
thread publishes from the queue, one Zenoh publisher per topic on `zenoh_key(robot, topic)`,
with `StreamAttachment(seq, log_time_ns, capture id, tag)`, the tag signed with the robot's
stream key (`StreamConfig.key_file`). The recorder never waits for the network.

Quality of service per topic (`Topic.delivery`):
- droppable (images): congestion control DROP, best effort, priority `image_priority` (below the
  rest), so a congested link sheds images and keeps the poses flowing;
- reliable (IMU, odometry, poses, TF, camera info, health): reliable, congestion control BLOCK,
  priority `reliable_priority`. BLOCK holds only the streamer thread, and Zenoh gives up on a
  link that stays blocked (its `wait_before_close`), so this never reaches the recorder.

When the queue is full. Images are dropped once the queued bytes reach `max_queued_image_bytes`;
reliable messages have their own, larger bound, `max_queued_reliable_messages` (they are small:
the default is minutes of IMU), and beyond it are dropped as well. Either way the message is on
disk and in the backfill store, and its seq is missing from the stream, so the backend sees the
gap and asks for exactly those messages; drops are counted per topic for /agent/health.

Presence and end. While the streamer runs it holds a liveliness token on `liveliness_key(robot)`.
When the recording closes it publishes `CaptureEnd` on `end_of_capture_key(robot)` after every
queued message (the capture's count, digest and messages per topic, signed), keeps answering
backfill until `backfill.linger_s` after the close (no query extends it, and the answer in
progress stops there), then withdraws the token and closes the session.

No router. In client mode Zenoh refuses to open a session while the router is unreachable; the
streamer then keeps recording into the backfill store and retries every `connect_retry_s`, and
the backend catches up by backfill once it is reachable. An invalid Zenoh setting fails at start.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from edge_agent.sinks.backfill import BackfillConfig, BackfillStore
from edge_agent.sinks.backfill_server import BackfillServer, BackfillServerStats
from shared.capture.recorder import McapRecorder, RecorderListener
from shared.stream import CaptureEnd, StreamAttachment, end_of_capture_key, liveliness_key, load_stream_key
from shared.topics import ALL_TOPICS, Topic, validate_robot_name, zenoh_key
from shared.zenoh_session import ZenohConfig, open_session
from shared.errors import ConfigError

log = logging.getLogger(__name__)

PriorityName = Literal["real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low", "background"]


@dataclass
class StreamConfig:
    """Streaming the capture live over Zenoh (the robot name is AgentConfig.robot)."""

    enabled: bool = False
    """Publish every recorded message on Zenoh and answer backfill queries while recording."""
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    """How to reach the backend: peer on the LAN, or client of a router (TLS settings go in extra_json5)."""
    image_priority: PriorityName = "data_low"
    """Zenoh priority of droppable topics (images): below reliable_priority so poses and IMU go first."""
    reliable_priority: PriorityName = "data"
    """Zenoh priority of reliable topics (IMU, odometry, poses, TF, camera info, health)."""
    max_queued_image_bytes: int = 64 * 1024 * 1024
    """Image bytes waiting for the network beyond which new images skip the stream (counted; backfill has them)."""
    max_queued_reliable_messages: int = 100_000
    """Reliable messages waiting for the network beyond which they skip the stream too (counted; backfill has them)."""
    drain_timeout_s: float = 5.0
    """When the recording closes, wait at most this long (seconds) for the queue to go out before the end is announced."""
    connect_retry_s: float = 2.0
    """Seconds between attempts to open the Zenoh session while it cannot be opened (client mode, router down)."""
    backfill: BackfillConfig = field(default_factory=BackfillConfig)
    """What the agent keeps in memory for backfill and how long it keeps serving after the recording."""
    key_file: str = ""
    """The robot's stream key (shared/stream.py `load_stream_key`): every message and the end are
    tagged with it, and a backend holding the same key drops anything else. Empty: untagged, and
    any peer on the network can inject into the stream (the backend then only detects it)."""

    def __post_init__(self) -> None:
        for name in ("image_priority", "reliable_priority"):
            if getattr(self, name) not in PriorityName.__args__:  # type: ignore[attr-defined]
                raise ConfigError(f"StreamConfig.{name} must be one of {list(PriorityName.__args__)}, "  # type: ignore[attr-defined]
                                  f"got {getattr(self, name)!r}")
        for name in ("max_queued_image_bytes", "max_queued_reliable_messages"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"StreamConfig.{name} must be an integer >= 0, got {value!r}")
        for name in ("drain_timeout_s", "connect_retry_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"StreamConfig.{name} must be >= 0 seconds, got {getattr(self, name)!r}")


@dataclass
class StreamStats:
    """What the streamer has done so far (a snapshot)."""

    published: dict[str, int] = field(default_factory=dict)
    """Messages put on Zenoh per topic."""
    dropped: dict[str, int] = field(default_factory=dict)
    """Messages per topic that skipped the stream (queue full, no session, publish error); backfill has them."""
    queued_messages: int = 0
    """Messages waiting for the streamer thread."""
    queued_image_bytes: int = 0
    """CDR bytes of images waiting for the streamer thread."""
    connected: bool = False
    """True once the Zenoh session is open."""
    end_published: bool = False
    """True once the end of the capture was announced."""
    backfill: BackfillServerStats = field(default_factory=BackfillServerStats)
    """Backfill queries answered."""

    @property
    def published_total(self) -> int:
        return sum(self.published.values())

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


@dataclass(frozen=True)
class _Outgoing:
    seq: int
    topic: Topic
    cdr: bytes
    log_time_ns: int


class EdgeStreamer(RecorderListener):
    """Publishes the recorder's messages, serves backfill and holds the robot's liveliness token."""

    def __init__(self, robot: str, config: StreamConfig | None = None) -> None:
        self.robot = validate_robot_name(robot)
        self.config = config or StreamConfig()
        self.store = BackfillStore(self.config.backfill)
        self._key = load_stream_key(self.config.key_file) if self.config.key_file else None
        if self._key is None:
            log.warning("stream.key_file is not set: the stream of %s is not signed, so any peer on the network "
                        "can inject messages into it (see deploy/README.md)", self.robot)
        self._cond = threading.Condition()
        self._queue: deque[_Outgoing] = deque()
        self._queued_image_bytes = 0
        self._queued_reliable = 0
        self._published: dict[str, int] = {}
        self._dropped: dict[str, int] = {}
        self._end: Optional[CaptureEnd] = None
        self._end_published = False
        self._stopping = False
        self._session = None
        self._publishers: dict[str, object] = {}
        self._token = None
        self._server: Optional[BackfillServer] = None
        self._backfill_stats = BackfillServerStats()
        self._thread: Optional[threading.Thread] = None
        self._closed_at: Optional[float] = None

    # lifecycle --------------------------------------------------------------------------
    def attach(self, recorder: McapRecorder) -> EdgeStreamer:
        """Listen to `recorder` (before its first write)."""
        recorder.add_listener(self)
        return self

    def start(self) -> EdgeStreamer:
        """Open the session (or keep retrying in the background) and start the streamer thread."""
        if self._thread is not None:
            raise RuntimeError("the streamer is already started")
        try:
            self._open()
        except ValueError:
            raise  # an invalid setting: say so now, not in a log line later
        except Exception as error:  # zenoh.ZError: router unreachable, port taken
            log.warning("Zenoh session for %s could not be opened (%s); recording goes on, retrying every %.1f s",
                        self.robot, error, self.config.connect_retry_s)
        self._thread = threading.Thread(target=self._run, name=f"zenoh streamer {self.robot}", daemon=True)
        self._thread.start()
        return self

    def finish(self, linger_s: float | None = None) -> StreamStats:
        """After the recording closed: send what is queued (at most drain_timeout_s), announce the
        end, serve backfill until `linger` seconds after the close (queries do not extend it), then
        close. Returns the final stats."""
        linger = self.config.backfill.linger_s if linger_s is None else linger_s
        called = time.monotonic()
        deadline = called + self.config.drain_timeout_s
        with self._cond:
            while self._thread is not None and self._thread.is_alive() and (self._queue or (self._end and not self._end_published)):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    log.warning("stream queue not drained after %.1f s (%d messages left); backfill has them",
                                self.config.drain_timeout_s, len(self._queue))
                    break
                self._cond.wait(remaining)
        closed_at = self._closed_at if self._closed_at is not None else called
        remaining = closed_at + linger - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        self.close()
        return self.stats()

    def close(self) -> None:
        """Stop at once: withdraw the token and the queryables, close the session. Idempotent."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=30.0)
        if self._server is not None:
            self._server.close(timeout_s=max(1.0, self.config.drain_timeout_s))
            self._server = None
        for entity in [self._token, *self._publishers.values()]:
            try:
                entity.undeclare()  # type: ignore[union-attr]
            except Exception:
                pass
        self._token = None
        self._publishers = {}
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> EdgeStreamer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # recorder side (writer thread: must return at once) ---------------------------------
    def on_message(self, seq: int, topic: Topic, cdr: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        self.store.on_message(seq, topic, cdr, log_time_ns, publish_time_ns)
        with self._cond:
            if topic.droppable:
                if self._queued_image_bytes + len(cdr) > self.config.max_queued_image_bytes:
                    self._dropped[topic.name] = self._dropped.get(topic.name, 0) + 1
                    return
                self._queued_image_bytes += len(cdr)
            else:
                if self._queued_reliable >= self.config.max_queued_reliable_messages:
                    self._dropped[topic.name] = self._dropped.get(topic.name, 0) + 1
                    return
                self._queued_reliable += 1
            self._queue.append(_Outgoing(seq, topic, cdr, log_time_ns))
            self._cond.notify_all()

    def on_flushed(self, path: Path, start_offset: int, end_offset: int, messages_on_disk: int, finished: bool) -> None:
        self.store.on_flushed(path, start_offset, end_offset, messages_on_disk, finished)

    def on_closed(self, message_count: int) -> None:
        self.store.on_closed(message_count)
        with self._cond:
            self._end = self.store.capture_end
            self._closed_at = time.monotonic()
            self._cond.notify_all()

    # state --------------------------------------------------------------------------------
    def stats(self) -> StreamStats:
        with self._cond:
            return StreamStats(
                published=dict(self._published), dropped=dict(self._dropped), queued_messages=len(self._queue),
                queued_image_bytes=self._queued_image_bytes, connected=self._session is not None,
                end_published=self._end_published,
                backfill=BackfillServerStats(**vars(self._backfill_stats)),
            )

    def publisher(self, topic: Topic):
        """The Zenoh publisher of `topic` (declared on first use); None while no session is open."""
        if self._session is None:
            return None
        publisher = self._publishers.get(topic.name)
        if publisher is None:
            import zenoh

            droppable = topic.droppable
            publisher = self._session.declare_publisher(
                zenoh_key(self.robot, topic),
                congestion_control=zenoh.CongestionControl.DROP if droppable else zenoh.CongestionControl.BLOCK,
                priority=getattr(zenoh.Priority, (self.config.image_priority if droppable else self.config.reliable_priority).upper()),
                reliability=zenoh.Reliability.BEST_EFFORT if droppable else zenoh.Reliability.RELIABLE,
            )
            self._publishers[topic.name] = publisher
        return publisher

    # streamer thread ----------------------------------------------------------------------
    def _open(self) -> None:
        session = open_session(self.config.zenoh)
        try:
            self._token = session.liveliness().declare_token(liveliness_key(self.robot))
            self._server = BackfillServer(session, self.robot, self.store, self._key)
            self._backfill_stats = self._server.stats
        except Exception:
            session.close()
            raise
        self._session = session
        for topic in ALL_TOPICS:
            self.publisher(topic)
        log.info("streaming %s on Zenoh (%s mode)", self.robot, self.config.zenoh.mode)

    def _run(self) -> None:
        next_attempt = time.monotonic() + self.config.connect_retry_s
        while True:
            with self._cond:
                while not self._stopping and not self._queue and not (self._end and not self._end_published):
                    self._cond.wait(0.5 if self._session is None else None)
                    if self._session is None and time.monotonic() >= next_attempt:
                        break
                if self._stopping:
                    return
                item = self._queue.popleft() if self._queue else None
                if item is not None:
                    if item.topic.droppable:
                        self._queued_image_bytes -= len(item.cdr)
                    else:
                        self._queued_reliable -= 1
                self._cond.notify_all()
            if self._session is None and time.monotonic() >= next_attempt:
                next_attempt = time.monotonic() + self.config.connect_retry_s
                try:
                    self._open()
                except Exception as error:
                    log.debug("Zenoh session still unavailable: %s", error)
            if item is not None:
                self._publish(item)
            elif self._end is not None and not self._end_published:
                self._announce_end()

    def _publish(self, item: _Outgoing) -> None:
        publisher = self.publisher(item.topic)
        try:
            if publisher is None:
                raise ConnectionError("no Zenoh session")
            attachment = StreamAttachment.signed(self._key, self.store.capture_id, item.seq, item.log_time_ns,
                                                 item.topic.name, item.cdr)
            publisher.put(item.cdr, attachment=attachment.to_bytes())  # type: ignore[attr-defined]
        except Exception as error:
            with self._cond:
                self._dropped[item.topic.name] = self._dropped.get(item.topic.name, 0) + 1
            if publisher is not None:
                log.warning("publishing %s seq %d failed: %s", item.topic.name, item.seq, error)
            return
        with self._cond:
            self._published[item.topic.name] = self._published.get(item.topic.name, 0) + 1

    def _announce_end(self) -> None:
        assert self._end is not None
        if self._session is not None:
            import zenoh

            try:
                self._session.put(end_of_capture_key(self.robot), self._end.to_bytes(self._key),
                                  congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.DATA)
            except Exception as error:  # the backend can still ask the end queryable
                log.warning("announcing the end of the capture failed: %s", error)
        else:
            log.warning("no Zenoh session: the end of the capture (%d messages) is not announced", self._end.message_count)
        with self._cond:
            self._end_published = True
            self._cond.notify_all()

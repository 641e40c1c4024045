"""The capture recorder: ROS 2 CDR messages into a rosbag2 directory of chunked MCAP files.

A capture is a directory that `rosbags`, `ros2 bag play` and `ros2 bag info` open::

    <name>/metadata.yaml      rosbag2 metadata (format version 5: Humble, read by Iron/Jazzy and rosbags)
    <name>/<name>_0.mcap      each file is a complete MCAP on its own (Foxglove, Rerun's loader)
    <name>/<name>_1.mcap      ... the next file after a size or duration split

Each file has profile "ros2", one schema per message type (encoding "ros2msg", the text of
`shared.messages.message_definition`) and one channel per topic (message encoding "cdr",
channel metadata "offered_qos_profiles" in the rosbag2 Humble form: reliable for reliable
topics, best effort for droppable images, transient local for /tf_static).

Times. `log_time` is the host receive time and `publish_time` the capture stamp (the sensor's
stamp, also in the message header). rosbag2 plays and orders by receive time, which is what it
calls the recording time, so `ros2 bag play` reproduces the stream as the agent saw it (with
its real latency and jitter); the capture stamp stays available to tools that want sensor time,
and to `capture_info`, which measures gaps and pose coverage on header stamps. Sequence
numbers count per topic across files, so a gap in them is a dropped message.

Durability. A chunk reaches the operating system as soon as it is closed (a SIGKILL loses at
most the chunk being filled); every `fsync_interval_s` the open chunk is closed and the file
fsynced, so a power cut loses at most that much time. `recover` rebuilds a file whose footer
never got written.

Disk space (shared/capture/disk_watch.py). Below a low-water mark images are paused while IMU,
odometry, poses and TF are still recorded (metadata.yaml records the pause as it starts, at each
sync while it lasts and when it ends, so a crash keeps it for `recover`); below a hard floor
recording stops with the file finished and metadata.yaml written (`stopped_reason` says why;
write() returns False). If the disk fills anyway (ENOSPC, EDQUOT: a burst, another process),
write() does not raise: the chunk being written is lost, the file is cut back to its last whole
chunk and finished there (shared/capture/seal.py; if even that does not fit it is left
for `recover`), metadata.yaml is written if it fits, and recording stops.

Listeners. `add_listener` registers a `RecorderListener` (the Zenoh streamer, the backfill
store) told about every message the moment it is written, in write order, with its capture
sequence number (messages written before it in this capture, across split files: the `seq`
of shared/stream.py), and about every byte range that reaches the operating system. They run
inside write(), so they must return at once (hand work to their own threads); an exception in
one is logged and never stops the recording.
"""

from __future__ import annotations

import errno
import logging
import os
import threading
import time
from pathlib import Path
from typing import BinaryIO, Mapping

from mcap.records import Channel, Schema
from mcap.writer import Writer

from shared.messages import MESSAGE_ENCODING, SCHEMA_ENCODING, message_definition
from shared.timeutil import NS_PER_SECOND, format_stamp, wall_clock_ns
from shared.capture.disk_watch import PAUSES_KEY, STOPPED_KEY, DiskEvent, DiskWatch, ImagePause, pauses_to_custom_data
from shared.capture.layout import capture_file_name
from shared.capture.metadata import FileRecord, TopicRecord, offered_qos_profiles, write_capture_metadata
from shared.capture.recorder_types import COMPRESSION, RecorderConfig, RecorderListener, RecorderStats
from shared.capture.recorder_types import Compression, RecorderClosedError  # noqa: F401 (re-exported)
from shared.capture.seal import seal_in_place
from shared.interrupts import uninterrupted
from shared.topics import Topic

log = logging.getLogger(__name__)

PROFILE = "ros2"
"""MCAP header profile: ROS 2 messages with CDR encoding."""
LIBRARY = "rag3dsg edge_agent McapRecorder"
"""Written into each file's MCAP header, after the mcap library's own identifier."""
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
"""OSError numbers that mean the disk (or the quota) is full: the recorder stops instead of raising."""
_MESSAGE_OVERHEAD = 31 + 16  # a Message record's fixed fields, and its message index entry


class McapRecorder:
    """Writes one capture; see the module docstring. Use from one writer thread.

    close() may also come from the main thread's signal handler; if the signal interrupts a
    write() in that same thread, the close happens as soon as that write returns. A handler that
    raises KeyboardInterrupt instead (Ctrl-C) is held until write(), sync() or close() returns,
    when it is shared.interrupts' handler, as the commands install it.
    """

    def __init__(self, config: RecorderConfig | None = None) -> None:
        self.config = config or RecorderConfig()
        name = self.config.capture_name or f"capture_{format_stamp(wall_clock_ns())[:19].replace('-', '').replace(':', '')}"
        self.name = name
        self.capture_dir = Path(self.config.output_dir) / name
        if self.capture_dir.exists() and any(self.capture_dir.iterdir()):
            raise FileExistsError(f"capture directory {self.capture_dir} already exists and is not empty; choose another capture_name")
        self.capture_dir.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._writing_thread: int | None = None
        self._close_requested = False
        self._closed = False
        self._topics: dict[str, TopicRecord] = {}
        self._closed_files: list[FileRecord] = []
        self._sequence: dict[str, int] = {}
        self._skipped: dict[str, int] = {}
        self._closed_chunk_messages = 0
        self._messages_written = 0
        self._listeners: list[RecorderListener] = []
        self._annotations: dict[str, str] = {}
        self._listener_errors = 0
        self._closed_bytes = 0
        config = self.config
        self._disk = DiskWatch(self.capture_dir, config.min_free_disk_bytes, config.resume_free_disk_bytes,
                               config.hard_floor_free_disk_bytes, config.disk_check_interval_s)
        self._stopped = ""
        self._skipped_after_stop: dict[str, int] = {}
        self._pending_bytes = 0  # added to the open chunk, not yet handed to the OS
        # the open file
        self._file: BinaryIO | None = None
        self._writer: Writer | None = None
        self._current: FileRecord | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._records: list[Schema | Channel] = []  # the open file's schemas and channels, to seal it
        self._file_topic_counts: dict[str, int] = {}
        self._chunks_in_file = 0
        self._flushed_position = 0
        self._last_sync = time.monotonic()

    # public -----------------------------------------------------------------------------
    def write(self, topic: Topic, cdr: bytes, log_time_ns: int, publish_time_ns: int) -> bool:
        """Record one message; False when it was skipped (droppable topic, disk nearly full)."""
        if not isinstance(topic, Topic):
            raise TypeError(f"topic must be a shared.topics.Topic, got {type(topic).__name__}")
        for what, value in (("log_time_ns", log_time_ns), ("publish_time_ns", publish_time_ns)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{what} must be a non-negative integer of nanoseconds, got {value!r}")
        # A Ctrl-C or SIGTERM that arrives mid-write is raised after it (shared/interrupts.py): raised
        # inside the mcap writer it would tear the open chunk, and the close after it would lose the chunk.
        with uninterrupted, self._lock:
            if self._closed:
                raise RecorderClosedError(f"capture {self.capture_dir} is closed; cannot write {topic.name}")
            self._writing_thread = threading.get_ident()
            try:
                return bool(self._unless_disk_full(self._write_locked, topic, bytes(cdr), log_time_ns, publish_time_ns))
            finally:
                self._writing_thread = None
                if self._close_requested:
                    self._close_locked()

    def add_listener(self, listener: RecorderListener) -> None:
        """Tell `listener` about every message written from now on (add listeners before the first write)."""
        if not isinstance(listener, RecorderListener):
            raise TypeError(f"listener must be a RecorderListener, got {type(listener).__name__}")
        with self._lock:
            if self._messages_written:
                raise RuntimeError(f"add listeners before the first write: {self._messages_written} messages already "
                                   "written, and a listener must see the capture from seq 0")
            self._listeners.append(listener)

    def annotate(self, custom_data: Mapping[str, str]) -> None:
        """Entries for metadata.yaml's custom_data, written now and with every later metadata.yaml:
        what the capture's writer knows about it that its messages do not say
        (shared/capture/provenance.py). The disk watch's own keys are refused."""
        reserved = set(custom_data) & {PAUSES_KEY, STOPPED_KEY}
        if reserved:
            raise ValueError(f"custom_data keys {sorted(reserved)} are the recorder's own")
        with uninterrupted, self._lock:
            if self._closed:
                raise RecorderClosedError(f"capture {self.capture_dir} is closed; annotate it before close()")
            self._annotations.update({str(k): str(v) for k, v in custom_data.items()})
            self._write_metadata(with_open_file=self._current is not None)  # on disk now: a crash keeps it

    def sync(self) -> None:
        """Close the open chunk and fsync now (the writer calls this itself every fsync_interval_s)."""
        with uninterrupted, self._lock:
            if self._writer is not None:
                self._unless_disk_full(self._sync_locked)

    def close(self) -> None:
        """Finish the open file and write metadata.yaml. Idempotent."""
        if self._writing_thread == threading.get_ident():
            self._close_requested = True  # a signal handler interrupted our own write(): finish after it
            return
        with uninterrupted, self._lock:
            self._close_locked()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def stopped_reason(self) -> str:
        """Why recording stopped before close() ('' while recording): see the module docstring."""
        return self._stopped

    def stats(self) -> RecorderStats:
        with self._lock:
            files = [self.capture_dir / f.path for f in self._closed_files]
            open_bytes = 0
            if self._current is not None and self._file is not None:
                files.append(self.capture_dir / self._current.path)
                open_bytes = self._flushed_position
            return RecorderStats(
                capture_dir=self.capture_dir, bytes_written=self._closed_bytes + open_bytes,
                messages_per_topic={name: t.message_count for name, t in self._topics.items()},
                messages_in_closed_chunks=self._closed_chunk_messages, skipped_low_disk=dict(self._skipped),
                disk_low=self._disk.low, free_disk_bytes=self._disk.free_bytes, files=files,
                image_pauses=[ImagePause(p.start_ns, p.end_ns, p.free_bytes, dict(p.skipped)) for p in self._disk.pauses],
                stopped_reason=self._stopped, skipped_after_stop=dict(self._skipped_after_stop),
            )

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # internals --------------------------------------------------------------------------
    def _write_locked(self, topic: Topic, cdr: bytes, log_time_ns: int, publish_time_ns: int) -> bool:
        if not self._stopped:
            reserve = self._pending_bytes + 4096 + 256 * self._chunks_in_file  # the open chunk, then the summary
            event = self._disk.check(time.monotonic(), log_time_ns, reserve)
            if event is DiskEvent.FLOOR:
                self._stop(f"free disk {self._disk.free_bytes / 1e6:.2f} MB fell below the hard floor "
                           f"{self.config.hard_floor_free_disk_bytes / 1e6:.2f} MB at log time {format_stamp(log_time_ns)}")
            elif event is not DiskEvent.NONE:  # a pause is on disk as soon as it starts or ends (recover keeps it)
                self._write_metadata(with_open_file=True)
        if self._stopped:
            self._skipped_after_stop[topic.name] = self._skipped_after_stop.get(topic.name, 0) + 1
            return False
        if topic.droppable and self._disk.low:
            self._skipped[topic.name] = self._skipped.get(topic.name, 0) + 1
            self._disk.skip(topic.name)
            return False
        current = self._current
        if (current is not None and self.config.split_duration_s > 0 and current.message_count
                and log_time_ns - current.start_ns >= self.config.split_duration_s * NS_PER_SECOND):
            self._finish_file()
        if self._writer is None:
            self._open_file()
        channel_id = self._channels.get(topic.name)
        if channel_id is None:
            channel_id = self._register(topic)
            if self._file is not None and self._file.tell() != self._flushed_position:
                self._chunk_closed()  # registering closed a chunk that holds only earlier messages
        sequence = self._sequence.get(topic.name, 0)
        self._sequence[topic.name] = sequence + 1
        assert self._writer is not None and self._file is not None and self._current is not None
        self._writer.add_message(channel_id, log_time=log_time_ns, data=cdr, publish_time=publish_time_ns, sequence=sequence)
        self._current.add(topic.name, log_time_ns)
        self._file_topic_counts[topic.name] = self._file_topic_counts.get(topic.name, 0) + 1
        self._pending_bytes += len(cdr) + _MESSAGE_OVERHEAD
        seq = self._messages_written
        self._messages_written += 1
        if self._listeners:
            self._notify("on_message", seq, topic, cdr, log_time_ns, publish_time_ns)
        self._topics[topic.name].message_count += 1
        if self._file.tell() != self._flushed_position:
            self._chunk_closed()  # add_message closed a chunk: hand it to the OS now (survives SIGKILL)
        if time.monotonic() - self._last_sync >= self.config.fsync_interval_s:
            self._sync_locked()
        if self.config.split_size_bytes and self._file.tell() >= self.config.split_size_bytes:
            self._finish_file()
        return True

    def _register(self, topic: Topic) -> int:
        known = self._topics.get(topic.name)
        if known is not None and known.msgtype != topic.msgtype:
            raise ValueError(f"topic {topic.name} was first recorded as {known.msgtype}, now written as {topic.msgtype}")
        if known is None:
            self._topics[topic.name] = TopicRecord(topic.name, topic.msgtype, offered_qos_profiles(topic))
        assert self._writer is not None
        schema_id = self._schemas.get(topic.msgtype)
        if schema_id is None:
            definition = message_definition(topic.msgtype).encode()
            schema_id = self._writer.register_schema(name=topic.msgtype, encoding=SCHEMA_ENCODING, data=definition)
            self._schemas[topic.msgtype] = schema_id
            self._records.append(Schema(schema_id, definition, SCHEMA_ENCODING, topic.msgtype))
        metadata = {"offered_qos_profiles": self._topics[topic.name].offered_qos_profiles}
        channel_id = self._writer.register_channel(
            topic=topic.name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id, metadata=metadata)
        self._channels[topic.name] = channel_id
        self._records.append(Channel(channel_id, topic.name, MESSAGE_ENCODING, metadata, schema_id))
        self._pending_bytes += len(topic.name) + len(metadata["offered_qos_profiles"]) + 64
        return channel_id

    def _open_file(self) -> None:
        index = len(self._closed_files)
        path = self.capture_dir / capture_file_name(self.name, index)
        if path.exists():
            raise FileExistsError(f"{path} already exists; refusing to overwrite a capture file")
        self._file = open(path, "xb")
        self._writer = Writer(self._file, chunk_size=self.config.chunk_size_bytes,
                              compression=COMPRESSION[self.config.compression])
        self._writer.start(profile=PROFILE, library=f"{LIBRARY}; mcap-python")
        self._current = FileRecord(path.name)
        self._channels = {}
        self._schemas = {}
        self._records = []
        self._file_topic_counts = {}
        self._chunks_in_file = 0
        self._pending_bytes = 0
        self._file.flush()
        self._flushed_position = self._file.tell()
        self._last_sync = time.monotonic()
        # metadata.yaml lists every file that exists, the open one too, so that after a crash readers
        # find the file being written (and whatever annotate() recorded) without a recover first.
        self._write_metadata(with_open_file=True)
        log.info("recording to %s", path)

    def _chunk_closed(self) -> None:
        assert self._file is not None and self._current is not None
        self._file.flush()
        start, self._flushed_position = self._flushed_position, self._file.tell()
        self._pending_bytes = 0
        self._chunks_in_file += 1
        self._closed_chunk_messages = self._messages_before_current() + self._current.message_count
        if self._listeners and self._flushed_position != start:
            self._notify("on_flushed", self.capture_dir / self._current.path, start, self._flushed_position,
                         self._closed_chunk_messages, False)

    def _notify(self, method: str, *args: object) -> None:
        for listener in self._listeners:
            try:
                getattr(listener, method)(*args)
            except Exception:  # a listener's bug must never cost a recorded message
                self._listener_errors += 1
                if self._listener_errors <= 10 or self._listener_errors % 1000 == 0:
                    log.exception("recorder listener %s.%s failed (%d failures so far); recording goes on",
                                  type(listener).__name__, method, self._listener_errors)

    def _messages_before_current(self) -> int:
        return sum(f.message_count for f in self._closed_files)

    def _sync_locked(self) -> None:
        assert self._writer is not None and self._file is not None
        self._writer.flush()  # closes the chunk in progress
        self._chunk_closed()
        os.fsync(self._file.fileno())
        self._last_sync = time.monotonic()
        if self._disk.low:  # the pause's counts so far, as durable as the messages
            self._write_metadata(with_open_file=True)

    def _finish_file(self) -> None:
        writer, stream, current = self._writer, self._file, self._current
        if writer is None or stream is None or current is None:
            return
        try:
            writer.finish()
            stream.flush()
            os.fsync(stream.fileno())
        except BaseException as error:
            if not (isinstance(error, OSError) and error.errno in DISK_FULL_ERRNOS):  # a full disk: sealed by the caller
                self._writer = self._file = self._current = None
                stream.close()
            raise
        self._writer = self._file = self._current = None
        stream.close()
        current.size_bytes = (self.capture_dir / current.path).stat().st_size
        self._closed_files.append(current)
        self._closed_bytes += current.size_bytes
        self._closed_chunk_messages = self._messages_before_current()
        start, self._flushed_position = self._flushed_position, 0
        if self._listeners:
            self._notify("on_flushed", self.capture_dir / current.path, start, current.size_bytes,
                         self._closed_chunk_messages, True)
        self._write_metadata()
        log.info("finished %s: %d messages, %d bytes", current.path, current.message_count, current.size_bytes)

    def _write_metadata(self, with_open_file: bool = False) -> None:
        custom = {**self._annotations, **pauses_to_custom_data(self._disk.pauses, self._stopped)}
        files = list(self._closed_files)
        if with_open_file:  # the file being written (or the one this write opens) is part of the capture
            files.append(self._current or FileRecord(capture_file_name(self.name, len(self._closed_files))))
        try:
            write_capture_metadata(self.capture_dir, files, list(self._topics.values()), custom)
        except OSError as error:
            if error.errno not in DISK_FULL_ERRNOS:
                raise
            log.error("%s/metadata.yaml could not be written (%s); `edge-agent recover %s --out DIR` rebuilds it",
                      self.capture_dir, error.strerror, self.capture_dir)

    def _close_locked(self) -> None:
        self._close_requested = False
        if self._closed:
            return
        self._closed = True
        self._unless_disk_full(self._finish_file)
        self._write_metadata()
        if self._listeners:
            self._notify("on_closed", self._messages_written)

    def _unless_disk_full(self, action, *args):
        """action(*args); a full disk stops the recording (see the module docstring) and gives None."""
        try:
            return action(*args)
        except OSError as error:
            if error.errno not in DISK_FULL_ERRNOS:
                raise
            self._stop_after_write_error(error)
            return None

    def _stop(self, reason: str) -> None:
        """Stop recording cleanly: finish the file (footer) and write metadata.yaml."""
        self._stopped = reason
        log.error("recording stopped: %s; %s is finished and nothing more is recorded", reason, self.capture_dir)
        self._unless_disk_full(self._finish_file)
        self._write_metadata()

    def _stop_after_write_error(self, error: OSError) -> None:
        """The disk filled while writing: keep the whole chunks on disk, finish the file there, stop."""
        stream, current, end = self._file, self._current, self._flushed_position
        self._writer = self._file = self._current = None
        self._stopped = self._stopped or f"the disk filled ({error.strerror}) while writing {self.capture_dir}"
        what = "nothing was open"
        if stream is not None and current is not None:
            try:
                stream.close()  # what its buffer still holds cannot be written; the file is cut back anyway
            except OSError:
                pass
            what = self._seal(self.capture_dir / current.path, current, end)
        log.error("recording stopped: %s; %s", self._stopped, what)
        self._write_metadata()

    def _seal(self, path: Path, current: FileRecord, end: int) -> str:
        """Finish `path` at `end`, its last whole chunk (seal.py); says what became of it."""
        lost = self._messages_before_current() + current.message_count - self._closed_chunk_messages
        if end == 0:  # not even its header reached the disk
            path.unlink(missing_ok=True)
            return f"{path} held nothing and was removed"
        try:
            channels = [r for r in self._records if isinstance(r, Channel)]
            statistics = seal_in_place(path, end, [r for r in self._records if isinstance(r, Schema)], channels)
        except (OSError, ValueError) as problem:
            return (f"the {lost} messages of the chunk being written are lost and {path} holds whole chunks without a "
                    f"footer ({problem}): run `edge-agent recover {path} --out DIR` on a disk with room")
        for channel in channels:  # per-topic counts: what is on disk
            self._topics[channel.topic].message_count -= (self._file_topic_counts.get(channel.topic, 0)
                                                          - statistics.channel_message_counts.get(channel.id, 0))
        current.message_count = statistics.message_count
        current.start_ns, current.end_ns = statistics.message_start_time, statistics.message_end_time
        current.size_bytes = path.stat().st_size
        self._closed_files.append(current)
        self._closed_bytes += current.size_bytes
        self._closed_chunk_messages, self._flushed_position = self._messages_before_current(), 0
        if self._listeners:
            self._notify("on_flushed", path, end, current.size_bytes, self._closed_chunk_messages, True)
        return (f"the {lost} messages of the chunk being written are lost; {path} is finished with its footer and "
                f"the {statistics.message_count} messages before them")

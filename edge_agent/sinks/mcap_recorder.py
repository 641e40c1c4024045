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
never got written. When free disk falls below the low-water mark, droppable topics (images)
are skipped and counted while IMU, odometry, poses and TF keep being recorded.

Listeners. `add_listener` registers a `RecorderListener` (the Zenoh streamer, the backfill
store) told about every message the moment it is written, in write order, with its capture
sequence number (messages written before it in this capture, across split files: the `seq`
of shared/stream.py), and about every byte range that reaches the operating system. They run
inside write(), so they must return at once (hand work to their own threads); an exception in
one is logged and never stops the recording.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, BinaryIO, Literal

import tyro
from mcap.writer import CompressionType, Writer

from shared.messages import MESSAGE_ENCODING, SCHEMA_ENCODING, message_definition
from shared.timeutil import NS_PER_SECOND, format_stamp, wall_clock_ns
from edge_agent.sinks.rosbag2_metadata import (
    FileRecord,
    TopicRecord,
    capture_file_name,
    offered_qos_profiles,
    write_capture_metadata,
)
from shared.topics import Topic

log = logging.getLogger(__name__)

Compression = Literal["none", "lz4", "zstd"]
_COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
_CAPTURE_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
PROFILE = "ros2"
"""MCAP header profile: ROS 2 messages with CDR encoding."""
LIBRARY = "rag3dsg edge_agent McapRecorder"
"""Written into each file's MCAP header, after the mcap library's own identifier."""


@dataclass
class RecorderConfig:
    """Where and how a capture is written.

    Chunk compression was chosen by measurement (`python -m benchmarks.mcap_compression`: 300
    RGB-D pairs of 640x480 16UC1 depth from the synthetic office, D435 noise model, plus 70 kB
    JPEG colour, 4 MiB chunks; AMD EPYC, 2 cores; CPU from time.process_time). CPU per pair
    and bytes per pair: none 0.71 ms / 685 kB, lz4 1.58 ms / 669 kB, zstd 6.19 ms / 494 kB.
    For comparison, PNG-encoding the depth image costs 11.8 ms (406 kB) and JPEG colour 2.0 ms.
    At 30 Hz zstd alone would take 0.19 of a core of the agent's 0.3-core budget on a 2-core
    machine and lz4 saves only 2 % (sensor noise defeats it), while uncompressed costs 0.02 of
    a core for about 21 MB/s (74 GB per hour). Default: "none". Choose "zstd" only where disk
    space or write bandwidth, not CPU, is the tighter limit.
    """

    output_dir: Annotated[Path, tyro.conf.arg(aliases=["--out"])] = Path("captures")
    """Folder that receives the capture directory (created if missing)."""
    capture_name: str = ""
    """Name of the capture directory and stem of its files; "" = 'capture_<UTC time>' when opened."""
    chunk_size_bytes: int = 4 * 1024 * 1024
    """Uncompressed bytes collected before a chunk is closed (a SIGKILL loses at most one chunk)."""
    compression: Compression = "none"
    """Chunk compression: 'none', 'lz4' or 'zstd' (see the class docstring for the measurement)."""
    split_size_bytes: int = 2 * 1024**3
    """Start the next file once the current one holds this many bytes; 0 = never split by size."""
    split_duration_s: float = 0.0
    """Start the next file once the current one spans this many seconds of log time; 0 = never."""
    fsync_interval_s: float = 1.0
    """Close the open chunk and fsync at least this often (seconds): the most a power cut loses."""
    min_free_disk_bytes: int = 1024**3
    """Low-water mark of free disk: below it droppable topics (images) are skipped, the rest kept."""
    resume_free_disk_bytes: int = 2 * 1024**3
    """Free disk above which images are recorded again after a low-disk pause (hysteresis)."""
    disk_check_interval_s: float = 1.0
    """How often free disk space is measured (seconds)."""

    def validate(self) -> None:
        if self.compression not in _COMPRESSION:
            raise ValueError(f"RecorderConfig.compression must be one of {sorted(_COMPRESSION)}, got {self.compression!r}")
        if self.capture_name and not _CAPTURE_NAME.match(self.capture_name):
            raise ValueError(f"RecorderConfig.capture_name may hold only letters, digits, '_', '.', '-', got {self.capture_name!r}")
        for name in ("chunk_size_bytes", "split_size_bytes", "min_free_disk_bytes", "resume_free_disk_bytes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"RecorderConfig.{name} must be an integer >= 0, got {value!r}")
        for name in ("split_duration_s", "fsync_interval_s", "disk_check_interval_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"RecorderConfig.{name} must be >= 0 seconds, got {getattr(self, name)!r}")
        if self.resume_free_disk_bytes < self.min_free_disk_bytes:
            raise ValueError(f"RecorderConfig.resume_free_disk_bytes ({self.resume_free_disk_bytes}) must be >= "
                             f"min_free_disk_bytes ({self.min_free_disk_bytes})")


@dataclass
class RecorderStats:
    """What the recorder has written so far (a snapshot)."""

    capture_dir: Path
    """The capture directory."""
    bytes_written: int = 0
    """Bytes in all files, including the open chunk's part already written (not its buffer)."""
    messages_per_topic: dict[str, int] = field(default_factory=dict)
    """Messages recorded per topic name."""
    messages_in_closed_chunks: int = 0
    """Messages (all topics) whose chunk has been handed to the operating system."""
    skipped_low_disk: dict[str, int] = field(default_factory=dict)
    """Droppable messages not recorded because free disk was below the low-water mark."""
    disk_low: bool = False
    """True while images are paused for lack of disk space."""
    free_disk_bytes: int = -1
    """Free disk at the last check (-1 before the first)."""
    files: list[Path] = field(default_factory=list)
    """Every .mcap file of the capture so far, the open one last."""

    @property
    def message_count(self) -> int:
        return sum(self.messages_per_topic.values())


class RecorderClosedError(RuntimeError):
    """write() after close()."""


class RecorderListener:
    """Told what the recorder writes; every method runs in the writer thread and must return at once."""

    def on_message(self, seq: int, topic: Topic, cdr: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """A message was written; `seq` counts the capture's messages before it (0, 1, 2, ... across files)."""

    def on_flushed(self, path: Path, start_offset: int, end_offset: int, messages_on_disk: int, finished: bool) -> None:
        """Bytes [start_offset, end_offset) of `path` reached the operating system; together with the ranges
        before them they hold the capture's messages with seq < messages_on_disk. `finished`: the file is
        complete (footer written) and gets no more bytes."""

    def on_closed(self, message_count: int) -> None:
        """The capture is closed: its messages are seq 0 .. message_count - 1, all on disk."""


class McapRecorder:
    """Writes one capture; see the module docstring. Use from one writer thread.

    close() may also come from the main thread's signal handler; if the signal interrupts a
    write() in that same thread, the close happens as soon as that write returns.
    """

    def __init__(self, config: RecorderConfig | None = None) -> None:
        self.config = config or RecorderConfig()
        self.config.validate()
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
        self._listener_errors = 0
        self._closed_bytes = 0
        self._disk_low = False
        self._free_disk = -1
        self._next_disk_check = 0.0
        # the open file
        self._file: BinaryIO | None = None
        self._writer: Writer | None = None
        self._current: FileRecord | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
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
        with self._lock:
            if self._closed:
                raise RecorderClosedError(f"capture {self.capture_dir} is closed; cannot write {topic.name}")
            self._writing_thread = threading.get_ident()
            try:
                return self._write_locked(topic, bytes(cdr), log_time_ns, publish_time_ns)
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

    def sync(self) -> None:
        """Close the open chunk and fsync now (the writer calls this itself every fsync_interval_s)."""
        with self._lock:
            if self._writer is not None:
                self._sync_locked()

    def close(self) -> None:
        """Finish the open file and write metadata.yaml. Idempotent."""
        if self._writing_thread == threading.get_ident():
            self._close_requested = True  # a signal handler interrupted our own write(): finish after it
            return
        with self._lock:
            self._close_locked()

    @property
    def closed(self) -> bool:
        return self._closed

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
                disk_low=self._disk_low, free_disk_bytes=self._free_disk, files=files,
            )

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # internals --------------------------------------------------------------------------
    def _write_locked(self, topic: Topic, cdr: bytes, log_time_ns: int, publish_time_ns: int) -> bool:
        now = time.monotonic()
        if now >= self._next_disk_check:
            self._check_disk(now)
        if topic.droppable and self._disk_low:
            self._skipped[topic.name] = self._skipped.get(topic.name, 0) + 1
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
            schema_id = self._writer.register_schema(
                name=topic.msgtype, encoding=SCHEMA_ENCODING, data=message_definition(topic.msgtype).encode())
            self._schemas[topic.msgtype] = schema_id
        channel_id = self._writer.register_channel(
            topic=topic.name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata={"offered_qos_profiles": self._topics[topic.name].offered_qos_profiles})
        self._channels[topic.name] = channel_id
        return channel_id

    def _open_file(self) -> None:
        index = len(self._closed_files)
        path = self.capture_dir / capture_file_name(self.name, index)
        if path.exists():
            raise FileExistsError(f"{path} already exists; refusing to overwrite a capture file")
        self._file = open(path, "xb")
        self._writer = Writer(self._file, chunk_size=self.config.chunk_size_bytes,
                              compression=_COMPRESSION[self.config.compression])
        self._writer.start(profile=PROFILE, library=f"{LIBRARY}; mcap-python")
        self._current = FileRecord(path.name)
        self._channels = {}
        self._schemas = {}
        self._file.flush()
        self._flushed_position = self._file.tell()
        self._last_sync = time.monotonic()
        log.info("recording to %s", path)

    def _chunk_closed(self) -> None:
        assert self._file is not None and self._current is not None
        self._file.flush()
        start, self._flushed_position = self._flushed_position, self._file.tell()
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

    def _finish_file(self) -> None:
        writer, stream, current = self._writer, self._file, self._current
        if writer is None or stream is None or current is None:
            return
        self._writer = self._file = self._current = None
        try:
            writer.finish()
            stream.flush()
            os.fsync(stream.fileno())
        finally:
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

    def _write_metadata(self) -> None:
        write_capture_metadata(self.capture_dir, self._closed_files, list(self._topics.values()))

    def _close_locked(self) -> None:
        self._close_requested = False
        if self._closed:
            return
        self._closed = True
        self._finish_file()
        self._write_metadata()
        if self._listeners:
            self._notify("on_closed", self._messages_written)

    def _check_disk(self, now: float) -> None:
        self._next_disk_check = now + self.config.disk_check_interval_s
        try:
            self._free_disk = shutil.disk_usage(self.capture_dir).free
        except OSError as error:
            log.warning("could not measure free disk at %s: %s", self.capture_dir, error)
            return
        if not self._disk_low and self._free_disk < self.config.min_free_disk_bytes:
            self._disk_low = True
            log.error("free disk %d MB is below the low-water mark %d MB: images paused, IMU/odometry/poses still recorded",
                      self._free_disk // 10**6, self.config.min_free_disk_bytes // 10**6)
        elif self._disk_low and self._free_disk >= self.config.resume_free_disk_bytes:
            self._disk_low = False
            log.warning("free disk back to %d MB: recording images again", self._free_disk // 10**6)

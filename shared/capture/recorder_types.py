"""The recorder's configuration, its stats snapshot, its listener interface and its error
(shared/capture/recorder.py, which re-exports them, is the recorder)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro
from mcap.writer import CompressionType

from shared.capture.disk_watch import ImagePause
from shared.capture.layout import CAPTURE_NAME, CAPTURE_NAME_RULE
from shared.topics import Topic
from shared.errors import ConfigError

Compression = Literal["none", "lz4", "zstd"]
COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
"""mcap's compression for each RecorderConfig.compression value."""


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
    hard_floor_free_disk_bytes: int = 256 * 1024**2
    """Free disk below which recording stops (file finished with its footer, metadata.yaml written):
    below min_free_disk_bytes unless that is 0, and above what one disk_check_interval_s of writing takes."""
    disk_check_interval_s: float = 1.0
    """How often free disk space is measured (seconds)."""

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSION:
            raise ConfigError(f"RecorderConfig.compression must be one of {sorted(COMPRESSION)}, got {self.compression!r}")
        if self.capture_name and not CAPTURE_NAME.match(self.capture_name):
            raise ConfigError(f"RecorderConfig.capture_name {CAPTURE_NAME_RULE}, got {self.capture_name!r}")
        for name in ("chunk_size_bytes", "split_size_bytes", "min_free_disk_bytes", "resume_free_disk_bytes",
                     "hard_floor_free_disk_bytes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"RecorderConfig.{name} must be an integer >= 0, got {value!r}")
        for name in ("split_duration_s", "fsync_interval_s", "disk_check_interval_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"RecorderConfig.{name} must be >= 0 seconds, got {getattr(self, name)!r}")
        if self.resume_free_disk_bytes < self.min_free_disk_bytes:
            raise ConfigError(f"RecorderConfig.resume_free_disk_bytes ({self.resume_free_disk_bytes}) must be >= "
                              f"min_free_disk_bytes ({self.min_free_disk_bytes})")
        if self.min_free_disk_bytes and self.hard_floor_free_disk_bytes >= self.min_free_disk_bytes:
            raise ConfigError(f"RecorderConfig.hard_floor_free_disk_bytes ({self.hard_floor_free_disk_bytes}) must be "
                              f"below min_free_disk_bytes ({self.min_free_disk_bytes}): images pause before recording stops")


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
    """Free disk at the last check, less what the recorder still had to write (-1 before the first)."""
    image_pauses: list[ImagePause] = field(default_factory=list)
    """Every low-disk pause of images so far (log-time interval, skipped per topic)."""
    stopped_reason: str = ""
    """Why the recorder stopped recording before close() ('' while it records): the hard floor, a full disk."""
    skipped_after_stop: dict[str, int] = field(default_factory=dict)
    """Messages, per topic, handed to write() after the recorder stopped."""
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

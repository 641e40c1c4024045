"""The recorder's watch on free disk: images pause at a low-water mark, everything stops at a hard floor.

Free disk is measured (statvfs through shutil.disk_usage) every `disk_check_interval_s`, less
what the recorder still holds in memory and will write (the open chunk, an allowance for the
summary), so a large chunk about to be flushed counts as already written:

    free >= min_free_disk_bytes          everything is recorded
    free <  min_free_disk_bytes          images (droppable topics) are paused and counted; IMU,
                                         odometry, poses, TF and health are still recorded, until
    free >= resume_free_disk_bytes       images are recorded again (hysteresis), or
    free <  hard_floor_free_disk_bytes   the recorder stops: it finishes the file with its footer,
                                         writes metadata.yaml and records nothing more

Each pause is kept as an `ImagePause` (log-time interval and what it skipped) and written into
metadata.yaml's `custom_data` (rosbag2 keeps string values there and ignores keys it does not
know), so `edge-agent info` shows it and `recover` carries it over; so is the reason the
recording stopped early.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Mapping, Optional

from shared.timeutil import NS_PER_SECOND, format_stamp
from shared.topics import COLOR_IMAGE, DEPTH_IMAGE

log = logging.getLogger(__name__)

PAUSES_KEY = "rag3dsg.image_pauses"
"""metadata.yaml custom_data key: JSON list of the capture's image pauses (see ImagePause.to_dict)."""
STOPPED_KEY = "rag3dsg.recording_stopped"
"""metadata.yaml custom_data key: why the recorder stopped before it was closed ('' or absent: it did not)."""
_SHORT_NAMES = {COLOR_IMAGE.name: "color", DEPTH_IMAGE.name: "depth"}


@dataclass
class ImagePause:
    """An interval in which images were not recorded because free disk was low."""

    start_ns: int
    """Log time of the first message handled after free disk fell below the low-water mark."""
    end_ns: Optional[int] = None
    """Log time of the first message handled after free disk came back; None: paused until the end."""
    free_bytes: int = 0
    """Free disk (less what the recorder still had to write) when the pause began."""
    skipped: dict[str, int] = field(default_factory=dict)
    """Messages left out per topic during the pause."""

    def to_dict(self) -> dict:
        return {"start_ns": self.start_ns, "end_ns": self.end_ns, "free_bytes": self.free_bytes,
                "skipped": dict(sorted(self.skipped.items()))}

    @classmethod
    def from_dict(cls, item: Mapping) -> ImagePause:
        end = item.get("end_ns")
        skipped = item.get("skipped") or {}
        return cls(int(item["start_ns"]), None if end is None else int(end), int(item.get("free_bytes", 0)),
                   {str(k): int(v) for k, v in dict(skipped).items()})

    def describe(self) -> str:
        """'2023-..Z .. 2023-..Z (2.000 s; color 40, depth 40 skipped)' ('.. the end of the recording' if open)."""
        end = "the end of the recording" if self.end_ns is None else format_stamp(self.end_ns)
        length = "" if self.end_ns is None else f"{(self.end_ns - self.start_ns) / NS_PER_SECOND:.3f} s; "
        named = sorted((topic not in _SHORT_NAMES, _SHORT_NAMES.get(topic, topic), count)
                       for topic, count in self.skipped.items())
        skipped = ", ".join(f"{name} {count}" for _, name, count in named)
        return f"{format_stamp(self.start_ns)} .. {end} ({length}{skipped or 'nothing'} skipped)"


def pauses_to_custom_data(pauses: list[ImagePause], stopped: str) -> dict[str, str]:
    """The custom_data entries for metadata.yaml (none when nothing paused or stopped)."""
    custom: dict[str, str] = {}
    if pauses:
        custom[PAUSES_KEY] = json.dumps([p.to_dict() for p in pauses])
    if stopped:
        custom[STOPPED_KEY] = stopped
    return custom


def pauses_from_custom_data(custom: Mapping[str, str]) -> tuple[list[ImagePause], str]:
    """(pauses, stop reason) from metadata.yaml custom_data; a malformed entry is named in a warning and left out."""
    pauses: list[ImagePause] = []
    text = custom.get(PAUSES_KEY)
    if text:
        try:
            pauses = [ImagePause.from_dict(item) for item in json.loads(text)]
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            log.warning("metadata.yaml custom_data %s is not a list of pauses (%s); left out", PAUSES_KEY,
                        type(exc).__name__)
    stopped = custom.get(STOPPED_KEY, "")
    return pauses, stopped if isinstance(stopped, str) else str(stopped)


class DiskEvent(Enum):
    NONE = "none"
    PAUSED = "paused"
    RESUMED = "resumed"
    FLOOR = "floor"


class DiskWatch:
    """Applies the thresholds above; the recorder calls check() before each write (it measures at most
    every `interval_s`) and skip() for each image it leaves out."""

    def __init__(self, path: Path, min_free_bytes: int, resume_free_bytes: int, hard_floor_bytes: int,
                 interval_s: float) -> None:
        self.path = path
        self.min_free_bytes = min_free_bytes
        self.resume_free_bytes = resume_free_bytes
        self.hard_floor_bytes = hard_floor_bytes
        self.interval_s = interval_s
        self.free_bytes = -1
        """Free disk less the reserve at the last measurement (-1 before the first)."""
        self.pauses: list[ImagePause] = []
        self._next_check = 0.0

    @property
    def low(self) -> bool:
        """True while images are paused."""
        return bool(self.pauses) and self.pauses[-1].end_ns is None

    def check(self, now: float, log_time_ns: int, reserved_bytes: int) -> DiskEvent:
        """Measure (when due) and say what changed; `reserved_bytes` is what the recorder will still write."""
        if now < self._next_check or (not self.min_free_bytes and not self.hard_floor_bytes):
            return DiskEvent.NONE
        self._next_check = now + self.interval_s
        try:
            free = shutil.disk_usage(self.path).free - reserved_bytes
        except OSError as error:
            log.warning("could not measure free disk at %s: %s", self.path, error)
            return DiskEvent.NONE
        self.free_bytes = free
        if free < self.hard_floor_bytes:
            log.error("free disk %.2f MB (less %.2f MB the recorder still has to write) is below the hard floor %.2f MB: "
                      "recording stops", free / 1e6, reserved_bytes / 1e6, self.hard_floor_bytes / 1e6)
            return DiskEvent.FLOOR
        if not self.low and free < self.min_free_bytes:
            self.pauses.append(ImagePause(log_time_ns, None, free))
            log.error("free disk %.2f MB is below the low-water mark %.2f MB: images paused, IMU/odometry/poses still "
                      "recorded", free / 1e6, self.min_free_bytes / 1e6)
            return DiskEvent.PAUSED
        if self.low and free >= self.resume_free_bytes:
            self.pauses[-1].end_ns = log_time_ns
            log.warning("free disk back to %.2f MB: recording images again", free / 1e6)
            return DiskEvent.RESUMED
        return DiskEvent.NONE

    def skip(self, topic_name: str) -> None:
        """Count an image left out in the current pause."""
        skipped = self.pauses[-1].skipped
        skipped[topic_name] = skipped.get(topic_name, 0) + 1

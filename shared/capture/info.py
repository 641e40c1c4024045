"""What a capture holds: topics, counts, rates, gaps and camera-pose coverage (`edge-agent info`).

Rates and gaps are measured on log time (the host receive time the recorder writes, and what
every MCAP orders by), so a gap is time in which the agent recorded nothing on that topic.
Pose coverage compares header stamps: a colour frame counts as posed when a /camera/pose
message carries exactly its stamp, which is how the agent pairs them. The recorder's low-disk
pauses of images and an early stop are read from metadata.yaml's custom_data (a capture
directory; a lone .mcap file has no metadata.yaml to carry them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared import messages
from shared.capture.disk_watch import ImagePause, pauses_from_custom_data
from shared.capture.layout import capture_files, mcap_problem, not_mcap_message
from shared.capture.metadata import read_custom_data
from shared.capture.provenance import CaptureOrigin, ReceivedStream
from shared.capture.reader import BadChunk, has_summary, iter_checked_messages
from shared.timeutil import NS_PER_SECOND, format_stamp
from shared.topics import CAMERA_POSE, CAMERA_POSE_STATUS, COLOR_IMAGE
from shared.errors import InputError

DEFAULT_GAP_FACTOR = 3.0
"""A gap is an interval longer than this many times the topic's median interval."""


@dataclass
class Gap:
    """An interval between two consecutive messages of a topic that is longer than the threshold."""

    start_ns: int
    """Log time of the message before the gap."""
    end_ns: int
    """Log time of the message after it."""

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns


@dataclass
class TopicInfo:
    """One topic of a capture."""

    name: str
    """Topic name."""
    msgtype: str
    """ROS 2 message type (the schema name)."""
    count: int
    """Messages on the topic."""
    first_ns: int
    """Log time of the first message."""
    last_ns: int
    """Log time of the last message."""
    rate_hz: float
    """(count - 1) / (last - first); 0 with fewer than two messages or no time between them."""
    largest_gap_ns: int
    """Longest interval between consecutive messages (0 with fewer than two)."""
    gap_threshold_ns: int
    """Intervals longer than this were listed as gaps (0: too few messages to judge)."""
    gaps: list[Gap] = field(default_factory=list)
    """Intervals longer than gap_threshold_ns, in time order."""


@dataclass
class PoseCoverage:
    """How many colour frames got a camera pose."""

    color_frames: int
    """Colour images in the capture."""
    posed_frames: int
    """Colour images with a /camera/pose of the same header stamp."""
    status_counts: dict[str, int] | None = None
    """/camera/pose_status levels ('OK' interpolated, 'WARN' IMU-propagated, 'ERROR' unposed,
    'STALE'); None when the capture has no such topic."""

    @property
    def fraction(self) -> float:
        return self.posed_frames / self.color_frames if self.color_frames else 0.0


@dataclass
class CaptureInfo:
    """Summary of a capture directory or a single .mcap file."""

    path: Path
    """What was inspected."""
    files: list[Path]
    """The .mcap files read, in order."""
    message_count: int
    """Messages over all topics."""
    start_ns: int
    """Earliest log time (0 when empty)."""
    end_ns: int
    """Latest log time."""
    topics: list[TopicInfo]
    """Per-topic figures, by name."""
    pose_coverage: PoseCoverage | None
    """None when the capture has no colour images."""
    bad_chunks: list[BadChunk] = field(default_factory=list)
    """Chunks whose CRC or records were damaged; their messages are not counted above."""
    image_pauses: list[ImagePause] = field(default_factory=list)
    """Intervals in which the recorder left images out for low disk (from metadata.yaml)."""
    recording_stopped: str = ""
    """Why the recorder stopped early (free disk below its hard floor, a full disk); '' when it did not."""
    received: ReceivedStream | None = None
    """For a capture kept by `rag3dsg live` or `serve`: the robot, its capture and what the stream lost."""
    origin: CaptureOrigin | None = None
    """For a capture the agent recorded: the robot and the capture id its stream carries."""

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / NS_PER_SECOND

    def topic(self, name: str) -> TopicInfo:
        for topic in self.topics:
            if topic.name == name:
                return topic
        raise KeyError(f"topic {name!r} is not in {self.path}; it has {[t.name for t in self.topics]}")


def capture_info(path: Path | str, gap_threshold_s: float | None = None,
                 gap_factor: float = DEFAULT_GAP_FACTOR) -> CaptureInfo:
    """Read every message of a capture once and summarise it (see the module docstring).

    A gap is an interval longer than `gap_threshold_s` when given, otherwise longer than
    `gap_factor` times the topic's median interval.
    """
    if gap_threshold_s is not None and not gap_threshold_s > 0:
        raise ValueError(f"gap_threshold_s must be > 0 seconds, got {gap_threshold_s!r}")
    if not gap_factor > 1:
        raise ValueError(f"gap_factor must be > 1, got {gap_factor!r}")
    path = Path(path)
    files = capture_files(path)
    times: dict[str, list[int]] = {}
    types: dict[str, str] = {}
    color_stamps: list[int] = []
    pose_stamps: set[int] = set()
    status_counts: dict[str, int] | None = None
    bad_chunks: list[BadChunk] = []
    for file in files:
        problem = mcap_problem(file)
        if problem and file == path:
            raise InputError(not_mcap_message(file, problem, "info"))
        if problem:
            raise InputError(f"{file}, a file of the capture {path}, is not an MCAP file ({problem})")
        if not has_summary(file):
            raise InputError(f"{file} has no MCAP summary (the recorder did not finish it); "
                             f"run `edge-agent recover {path}` first")
        with open(file, "rb") as stream:
            for schema, channel, message in iter_checked_messages(stream, file, bad_chunks.append):
                topic = channel.topic
                times.setdefault(topic, []).append(message.log_time)
                types.setdefault(topic, schema.name if schema is not None else "")
                if topic == COLOR_IMAGE.name:
                    color_stamps.append(messages.stamp_ns(messages.decode(message.data, COLOR_IMAGE.msgtype)))
                elif topic == CAMERA_POSE.name:
                    pose_stamps.add(messages.stamp_ns(messages.decode(message.data, CAMERA_POSE.msgtype)))
                elif topic == CAMERA_POSE_STATUS.name:
                    status_counts = status_counts if status_counts is not None else {}
                    for status in messages.decode(message.data, CAMERA_POSE_STATUS.msgtype).status:
                        level = messages.DiagnosticLevel(status.level).name
                        status_counts[level] = status_counts.get(level, 0) + 1
    # uint64 as in MCAP: a damaged log time past 2^63 (its chunk CRC recomputed) must not overflow
    topics = [_topic_info(name, types[name], np.asarray(times[name], dtype=np.uint64), gap_threshold_s, gap_factor)
              for name in sorted(times)]
    coverage = None
    if color_stamps:
        coverage = PoseCoverage(len(color_stamps), sum(1 for s in color_stamps if s in pose_stamps), status_counts)
    custom = read_custom_data(path) if path.is_dir() else {}
    pauses, stopped = pauses_from_custom_data(custom)
    return CaptureInfo(path=path, files=files, message_count=sum(t.count for t in topics),
                       start_ns=min((t.first_ns for t in topics), default=0),
                       end_ns=max((t.last_ns for t in topics), default=0), topics=topics, pose_coverage=coverage,
                       bad_chunks=bad_chunks, image_pauses=pauses, recording_stopped=stopped,
                       received=ReceivedStream.from_custom_data(custom), origin=CaptureOrigin.from_custom_data(custom))


def _topic_info(name: str, msgtype: str, log_times: np.ndarray, gap_threshold_s: float | None,
                gap_factor: float) -> TopicInfo:
    log_times = np.sort(log_times)
    first, last = int(log_times[0]), int(log_times[-1])
    span = last - first
    rate = (len(log_times) - 1) * NS_PER_SECOND / span if span > 0 else 0.0
    intervals = np.diff(log_times)
    threshold = 0
    gaps: list[Gap] = []
    if gap_threshold_s is not None:
        threshold = round(gap_threshold_s * NS_PER_SECOND)
    elif len(intervals) >= 2:
        threshold = int(gap_factor * float(np.median(intervals)))
    if threshold > 0:
        for i in np.flatnonzero(intervals > threshold):
            gaps.append(Gap(int(log_times[i]), int(log_times[i + 1])))
    return TopicInfo(name=name, msgtype=msgtype, count=len(log_times), first_ns=first, last_ns=last, rate_hz=rate,
                     largest_gap_ns=int(intervals.max()) if len(intervals) else 0, gap_threshold_ns=threshold, gaps=gaps)


def format_capture_info(info: CaptureInfo, max_gaps_listed: int = 10) -> str:
    """A readable report: a header, one table row per topic, the gaps, and pose coverage."""
    lines = [f"capture: {info.path}",
             f"files:   {len(info.files)} ({', '.join(p.name for p in info.files)})"]
    if info.message_count:
        lines.append(f"time:    {format_stamp(info.start_ns)} .. {format_stamp(info.end_ns)} ({info.duration_s:.3f} s, log time)")
    lines.append(f"messages: {info.message_count}")
    for chunk in info.bad_chunks:
        lines.append(f"DAMAGED: {chunk.describe()}")
    for pause in info.image_pauses:
        lines.append(f"images paused for low disk: {pause.describe()}")
    if info.recording_stopped:
        lines.append(f"RECORDING STOPPED EARLY: {info.recording_stopped}")
    if info.origin is not None:
        lines.append(info.origin.describe())
    if info.received is not None:
        lines.append(info.received.describe())
    header = ("topic", "type", "count", "rate Hz", "largest gap s", "gaps")
    rows = [(t.name, t.msgtype, str(t.count), f"{t.rate_hz:.2f}", f"{t.largest_gap_ns / NS_PER_SECOND:.3f}", str(len(t.gaps)))
            for t in info.topics]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    lines.append("")
    for row in [header, tuple("-" * w for w in widths), *rows]:
        lines.append("  ".join(cell.ljust(w) if i < 2 else cell.rjust(w) for i, (cell, w) in enumerate(zip(row, widths))))
    gap_lines = []
    for topic in info.topics:
        for gap in topic.gaps[:max_gaps_listed]:
            gap_lines.append(f"  {topic.name}: {gap.duration_ns / NS_PER_SECOND:.3f} s after {format_stamp(gap.start_ns)} "
                             f"(threshold {topic.gap_threshold_ns / NS_PER_SECOND:.3f} s)")
        if len(topic.gaps) > max_gaps_listed:
            gap_lines.append(f"  {topic.name}: ... {len(topic.gaps) - max_gaps_listed} more")
    lines.append("")
    lines.extend(["gaps:", *gap_lines] if gap_lines else ["gaps: none"])
    coverage = info.pose_coverage
    if coverage is not None:
        lines.append(f"pose coverage: {coverage.posed_frames} of {coverage.color_frames} colour frames "
                     f"({100 * coverage.fraction:.1f} %) have a /camera/pose with their stamp")
        if coverage.status_counts is not None:
            counts = ", ".join(f"{level} {coverage.status_counts.get(level, 0)}" for level in ("OK", "WARN", "ERROR", "STALE"))
            lines.append(f"pose status: {counts} (OK interpolated, WARN IMU-propagated, ERROR unposed)")
    return "\n".join(lines)

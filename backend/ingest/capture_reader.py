"""Read a capture (the edge agent's rosbag2 directory of MCAP files, one .mcap file, or a live
stream: any backend.ingest.sources.MessageSource) as posed RGB-D frames.

One pass over the capture in the agent's write order (the sequence order a live stream delivers
too, so a stream and its file give the same frames), holding only a short window of frames in
memory:

- colour: /camera/color/image_raw/compressed (JPEG, decoded with OpenCV to RGB), kept as bytes
  until the frame is kept, so strided-out frames are never decoded;
- depth: /camera/aligned_depth_to_color/image_raw (16UC1 millimetres -> float32 metres);
- intrinsics: /camera/color/camera_info (the one with the colour frame's stamp, else the latest);
- pose: /camera/pose (map frame), matched to the colour frame by exact header stamp, which is
  how the agent writes it; /camera/pose_status ERROR says a frame is unposed;
- any other topic a caller watches (`CaptureReader.watch`): the message with the frame's stamp,
  handed to the caller just before the frame (a simulation's ground truth travels this way,
  beside the frames, never inside them).

Pairing is the agent's own (shared.stamp_pairer, which edge_agent.sync.pairing applies live): pairs
are taken nearest stamps first, a depth frame serves one colour frame, and a pair is committed
once no later message could beat it, so a capture's frames are paired as the robot paired them.

A frame without a pose is skipped and counted, never given a guessed pose. Frames are yielded
in colour-stamp order.
"""

from __future__ import annotations

import heapq
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from backend.ingest.posed_frame import PosedFrame
from backend.ingest.sources import McapSource, MessageSource
from shared import messages
from shared.camera import CameraIntrinsics
from shared.stamp_pairer import StampPairer
from shared.se3 import Pose
from shared.timeutil import seconds_to_ns
from shared.topics import (
    CAMERA_INFO,
    CAMERA_POSE,
    CAMERA_POSE_STATUS,
    COLOR_IMAGE,
    DEPTH_IMAGE,
    topic_by_name,
)
from shared.errors import ConfigError, InputError

log = logging.getLogger(__name__)

_HOW_TO_POSE = ("record with the edge agent while FAST-LIO2 odometry runs (it writes /camera/pose per colour frame), "
                "or bring a public dataset with its poses in through `rag3dsg convert FORMAT SRC --out CAPTURE_DIR`")
_UNPOSED_LEVELS = (int(messages.DiagnosticLevel.ERROR), int(messages.DiagnosticLevel.STALE))
_BY_NAME = {topic.name: topic for topic in (COLOR_IMAGE, DEPTH_IMAGE, CAMERA_INFO, CAMERA_POSE, CAMERA_POSE_STATUS)}
_WANTED = frozenset(_BY_NAME)
_PAIRING_BUFFER = 64
"""Frames per stream the pairer holds while waiting for partners. The agent's live pairer holds
8, but a file or stream may carry one stream a little behind the other in write order; 64
colour or decoded depth frames (about 2 s at 30 Hz, at most ~80 MB of depth) is ample."""


@dataclass
class CaptureReaderConfig:
    """How a capture becomes posed frames."""

    max_pair_delta_s: float = 0.05
    """Largest |colour stamp - depth stamp| of a pair, seconds (the paper's bound is 50 ms)."""
    frame_stride: int = 1
    """Keep every n-th posed frame (1 = all); unposed and unpaired frames do not count."""
    max_frames: int = 0
    """Stop after yielding this many frames; 0 = no limit."""
    max_depth_m: float = 0.0
    """Depth beyond this many metres becomes 0 (no depth); 0 = keep every depth value."""
    max_pose_distance_m: float = 10_000.0
    """A camera pose farther than this from the map origin is corrupt: counted in bad_messages, its frame unposed."""
    pose_wait_s: float = 5.0
    """Log time to wait for a frame's pose or pose status before counting it unposed, seconds
    (the agent writes them within about a second of the image)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if not self.max_pair_delta_s > 0:
            raise ConfigError(f"{owner}.max_pair_delta_s must be > 0 seconds, got {self.max_pair_delta_s!r}")
        if isinstance(self.frame_stride, bool) or not isinstance(self.frame_stride, int) or self.frame_stride < 1:
            raise ConfigError(f"{owner}.frame_stride must be an integer >= 1, got {self.frame_stride!r}")
        if isinstance(self.max_frames, bool) or not isinstance(self.max_frames, int) or self.max_frames < 0:
            raise ConfigError(f"{owner}.max_frames must be an integer >= 0 (0 = all), got {self.max_frames!r}")
        if not self.max_depth_m >= 0:
            raise ConfigError(f"{owner}.max_depth_m must be >= 0 metres (0 = no limit), got {self.max_depth_m!r}")
        if not self.pose_wait_s > 0:
            raise ConfigError(f"{owner}.pose_wait_s must be > 0 seconds, got {self.pose_wait_s!r}")
        if not self.max_pose_distance_m > 0:
            raise ConfigError(f"{owner}.max_pose_distance_m must be > 0 metres, got {self.max_pose_distance_m!r}")


@dataclass
class CaptureReadStats:
    """What reading a capture found; filled while frames are read (complete once exhausted)."""

    files: list[Path] = field(default_factory=list)
    """The .mcap files read, in order."""
    color_frames: int = 0
    """Colour images in the capture (read so far)."""
    depth_frames: int = 0
    """Depth images read."""
    unpaired_color: int = 0
    """Colour frames with no depth frame within the pairing bound (skipped)."""
    unpaired_depth: int = 0
    """Depth frames no colour frame took."""
    unposed: int = 0
    """Paired frames without a pose: the agent flagged them unposed, or no pose came (skipped)."""
    posed: int = 0
    """Paired frames with a pose (before the stride)."""
    strided_out: int = 0
    """Posed frames left out by frame_stride."""
    corrupt_color: int = 0
    """Kept frames whose JPEG did not decode (skipped; strided-out frames are never decoded)."""
    size_mismatch: int = 0
    """Kept frames whose colour image decoded to another size than their depth or camera_info (a
    damaged JPEG header; skipped). A capture where no frame matches is an error."""
    missing_watched: dict[str, int] = field(default_factory=dict)
    """Per watched topic (`CaptureReader.watch`) present in the capture, kept frames that had no
    message of it with their stamp."""
    bad_chunks: list[str] = field(default_factory=list)
    """Damaged MCAP chunks skipped (file, log-time range, why); their messages are not used."""
    bad_messages: dict[str, int] = field(default_factory=dict)
    """Per topic, messages that did not decode or held values no frame can use (a NaN or far-away pose,
    NaN intrinsics); each is skipped, the capture read on."""
    yielded: int = 0
    """Frames handed out."""

    def reset(self, files: list[Path]) -> None:
        """Back to zero counts for a new pass over `files` (in place: a caller may hold this object)."""
        for name, value in vars(CaptureReadStats(files=list(files))).items():
            setattr(self, name, value)


@dataclass
class _Pending:
    stamp_ns: int
    log_ns: int
    jpeg: bytes
    depth_mm: np.ndarray | None = None
    paired: bool | None = None
    """None while undecided."""
    index: int = -1
    """Ordinal among the capture's paired frames."""


class CaptureReader:
    """A capture as an iterable of PosedFrame; `stats` says what was skipped and why.

    `capture` is a capture directory or .mcap file (read through McapSource), or any
    MessageSource (a live stream). Opening checks what can be known before reading (files
    finished; colour, depth, camera_info and /camera/pose topics present) and raises
    ValueError / FileNotFoundError naming what is wrong; a stream's topics are checked at its end.
    """

    def __init__(self, capture: Path | str | MessageSource, config: CaptureReaderConfig | None = None) -> None:
        self.config = config or CaptureReaderConfig()
        self.source = capture if isinstance(capture, MessageSource) else McapSource(capture)
        self.path = getattr(self.source, "path", self.source.description)
        """The capture's path, or for a stream its description (named in every error)."""
        self.files: list[Path] = list(getattr(self.source, "files", []))
        known = self.source.known_topics()
        if known is not None:
            _check_topics(self.path, known)
        self.topics: dict[str, str] = dict(known or {})
        """Topic -> message type: all of the capture's (files), or those seen so far (a stream)."""
        self._watched: dict[str, Callable[[int, Any], None]] = {}
        self.has_status = CAMERA_POSE_STATUS.name in self.topics
        self.stats = CaptureReadStats(files=list(self.files))
        self._first_mismatch = ""

    def watch(self, topic: str, receive: Callable[[int, Any], None]) -> None:
        """Hand each kept frame's `topic` message with the frame's stamp, decoded, to
        `receive(stamp_ns, message)` just before the frame is yielded. A kept frame waits for it as
        for its pose (when the capture has the topic); one that never gets it is counted in
        `stats.missing_watched`. For topics the reader does not consume itself."""
        if topic in _WANTED:
            raise ValueError(f"{topic} is read into the frames already; watch() is for other topics")
        try:
            topic_by_name(topic)
        except KeyError as error:
            raise ValueError(f"{topic} is not a topic of the capture format (shared/topics.py)") from error
        self._watched[topic] = receive

    def __iter__(self) -> Iterator[PosedFrame]:
        for pending, pose, intrinsics, companions in self._posed(decode=True):
            frame = self._frame(pending, pose, intrinsics)
            if frame is not None:
                for topic, message in companions.items():
                    self._watched[topic](frame.stamp_ns, message)
                yield frame

    def count(self) -> int:
        """How many frames iterating would yield, without decoding any image (a corrupt JPEG still counts).

        Only for captures on disk: counting reads the whole capture, which a stream cannot give twice."""
        if not self.source.replayable:
            raise ValueError(f"{self.path} is a stream: its frames cannot be counted before they arrive")
        return sum(1 for _ in self._posed(decode=False))

    # the pass ----------------------------------------------------------------------------
    def _messages(self) -> Iterator[tuple[str, int, bytes]]:
        for message in self.source:
            if message.topic in _WANTED or message.topic in self._watched:
                yield message.topic, message.log_time_ns, message.data
            elif message.topic not in self.topics:
                self.topics[message.topic] = ""

    def _posed(self, decode: bool) -> Iterator[tuple[_Pending, Pose, CameraIntrinsics, dict[str, Any]]]:
        """Posed, kept frames in stamp order (stride and max_frames applied); images still encoded.

        Each pass counts into fresh stats (the stride depends on them): a counting pass before the
        reading one must neither double the counts nor shift which frames the stride keeps. The
        reading pass counts into `self.stats`."""
        config = self.config
        if decode:  # count into the caller's object (read_posed_frames hands one in), from zero
            stats = self.stats
            stats.reset(self.files)
        else:
            stats = CaptureReadStats(files=list(self.files))
        wait = int(seconds_to_ns(float(config.pose_wait_s)))
        pending: dict[int, _Pending] = {}
        order: list[int] = []  # heap of undecided colour stamps
        # colour stamp -> depth mm (None in count mode)
        pairer: StampPairer[int, np.ndarray | None] = StampPairer(int(seconds_to_ns(float(config.max_pair_delta_s))),
                                                                   _PAIRING_BUFFER)
        poses: dict[int, Pose] = {}
        unposed: set[int] = set()
        infos: dict[int, CameraIntrinsics] = {}
        latest_info: list[CameraIntrinsics | None] = [None]
        watched: dict[str, dict[int, Any]] = {topic: {} for topic in self._watched}  # topic -> stamp -> message
        latest = {"log": 0}
        kept = paired_count = 0

        def take(pairs: list[tuple[int, np.ndarray | None, int]]) -> None:
            for color_stamp, depth_mm, _ in pairs:
                pending[color_stamp].depth_mm = depth_mm
                pending[color_stamp].paired = True
            stats.unpaired_depth = pairer.counts.depth_unmatched + pairer.counts.depth_overflow

        def release(final: bool) -> Iterator[tuple[_Pending, Pose, CameraIntrinsics, dict[str, Any]]]:
            nonlocal kept, paired_count
            while order and not (config.max_frames and kept >= config.max_frames):
                stamp = order[0]
                head = pending[stamp]
                if head.paired is None:
                    if not final and stamp in pairer.waiting_color_stamps():
                        return  # its depth partner may still come
                    head.paired = False  # the pairer gave up on it
                if head.paired and head.index < 0:
                    head.index = paired_count
                    paired_count += 1
                if head.paired:
                    pose = poses.get(stamp)
                    if pose is None and stamp not in unposed and not final and latest["log"] - head.log_ns <= wait:
                        return  # the pose or its status may still come
                    if (not final and latest["log"] - head.log_ns <= wait
                            and any(topic in self.topics and stamp not in by_stamp for topic, by_stamp in watched.items())):
                        return  # a watched message of this stamp may still come
                heapq.heappop(order)
                del pending[stamp]
                intrinsics = infos.pop(stamp, None) or latest_info[0]
                for old in [s for s in infos if s < stamp]:
                    del infos[old]
                companions = {topic: by_stamp.pop(stamp) for topic, by_stamp in watched.items() if stamp in by_stamp}
                poses.pop(stamp, None)
                unposed.discard(stamp)
                if not head.paired:
                    stats.unpaired_color += 1
                    continue
                if pose is None:
                    stats.unposed += 1
                    continue
                stats.posed += 1
                if (stats.posed - 1) % config.frame_stride:
                    stats.strided_out += 1
                    continue
                if intrinsics is None:
                    raise InputError(f"capture {self.path}: no {CAMERA_INFO.name} came before the colour frame at "
                                     f"stamp {stamp} ns, so it has no intrinsics")
                for topic in watched:
                    if topic in self.topics and topic not in companions:
                        stats.missing_watched[topic] = stats.missing_watched.get(topic, 0) + 1
                kept += 1
                yield head, pose, intrinsics, companions

        def handle(topic: str, log_ns: int, data: bytes) -> None:
            if topic == COLOR_IMAGE.name:
                msg = messages.decode(data, COLOR_IMAGE.msgtype)
                stamp = messages.stamp_ns(msg)
                stats.color_frames += 1
                if stamp in pending:
                    log.warning("%s: a second colour frame with stamp %d ns ignored", self.path, stamp)
                    return
                pending[stamp] = _Pending(stamp, log_ns, bytes(msg.data))
                heapq.heappush(order, stamp)
                take(pairer.push_color(stamp, stamp))
            elif topic == DEPTH_IMAGE.name:
                msg = messages.decode(data, DEPTH_IMAGE.msgtype)
                stamp = messages.stamp_ns(msg)
                depth = messages.depth_from_image(msg) if decode else None
                stats.depth_frames += 1
                take(pairer.push_depth(stamp, depth))
            elif topic == CAMERA_INFO.name:
                msg = messages.decode(data, CAMERA_INFO.msgtype)
                info = _checked_intrinsics(messages.intrinsics_from_camera_info(msg))
                infos[messages.stamp_ns(msg)] = info
                latest_info[0] = info
            elif topic == CAMERA_POSE.name:
                msg = messages.decode(data, CAMERA_POSE.msgtype)
                poses[messages.stamp_ns(msg)] = _checked_pose(messages.pose_from_msg(msg), config.max_pose_distance_m)
            elif topic == CAMERA_POSE_STATUS.name:
                msg = messages.decode(data, CAMERA_POSE_STATUS.msgtype)
                if any(int(status.level) in _UNPOSED_LEVELS for status in msg.status):
                    unposed.add(messages.stamp_ns(msg))
            elif topic in watched:
                if decode:  # counting needs no companion: it is only handed to a caller
                    msg = messages.decode(data, topic_by_name(topic).msgtype)
                    watched[topic][messages.stamp_ns(msg)] = msg

        for topic, log_ns, data in self._messages():
            latest["log"] = max(latest["log"], log_ns)
            if topic not in self.topics:  # a stream shows its topics as they come
                self.topics[topic] = topic_by_name(topic).msgtype
                self.has_status = self.has_status or topic == CAMERA_POSE_STATUS.name
            try:
                handle(topic, log_ns, data)
            except Exception as exc:  # one damaged message is skipped and counted; the capture reads on
                stats.bad_messages[topic] = stats.bad_messages.get(topic, 0) + 1
                if stats.bad_messages[topic] == 1:
                    log.warning("%s: a %s message at log time %d ns is unusable and skipped (%s: %s); "
                                "further ones are counted in bad_messages", self.path, topic, log_ns,
                                type(exc).__name__, exc)
            yield from release(final=False)
            if config.max_frames and kept >= config.max_frames:
                return
        stats.bad_chunks = [chunk.describe() for chunk in self.source.damaged_chunks()]
        take(pairer.flush())
        yield from release(final=True)
        if not self.source.replayable:
            _check_topics(self.path, self.topics)
        if stats.size_mismatch and stats.yielded == 0:  # not one damaged header: the capture's sizes disagree
            raise InputError(f"{self._first_mismatch} (and in all {stats.size_mismatch} frames read): "
                             "colour, depth and camera_info must have one size")
        if stats.posed == 0 and stats.color_frames:
            raise InputError(f"no frame of capture {self.path} has a camera pose ({stats.color_frames} colour frames, "
                             f"{stats.unposed} paired but unposed, {stats.unpaired_color} without depth); {_HOW_TO_POSE}")

    def _frame(self, pending: _Pending, pose: Pose, intrinsics: CameraIntrinsics) -> PosedFrame | None:
        bgr = cv2.imdecode(np.frombuffer(pending.jpeg, dtype=np.uint8), cv2.IMREAD_COLOR) if pending.jpeg else None
        if bgr is None:
            self.stats.corrupt_color += 1
            log.warning("%s: colour frame at stamp %d ns did not decode (%d bytes); skipped",
                        self.path, pending.stamp_ns, len(pending.jpeg))
            return None
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        assert pending.depth_mm is not None
        height, width = rgb.shape[:2]
        for what, shape in (("depth image", pending.depth_mm.shape), ("camera_info", (intrinsics.height, intrinsics.width))):
            if shape is not None and tuple(shape) != (height, width):
                problem = (f"capture {self.path}, frame at stamp {pending.stamp_ns} ns: {what} is "
                           f"{shape[1]}x{shape[0]} but the colour image is {width}x{height}")
                self.stats.size_mismatch += 1
                if self.stats.size_mismatch == 1:
                    self._first_mismatch = problem
                    log.warning("%s; frame skipped (further ones are counted in size_mismatch)", problem)
                return None
        depth_m = pending.depth_mm.astype(np.float32) / np.float32(1000.0)
        if self.config.max_depth_m > 0:
            depth_m[depth_m > self.config.max_depth_m] = 0.0
        self.stats.yielded += 1
        return PosedFrame(index=pending.index, stamp_ns=pending.stamp_ns, rgb=rgb, depth_m=depth_m, intrinsics=intrinsics,
                          T_map_camera=pose)


def _checked_intrinsics(info: CameraIntrinsics) -> CameraIntrinsics:
    values = (info.fx, info.fy, info.cx, info.cy)
    if not all(np.isfinite(v) for v in values) or info.width <= 0 or info.height <= 0:
        raise ValueError(f"camera_info holds unusable intrinsics {values} for {info.width}x{info.height}")
    return info


def _checked_pose(pose: Pose, max_distance_m: float) -> Pose:
    translation = np.asarray(pose.translation, dtype=float)
    if not np.all(np.isfinite(translation)) or not np.all(np.isfinite(pose.rotation.as_quat())):
        raise ValueError(f"camera pose is not finite: {translation.tolist()}")
    if float(np.linalg.norm(translation)) > max_distance_m:
        raise ValueError(f"camera pose {translation.tolist()} lies more than {max_distance_m:g} m from the map origin")
    return pose


def _check_topics(capture: object, topics: dict[str, str]) -> None:
    """Raise ValueError naming what a capture with these topics lacks to give posed frames."""
    for topic in (COLOR_IMAGE, DEPTH_IMAGE, CAMERA_INFO):
        if topic.name not in topics:
            raise InputError(f"capture {capture} has no {topic.name} topic ({topic.description.split(';')[0]}); "
                             f"its topics are {sorted(topics)}")
    for topic in _BY_NAME.values():
        if topic.name in topics and topics[topic.name] not in ("", topic.msgtype):
            raise InputError(f"capture {capture}: topic {topic.name} holds {topics[topic.name]}, expected {topic.msgtype}")
    if CAMERA_POSE.name not in topics:
        raise InputError(f"capture {capture} has no camera poses (no {CAMERA_POSE.name} topic); {_HOW_TO_POSE}")


def read_posed_frames(path: Path | str, config: CaptureReaderConfig | None = None,
                      stats: CaptureReadStats | None = None) -> Iterator[PosedFrame]:
    """The posed frames of a capture (see the module docstring); the capture is checked now.

    Pass a CaptureReadStats to learn, once the iterator is exhausted, what was skipped and why.
    """
    reader = CaptureReader(path, config)
    if stats is not None:
        reader.stats = stats
        stats.files = list(reader.files)
    return iter(reader)


def count_posed_frames(path: Path | str, config: CaptureReaderConfig | None = None) -> int:
    """How many frames read_posed_frames would yield (stride and max_frames applied), decoding no image."""
    return CaptureReader(path, config).count()


"""What every dataset converter shares: its config, the index a format reader builds, and the
writer that turns that index into an edge-agent-compatible capture.

A converted capture carries, per kept frame and all at the frame's stamp (log time = stamp):
the colour image as JPEG (/camera/color/image_raw/compressed; a dataset's own JPEG bytes are
copied unchanged when no resizing is needed, otherwise it is encoded at `jpeg_quality`), its
camera_info, the depth as 16UC1 millimetres (/camera/aligned_depth_to_color/image_raw), the
dataset's camera-to-world pose as /camera/pose (frame "map", rotated so that up is +z, see
gravity.py) and a /camera/pose_status OK that names the dataset as the pose's source. The TF tree
is the edge agent's (shared/frames.py): /tf_static once before the first frame, with the default
sensor mounts, and per frame a /tf map -> odom (identity) -> base_link placed so that the camera
optical frame lands on the dataset's pose (base_link is a nominal robot under the camera; a
dataset has no IMU or LiDAR, their frames are only where the mounts put them). Beside the
MCAP files, conversion.json records the source, the frames and the rotation T_map_dataset, so
results can be taken back into the dataset's frame (e.g. to score against its ground truth).
The capture is written into a staging folder beside `out` and moved into place once complete
(shared/run_dir.py), so an interrupted conversion leaves no half capture and an earlier one as it was.
"""

from __future__ import annotations

import errno
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from backend.ingest.converters.gravity import UP_CHOICES, UpAlignment, align_up
from shared.capture.layout import CAPTURE_NAME, CAPTURE_NAME_RULE
from shared.capture.recorder import McapRecorder, RecorderConfig
from shared import frames as frame_names
from shared import messages, topics
from backend.ingest.converters.registration import DepthToColor
from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from shared.errors import ConfigError, InputError
from shared.run_dir import check_run_dir, staged_run_dir

log = logging.getLogger(__name__)

MM_PER_METRE = 1000.0


@dataclass
class ConvertConfig:
    """How a public dataset becomes a capture (`rag3dsg convert FORMAT SRC --out CAPTURE_DIR`)."""

    frame_stride: int = 1
    """Keep every n-th usable frame of the dataset (1 = all); frames skipped for a bad pose or a
    missing association do not count."""
    max_frames: int = 0
    """Write at most this many frames; 0 = all."""
    skip_frames: int = 0
    """Leave out this many usable frames at the start, before the stride (to hold a part of a sequence
    out, say); the map frame is still levelled from every frame, so parts share one frame."""
    capture_name: str = ""
    """Stem of the capture's .mcap files; "" = the name of the --out directory."""
    depth_scale: float = 0.0
    """Dataset depth PNG units per metre; 0 = the format's own (7scenes 1000, tum 5000, replica 6553.5, scannet 1000)."""
    jpeg_quality: int = 95
    """JPEG quality (1-100) for colour images that must be encoded (PNG colour, resized colour)."""
    frame_rate_hz: float = 30.0
    """Frame rate of datasets without timestamps (7scenes, replica, scannet): frame N is stamped N / rate seconds."""
    max_association_s: float = 0.02
    """TUM: largest stamp difference when associating rgb with depth and with ground truth, seconds."""
    intrinsics: tuple[float, float, float, float] | None = None
    """Override the camera intrinsics as (fx, fy, cx, cy) in pixels of the written images; None = the dataset's."""
    register_depth: bool = True
    """7scenes: reproject the depth into the Kinect's colour camera (estimated: registration.py); False
    writes the depth as it is, as if registered to the colour (it is not: up to ~30 px apart)."""
    up: str = "auto"
    """Which way is up in the dataset's world frame, written as the map's +z: "auto" (from the camera
    trajectory, refined by the largest level plane in the depth), "trajectory" (the trajectory alone),
    "keep" (the dataset's frame as it is) or the axis that points up ("+x" ... "-z"); see gravity.py."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("frame_stride", "max_frames", "skip_frames", "jpeg_quality"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{owner}.{name} must be an integer, got {value!r}")
        if self.frame_stride < 1:
            raise ConfigError(f"{owner}.frame_stride must be >= 1, got {self.frame_stride!r}")
        if self.max_frames < 0:
            raise ConfigError(f"{owner}.max_frames must be >= 0 (0 = all), got {self.max_frames!r}")
        if self.skip_frames < 0:
            raise ConfigError(f"{owner}.skip_frames must be >= 0, got {self.skip_frames!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"{owner}.jpeg_quality must be in 1..100, got {self.jpeg_quality!r}")
        if self.capture_name and not CAPTURE_NAME.match(self.capture_name):
            raise ConfigError(f"{owner}.capture_name {CAPTURE_NAME_RULE}, got {self.capture_name!r}")
        if not self.depth_scale >= 0:
            raise ConfigError(f"{owner}.depth_scale must be >= 0 units per metre (0 = the format's), got {self.depth_scale!r}")
        if not self.frame_rate_hz > 0:
            raise ConfigError(f"{owner}.frame_rate_hz must be > 0, got {self.frame_rate_hz!r}")
        if self.up not in UP_CHOICES:
            raise ConfigError(f"{owner}.up must be one of {', '.join(UP_CHOICES)}, got {self.up!r}")
        if not self.max_association_s > 0:
            raise ConfigError(f"{owner}.max_association_s must be > 0 seconds, got {self.max_association_s!r}")
        if self.intrinsics is not None:
            values = np.asarray(self.intrinsics, dtype=float)
            if values.shape != (4,) or not np.isfinite(values).all() or values[0] <= 0 or values[1] <= 0:
                raise ConfigError(f"{owner}.intrinsics must be (fx, fy, cx, cy) with fx, fy > 0, got {self.intrinsics!r}")

    def stamp_of_index(self, frame_number: int) -> int:
        """Stamp of frame `frame_number` of a dataset without timestamps, ns."""
        return round(frame_number * 1e9 / self.frame_rate_hz)


@dataclass
class DatasetFrame:
    """One frame of a dataset, as its format reader found it (nothing loaded yet)."""

    stamp_ns: int
    """Capture stamp, ns (from the dataset's times or its frame index)."""
    color_path: Path
    """Colour image file."""
    depth_path: Path
    """Depth PNG (uint16, `DatasetIndex.depth_scale` units per metre)."""
    T_world_camera: Pose
    """Camera (optical frame) to world: the dataset's ground-truth pose."""


@dataclass
class DatasetIndex:
    """What a format reader hands the writer: frames in time order, calibration and what it skipped."""

    format: str
    """Format name (the registry key)."""
    frames: list[DatasetFrame]
    """Usable frames, in stamp order."""
    intrinsics: CameraIntrinsics
    """Intrinsics of the written images (after any resizing)."""
    depth_scale: float
    """Depth PNG units per metre."""
    depth_invalid: int | None = None
    """A raw depth value that means 'no measurement' (7-Scenes: 65535); written as 0."""
    depth_registration: DepthToColor | None = None
    """How to reproject the depth into the colour camera (7-Scenes' Kinect v1), whose pose the written
    frames then carry; None = the dataset's depth is registered to its colour already."""
    resize_color_to: tuple[int, int] | None = None
    """(width, height) the colour images are resized to (ScanNet: the depth resolution); None = as they are."""
    skipped: dict[str, int] = field(default_factory=dict)
    """Dataset frames left out, by reason (e.g. 'invalid_pose', 'no_depth_within_bound')."""
    notes: list[str] = field(default_factory=list)
    """What the reader assumed or warned about (also logged)."""


@dataclass
class ConvertSummary:
    """What a conversion wrote."""

    format: str
    """Dataset format."""
    source: Path
    """The dataset folder read."""
    capture_dir: Path
    """The capture directory written."""
    frames_written: int
    """Frames in the capture."""
    first_stamp_ns: int
    """Stamp of the first frame written."""
    last_stamp_ns: int
    """Stamp of the last frame written."""
    intrinsics: CameraIntrinsics
    """Intrinsics written to camera_info."""
    skipped: dict[str, int] = field(default_factory=dict)
    """Dataset frames left out, by reason (stride included as 'stride')."""
    notes: list[str] = field(default_factory=list)
    """The format reader's assumptions and warnings, and how up was found."""
    up: UpAlignment | None = None
    """The dataset's up direction and the rotation T_map_dataset applied to every pose."""


def read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated matrix text file (e.g. a 4x4 pose) as floats of `shape`."""
    try:
        values = np.loadtxt(path, dtype=float, ndmin=2)
    except (OSError, ValueError) as error:
        raise InputError(f"could not read a {shape[0]}x{shape[1]} matrix from {path}: {error}") from error
    if values.shape != shape:
        raise InputError(f"{path} holds a {values.shape[0]}x{values.shape[1]} matrix, expected {shape[0]}x{shape[1]}")
    return values


def pose_from_matrix(matrix: np.ndarray, where: str) -> Pose | None:
    """A camera-to-world Pose from a 4x4 matrix; None when it holds inf/nan (an invalid pose)."""
    matrix = np.asarray(matrix, dtype=float)
    if not np.isfinite(matrix).all():
        return None
    rotation = matrix[:3, :3]
    if abs(np.linalg.det(rotation) - 1.0) > 1e-3 or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-3):
        raise InputError(f"{where}: the rotation part of the pose is not a rotation (det {np.linalg.det(rotation):.6f})")
    return Pose.from_matrix(matrix)


def frames_with_pose_files(numbered: list[tuple[int, Path]], files_of: Callable[[int, Path], tuple[Path, Path]],
                           config: ConvertConfig) -> tuple[list[DatasetFrame], dict[str, int]]:
    """Frames of a dataset that keeps one depth image and one 4x4 camera-to-world pose file per
    colour frame; `files_of(number, colour file)` names them. Frames missing either, or whose pose
    is invalid (inf/nan), are skipped and counted by reason."""
    frames: list[DatasetFrame] = []
    skipped: dict[str, int] = {}
    for number, color in numbered:
        depth, pose_file = files_of(number, color)
        if not depth.is_file() or not pose_file.is_file():
            reason = "missing_depth" if not depth.is_file() else "missing_pose"
            skipped[reason] = skipped.get(reason, 0) + 1
            continue
        pose = pose_from_matrix(read_matrix(pose_file, (4, 4)), str(pose_file))
        if pose is None:
            skipped["invalid_pose"] = skipped.get("invalid_pose", 0) + 1
            continue
        frames.append(DatasetFrame(config.stamp_of_index(number), color, depth, pose))
    return frames, skipped


def intrinsics_from_matrix(k: np.ndarray, width: int, height: int) -> CameraIntrinsics:
    """CameraIntrinsics from a 3x3 (or the top-left of a 4x4) K and the image size."""
    return CameraIntrinsics(width=int(width), height=int(height), fx=float(k[0, 0]), fy=float(k[1, 1]),
                            cx=float(k[0, 2]), cy=float(k[1, 2]))


def camera_matrix(config: ConvertConfig, dataset_k: np.ndarray | None) -> np.ndarray:
    """K of the written images: ConvertConfig.intrinsics where given, else the dataset's."""
    if config.intrinsics is not None:
        fx, fy, cx, cy = (float(v) for v in config.intrinsics)
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if dataset_k is None:
        raise InputError("the dataset has no intrinsics: pass --intrinsics FX FY CX CY (ConvertConfig.intrinsics)")
    return np.asarray(dataset_k, dtype=float)


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"could not read the image {path}")
    return int(image.shape[1]), int(image.shape[0])


def require_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        raise FileNotFoundError(f"{what}: no such folder {path}")
    return path


def depth_to_mm(raw: np.ndarray, scale: float, invalid: int | None, where: Path) -> np.ndarray:
    """A dataset depth PNG (units per metre = scale) as uint16 millimetres, 0 = no depth."""
    if raw is None:
        raise InputError(f"could not read the depth image {where}")
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise InputError(f"depth image {where} must be a single-channel 16-bit PNG, got {raw.dtype} of shape {raw.shape}")
    valid = raw != invalid if invalid is not None else np.ones(raw.shape, dtype=bool)
    if scale == MM_PER_METRE:
        mm = raw.copy()
    else:
        mm = np.rint(raw.astype(np.float64) * (MM_PER_METRE / scale))
        mm = np.clip(mm, 0, 65535).astype(np.uint16)
    mm[~valid] = 0
    return mm


def check_capture_out(out: Path, source: Path, overwrite: bool = False) -> None:
    """May a conversion write `out`? Absent or empty, or with `overwrite` a capture converted before."""
    check_run_dir(out, overwrite, (CONVERSION_RECORD,), reads=[source], may_replace_capture=True)


def write_capture(index: DatasetIndex, source: Path, out: Path, config: ConvertConfig,
                  overwrite: bool = False) -> ConvertSummary:
    """Write the frames of `index` (stride and max_frames applied) as a capture at `out`; an earlier
    converted capture there is replaced (with `overwrite`) only once the new one is complete."""
    out = Path(out)
    check_capture_out(out, source, overwrite)
    name = config.capture_name or out.name
    if not CAPTURE_NAME.match(name):
        raise ConfigError(f"capture name {name!r} (from --out {out}) {CAPTURE_NAME_RULE}; "
                          "set --capture-name (ConvertConfig.capture_name)")
    if not index.frames:
        raise InputError(f"{source}: no usable {index.format} frames (skipped: {index.skipped or 'none'})")
    chosen = index.frames[config.skip_frames :: config.frame_stride]
    if not chosen:
        raise ConfigError(f"{source}: skip_frames {config.skip_frames} leaves none of its {len(index.frames)} usable frames")
    if config.max_frames:
        chosen = chosen[: config.max_frames]
    skipped = dict(index.skipped)
    if len(chosen) < len(index.frames):
        skipped["stride_or_max_frames"] = len(index.frames) - len(chosen)
    up = align_up(config.up, [f.T_world_camera.rotation for f in index.frames], lambda: sample_world_points(index))
    notes = [*index.notes, up.note()]
    for note in notes:
        log.info("%s: %s", index.format, note)

    intrinsics = index.intrinsics
    with staged_run_dir(out, overwrite, (CONVERSION_RECORD,), reads=[source], may_replace_capture=True) as work:
        # The recorder makes a directory named like its files; what it holds becomes the staged capture.
        recorder = McapRecorder(RecorderConfig(output_dir=work / ".recording", capture_name=name, min_free_disk_bytes=0,
                                               resume_free_disk_bytes=0))
        with recorder:
            _write_static_tf(recorder, chosen[0].stamp_ns)
            for frame in chosen:
                _write_frame(recorder, frame, index, config, up.T_map_dataset)
                if recorder.stopped_reason:
                    break
        if recorder.stopped_reason:  # the disk filled (or fell below the recorder's hard floor): no partial capture
            raise OSError(errno.ENOSPC, f"converting into {out} stopped after part of the frames: {recorder.stopped_reason}")
        summary = ConvertSummary(format=index.format, source=Path(source), capture_dir=out, frames_written=len(chosen),
                                 first_stamp_ns=chosen[0].stamp_ns, last_stamp_ns=chosen[-1].stamp_ns,
                                 intrinsics=intrinsics, skipped=skipped, notes=notes, up=up)
        _write_record(recorder.capture_dir / CONVERSION_RECORD, summary)
        for item in recorder.capture_dir.iterdir():
            item.rename(work / item.name)
        recorder.capture_dir.rmdir()
        recorder.capture_dir.parent.rmdir()
    return summary


CONVERSION_RECORD = "conversion.json"
"""Written beside a converted capture's MCAP files (see `_write_record`)."""


def _write_record(path: Path, summary: ConvertSummary) -> None:
    up = summary.up
    record = {
        "format": summary.format,
        "source": str(summary.source),
        "frames_written": summary.frames_written,
        "skipped": summary.skipped,
        "notes": summary.notes,
        "up_in_dataset": up.up_in_dataset.tolist() if up else None,
        "up_method": up.method if up else None,
        "T_map_dataset": up.T_map_dataset.matrix().tolist() if up else None,
    }
    path.write_text(json.dumps(record, indent=2) + "\n")


def read_conversion_record(capture_dir: Path) -> dict | None:
    """A converted capture's conversion.json (T_map_dataset as a 4 x 4 array), or None for other captures."""
    path = Path(capture_dir) / CONVERSION_RECORD
    if not path.is_file():
        return None
    record = json.loads(path.read_text())
    if record.get("T_map_dataset") is not None:
        record["T_map_dataset"] = np.array(record["T_map_dataset"], dtype=float)
    return record


def frame_depth_mm(frame: DatasetFrame, index: DatasetIndex) -> np.ndarray:
    """A frame's depth in millimetres (0 = none) on the written (colour) pixel grid."""
    raw = cv2.imread(str(frame.depth_path), cv2.IMREAD_UNCHANGED)
    depth_mm = depth_to_mm(raw, index.depth_scale, index.depth_invalid, frame.depth_path)
    return index.depth_registration.register(depth_mm) if index.depth_registration is not None else depth_mm


def frame_pose(frame: DatasetFrame, index: DatasetIndex) -> Pose:
    """The written camera's pose in the dataset's world: the colour camera's when depth is reprojected."""
    if index.depth_registration is None:
        return frame.T_world_camera
    return frame.T_world_camera @ Pose(translation=index.depth_registration.color_pose_offset())


def sample_world_points(index: DatasetIndex, max_frames: int = 20, pixel_step: int = 8,
                        max_depth_m: float = 6.0) -> np.ndarray:
    """Depth points of up to `max_frames` frames spread over the dataset, every `pixel_step`-th
    pixel each way, in the dataset's world frame (N x 3): what the up estimate fits planes to."""
    k = index.intrinsics
    picks = np.unique(np.linspace(0, len(index.frames) - 1, min(max_frames, len(index.frames))).round().astype(int))
    clouds = []
    for i in picks:
        frame = index.frames[i]
        depth = frame_depth_mm(frame, index)[::pixel_step, ::pixel_step]
        v, u = np.nonzero((depth > 0) & (depth <= max_depth_m * MM_PER_METRE))
        z = depth[v, u] / MM_PER_METRE
        u, v = u * pixel_step, v * pixel_step
        # Depth pixels are registered to colour; a resized colour keeps the depth's own grid.
        clouds.append(frame_pose(frame, index).apply(k.backproject(u, v, z)))
    return np.concatenate(clouds) if clouds else np.zeros((0, 3))


def _write_frame(recorder: McapRecorder, frame: DatasetFrame, index: DatasetIndex, config: ConvertConfig,
                 T_map_dataset: Pose) -> None:
    intrinsics = index.intrinsics
    size = (intrinsics.width, intrinsics.height)
    depth_mm = frame_depth_mm(frame, index)
    if (depth_mm.shape[1], depth_mm.shape[0]) != size:
        raise InputError(f"depth image {frame.depth_path} is {depth_mm.shape[1]}x{depth_mm.shape[0]}, "
                         f"expected {size[0]}x{size[1]} (the intrinsics' image size)")
    jpeg = _color_jpeg(frame.color_path, size, index.resize_color_to is not None, config.jpeg_quality)
    stamp = frame.stamp_ns
    optical = frame_names.CAMERA_OPTICAL
    T_map_camera = T_map_dataset @ frame_pose(frame, index)

    def write(topic: topics.Topic, msg) -> None:
        recorder.write(topic, messages.encode(msg), stamp, stamp)

    T_odom_base = T_map_camera @ _MOUNTS.T_base_camera().inverse()  # map -> odom is the identity
    write(topics.TF, messages.tf_message([messages.transform_stamped(stamp, parent, child, pose) for parent, child, pose
                                          in frame_names.moving_transforms(Pose.identity(), T_odom_base)]))
    write(topics.COLOR_IMAGE, messages.compressed_image(stamp, optical, "jpeg", jpeg))
    write(topics.CAMERA_INFO, messages.camera_info(stamp, optical, intrinsics))
    write(topics.DEPTH_IMAGE, messages.depth_image_16uc1(stamp, optical, depth_mm))
    write(topics.CAMERA_POSE, messages.pose_stamped(stamp, frame_names.MAP, T_map_camera))
    status = messages.Diagnostic("camera pose", messages.DiagnosticLevel.OK, f"ground truth of the {index.format} dataset",
                                 "", {"method": "dataset", "source": frame.color_path.name})
    write(topics.CAMERA_POSE_STATUS, messages.diagnostic_array(stamp, [status], frame_id=optical))


_MOUNTS = frame_names.Extrinsics()
"""The sensor mounts a converted capture's TF tree uses: the edge agent's defaults."""


def _write_static_tf(recorder: McapRecorder, stamp: int) -> None:
    tf = messages.tf_message([messages.transform_stamped(stamp, parent, child, pose)
                              for parent, child, pose in frame_names.static_transforms(_MOUNTS)])
    recorder.write(topics.TF_STATIC, messages.encode(tf), stamp, stamp)


def _color_jpeg(path: Path, size: tuple[int, int], resize: bool, quality: int) -> bytes:
    data = path.read_bytes()
    is_jpeg = data[:3] == b"\xff\xd8\xff"
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"could not decode the colour image {path}")
    if (bgr.shape[1], bgr.shape[0]) != size:
        if not resize:
            raise InputError(f"colour image {path} is {bgr.shape[1]}x{bgr.shape[0]}, expected {size[0]}x{size[1]}")
        bgr = cv2.resize(bgr, size, interpolation=cv2.INTER_AREA)
    elif is_jpeg:
        return data  # the dataset's own JPEG, no second compression loss
    ok, encoded = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"JPEG encoding of {path} failed")
    return encoded.tobytes()

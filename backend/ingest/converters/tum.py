"""TUM RGB-D (Sturm et al., 2012) sequences as downloaded and unpacked.

    SRC/rgb.txt, SRC/depth.txt   '# comment' lines, then 'timestamp filename' (seconds since the Unix epoch)
    SRC/groundtruth.txt          'timestamp tx ty tz qx qy qz qw': the colour camera's optical centre in the
                                 motion-capture world (camera-to-world)
    SRC/rgb/*.png                640x480 colour;  SRC/depth/*.png  16-bit, 5000 units per metre, 0 = no data,
                                 already registered to the colour image by the OpenNI driver

Association: each colour image takes the depth image nearest in time within max_association_s
(each depth image serves one colour image, nearest pairs first, as TUM's associate.py does) and
the ground-truth pose nearest in time within the same bound. Frames without either are skipped
and counted. Stamps are the colour images' own timestamps, parsed exactly to nanoseconds.

Intrinsics: by the sequence name (freiburg1/2/3 in the folder name), from TUM's published
calibration of the colour camera; freiburg1 and freiburg2 images are distorted and their
plumb_bob coefficients travel in camera_info (the backend treats images as pinhole).
ConvertConfig.intrinsics overrides (and is required for a folder that names no sequence).
"""

from __future__ import annotations

from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from backend.ingest.converters.writer import (ConvertConfig, DatasetFrame, DatasetIndex, camera_matrix, image_size,
    intrinsics_from_matrix, require_dir)
from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from shared.errors import InputError

NAME = "tum"
DEPTH_SCALE = 5000.0
"""Depth PNG units per metre."""
CALIBRATION: dict[str, tuple[tuple[float, float, float, float], tuple[float, ...]]] = {
    "freiburg1": ((517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": ((520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": ((535.4, 539.2, 320.1, 247.6), (0.0, 0.0, 0.0, 0.0, 0.0)),
}
"""(fx, fy, cx, cy) and plumb_bob (k1, k2, p1, p2, k3) of the colour camera per sequence family."""


def stamp_from_text(text: str, where: str) -> int:
    """A TUM timestamp ('1305031102.175304', seconds) as exact integer nanoseconds."""
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise InputError(f"{where}: {text!r} is not a timestamp in seconds") from None
    if not value.is_finite() or value < 0:
        raise InputError(f"{where}: timestamp {text!r} must be a non-negative number of seconds")
    return int((value * 1_000_000_000).to_integral_value())


def read_list(path: Path, columns: int) -> list[tuple[int, list[str]]]:
    """The rows of a TUM list file: (stamp ns, the other columns as text), comments skipped."""
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: not a TUM RGB-D sequence folder")
    rows = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != columns:
            raise InputError(f"{path}:{number}: expected {columns} columns, got {len(fields)}: {line!r}")
        rows.append((stamp_from_text(fields[0], f"{path}:{number}"), fields[1:]))
    rows.sort(key=lambda row: row[0])
    return rows


def associate(a_ns: np.ndarray, b_ns: np.ndarray, max_diff_ns: int) -> dict[int, int]:
    """One-to-one association of stamps a -> b within max_diff_ns, nearest pairs first (index -> index)."""
    if len(a_ns) == 0 or len(b_ns) == 0:
        return {}
    candidates = []
    positions = np.searchsorted(b_ns, a_ns)
    for i, pos in enumerate(positions):
        for j in range(max(pos - 2, 0), min(pos + 2, len(b_ns))):
            diff = abs(int(b_ns[j]) - int(a_ns[i]))
            if diff <= max_diff_ns:
                candidates.append((diff, i, j))
    matched: dict[int, int] = {}
    used_b: set[int] = set()
    for _, i, j in sorted(candidates):
        if i not in matched and j not in used_b:
            matched[i] = j
            used_b.add(j)
    return matched


def nearest(a_ns: np.ndarray, b_ns: np.ndarray, max_diff_ns: int) -> np.ndarray:
    """Index into b of the nearest stamp for each a, -1 where none is within max_diff_ns."""
    result = np.full(len(a_ns), -1, dtype=np.int64)
    if len(b_ns) == 0:
        return result
    pos = np.clip(np.searchsorted(b_ns, a_ns), 1, max(len(b_ns) - 1, 1))
    left = np.clip(pos - 1, 0, len(b_ns) - 1)
    right = np.clip(pos, 0, len(b_ns) - 1)
    pick = np.where(np.abs(b_ns[right] - a_ns) < np.abs(a_ns - b_ns[left]), right, left)
    ok = np.abs(b_ns[pick] - a_ns) <= max_diff_ns
    result[ok] = pick[ok]
    return result


def sequence_calibration(src: Path) -> tuple[str, tuple[float, float, float, float], tuple[float, ...]] | None:
    """The freiburgN calibration named by the folder (or its parents), None when none is named."""
    for part in (src.resolve().name, *(p.name for p in src.resolve().parents)):
        for family, (k, d) in CALIBRATION.items():
            if family in part or family.replace("freiburg", "fr") + "_" in part:
                return family, k, d
    return None


def read_index(src: Path, config: ConvertConfig) -> DatasetIndex:
    require_dir(src, "TUM RGB-D sequence")
    rgb = read_list(src / "rgb.txt", 2)
    depth = read_list(src / "depth.txt", 2)
    truth = read_list(src / "groundtruth.txt", 8)
    if not rgb:
        raise InputError(f"{src / 'rgb.txt'} lists no images")
    bound = round(config.max_association_s * 1e9)
    rgb_ns = np.array([r[0] for r in rgb], dtype=np.int64)
    depth_ns = np.array([d[0] for d in depth], dtype=np.int64)
    truth_ns = np.array([t[0] for t in truth], dtype=np.int64)
    depth_of = associate(rgb_ns, depth_ns, bound)
    pose_of = nearest(rgb_ns, truth_ns, bound)
    frames: list[DatasetFrame] = []
    skipped: dict[str, int] = {}
    for i, (stamp, (rgb_file,)) in enumerate(rgb):
        if i not in depth_of:
            skipped["no_depth_within_bound"] = skipped.get("no_depth_within_bound", 0) + 1
            continue
        if pose_of[i] < 0:
            skipped["no_pose_within_bound"] = skipped.get("no_pose_within_bound", 0) + 1
            continue
        values = [float(v) for v in truth[pose_of[i]][1]]
        if not np.all(np.isfinite(values)):
            skipped["invalid_pose"] = skipped.get("invalid_pose", 0) + 1
            continue
        q = np.asarray(values[3:7])
        pose = Pose.from_xyzw(values[:3], q / np.linalg.norm(q))
        frames.append(DatasetFrame(stamp, src / rgb_file, src / depth[depth_of[i]][1][0], pose))
    window_ms = config.max_association_s * 1000
    notes = [f"stamps are the colour images' timestamps; depth and pose by nearest timestamp within {window_ms:g} ms"]
    distortion: tuple[float, ...] = (0.0,) * 5
    calibration = sequence_calibration(src)
    if config.intrinsics is None:
        if calibration is None:
            raise InputError(f"{src}: the folder name names no TUM sequence family (freiburg1/2/3), so its "
                             "intrinsics are unknown; pass --intrinsics FX FY CX CY (ConvertConfig.intrinsics)")
        family, (fx, fy, cx, cy), distortion = calibration
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        notes.append(f"intrinsics of TUM's {family} colour calibration")
    else:
        k = camera_matrix(config, None)
    width, height = image_size(src / rgb[0][1][0])
    base = intrinsics_from_matrix(k, width, height)
    intrinsics = CameraIntrinsics(width=base.width, height=base.height, fx=base.fx, fy=base.fy, cx=base.cx,
                                  cy=base.cy, distortion=[float(v) for v in distortion])
    return DatasetIndex(format=NAME, frames=frames, intrinsics=intrinsics, depth_scale=config.depth_scale or DEPTH_SCALE,
                        skipped=skipped, notes=notes)

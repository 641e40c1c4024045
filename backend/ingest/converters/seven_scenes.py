"""Microsoft 7-Scenes in the tsdf-fusion layout.

    SRC/camera-intrinsics.txt       3x3 K (fx = fy = 585, cx = 320, cy = 240 for the Kinect v1)
    SRC/frame-NNNNNN.color.jpg      640x480 colour
    SRC/frame-NNNNNN.depth.png      640x480 uint16 millimetres, 65535 = invalid (written as 0)
    SRC/frame-NNNNNN.pose.txt       4x4 camera-to-world, row-major, metres

The sequences were captured at 30 Hz, so frame N is stamped N / frame_rate_hz seconds (N is the
number in the file name, so a subsampled folder keeps its true times). Depth and colour are not
registered: the file's intrinsics are the depth camera's, and the depth is reprojected into the
Kinect's colour camera (registration.SEVEN_SCENES_KINECT) unless `ConvertConfig.register_depth`
is off or the intrinsics are overridden; the poses are taken as the depth camera's.
"""

from __future__ import annotations

import re
from pathlib import Path

from backend.ingest.converters.registration import SEVEN_SCENES_KINECT
from backend.ingest.converters.writer import (ConvertConfig, DatasetIndex, camera_matrix, frames_with_pose_files,
    image_size, intrinsics_from_matrix, read_matrix, require_dir)
from shared.errors import InputError

NAME = "7scenes"
DEPTH_SCALE = 1000.0
"""Depth PNG units per metre (millimetres)."""
INVALID_DEPTH = 65535
_COLOR = re.compile(r"^frame-(\d+)\.color\.(jpg|png)$")


def read_index(src: Path, config: ConvertConfig) -> DatasetIndex:
    require_dir(src, "7scenes dataset")
    numbered = sorted((int(m.group(1)), p) for p in src.iterdir() if (m := _COLOR.match(p.name)))
    if not numbered:
        raise InputError(f"{src} holds no frame-NNNNNN.color.jpg files: not a 7-Scenes (tsdf-fusion layout) folder")
    intrinsics_file = src / "camera-intrinsics.txt"
    if not intrinsics_file.is_file() and config.intrinsics is None:
        raise FileNotFoundError(f"{intrinsics_file} is missing (or pass ConvertConfig.intrinsics = (fx, fy, cx, cy))")
    def files_of(number: int, color: Path) -> tuple[Path, Path]:
        stem = color.name.split(".")[0]
        return src / f"{stem}.depth.png", src / f"{stem}.pose.txt"

    frames, skipped = frames_with_pose_files(numbered, files_of, config)
    width, height = image_size(numbered[0][1])
    k = camera_matrix(config, read_matrix(intrinsics_file, (3, 3)) if intrinsics_file.is_file() else None)
    intrinsics = intrinsics_from_matrix(k, width, height)
    notes = [f"frame N stamped N / {config.frame_rate_hz:g} s"]
    registration = None
    kinect = SEVEN_SCENES_KINECT
    if config.register_depth and config.intrinsics is None and intrinsics == kinect.depth:
        registration, intrinsics = kinect, kinect.color
        notes.append(f"depth reprojected into the Kinect colour camera (f = {kinect.color.fx:g} px, "
                     f"{kinect.color_x_in_depth_m * 100:g} cm from the depth camera)")
    else:
        notes.append("depth treated as registered to colour (it is only approximately)")
    return DatasetIndex(format=NAME, frames=frames, intrinsics=intrinsics, depth_registration=registration,
                        depth_scale=config.depth_scale or DEPTH_SCALE, depth_invalid=INVALID_DEPTH, skipped=skipped,
                        notes=notes)

"""ScanNet scans exported by its SensReader tool (reader.py --export_color_images --export_depth_images
--export_poses --export_intrinsics).

    SRC/color/N.jpg                         colour, 1296x968 (the iPad camera)
    SRC/depth/N.png                         depth, 640x480 uint16 millimetres (depth shift 1000)
    SRC/pose/N.txt                          4x4 camera-to-world; -inf/nan where tracking failed
    SRC/intrinsic/intrinsic_color.txt       4x4, K of the colour images
    SRC/intrinsic/intrinsic_depth.txt       4x4, K of the depth images

N is the index in the .sens file (an export with --frame_skip keeps those numbers), so frame N
is stamped N / frame_rate_hz seconds (ScanNet records at 30 Hz). Colour and depth differ in
resolution: the colour image is resized to the depth resolution and the frame gets the depth
intrinsics, because geometry comes from the depth image; ScanNet's depth is registered to
colour, so the colour intrinsics scaled to that size agree to within a pixel or so (a note
says by how much). Frames whose pose holds inf or nan are skipped and counted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from backend.ingest.converters.writer import (ConvertConfig, DatasetIndex, camera_matrix, frames_with_pose_files,
    image_size, intrinsics_from_matrix, read_matrix, require_dir)
from shared.errors import InputError

NAME = "scannet"
DEPTH_SCALE = 1000.0
"""Depth PNG units per metre (SensReader's depth shift)."""


def scaled_matrix(k: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """K of an image resized from from_size to to_size (width, height), pixel centres at integers."""
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    scaled = np.array(k[:3, :3], dtype=float)
    scaled[0, 0] *= sx
    scaled[1, 1] *= sy
    scaled[0, 2] = (scaled[0, 2] + 0.5) * sx - 0.5
    scaled[1, 2] = (scaled[1, 2] + 0.5) * sy - 0.5
    return scaled


def read_index(src: Path, config: ConvertConfig) -> DatasetIndex:
    for sub in ("color", "depth", "pose"):
        require_dir(src / sub, f"ScanNet SensReader export ({sub}/)")
    numbered = sorted((int(p.stem), p) for p in (src / "color").glob("*.jpg") if p.stem.isdigit())
    if not numbered:
        raise InputError(f"{src / 'color'} holds no N.jpg files: not a ScanNet SensReader export")
    frames, skipped = frames_with_pose_files(
        numbered, lambda number, _: (src / "depth" / f"{number}.png", src / "pose" / f"{number}.txt"), config)
    color_size = image_size(numbered[0][1])
    first_depth = next((src / "depth" / f"{n}.png" for n, _ in numbered if (src / "depth" / f"{n}.png").is_file()), None)
    if first_depth is None:
        raise InputError(f"{src / 'depth'} holds no depth image of any colour frame")
    depth_size = image_size(first_depth)
    intrinsic_dir = src / "intrinsic"
    notes = [f"frame N stamped N / {config.frame_rate_hz:g} s"]
    k_depth = None
    if (intrinsic_dir / "intrinsic_depth.txt").is_file():
        k_depth = read_matrix(intrinsic_dir / "intrinsic_depth.txt", (4, 4))[:3, :3]
    k = camera_matrix(config, k_depth)
    if config.intrinsics is None and (intrinsic_dir / "intrinsic_color.txt").is_file() and color_size != depth_size:
        k_color = scaled_matrix(read_matrix(intrinsic_dir / "intrinsic_color.txt", (4, 4)), color_size, depth_size)
        worst = float(np.abs(k_color - k).max())
        notes.append(f"colour resized {color_size[0]}x{color_size[1]} -> {depth_size[0]}x{depth_size[1]}; its scaled "
                     f"intrinsics differ from the depth intrinsics by up to {worst:.2f} px"
                     + (" (more than 2 px: colour and depth may not line up)" if worst > 2.0 else ""))
    return DatasetIndex(format=NAME, frames=frames, intrinsics=intrinsics_from_matrix(k, *depth_size),
                        depth_scale=config.depth_scale or DEPTH_SCALE,
                        resize_color_to=depth_size if color_size != depth_size else None, skipped=skipped, notes=notes)

"""Replica in the NICE-SLAM layout (the rendered sequences NICE-SLAM, ConceptGraphs and RAG-3DSG use).

    SRC/results/frameNNNNNN.jpg   1200x680 colour
    SRC/results/depthNNNNNN.png   1200x680 uint16, 6553.5 units per metre (png_depth_scale)
    SRC/traj.txt                  one row-major 4x4 camera-to-world per line, frame order (OpenCV axes:
                                  NICE-SLAM flips y and z itself to get its OpenGL convention)

Intrinsics as NICE-SLAM's replica config gives them: 1200x680, fx = fy = 600, cx = 599.5,
cy = 339.5 (ConvertConfig.intrinsics overrides). The renders have no times: frame N is stamped
N / frame_rate_hz seconds.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from backend.ingest.converters.writer import (ConvertConfig, DatasetFrame, DatasetIndex, camera_matrix, image_size,
    intrinsics_from_matrix, pose_from_matrix, require_dir)
from shared.errors import InputError

NAME = "replica"
DEPTH_SCALE = 6553.5
"""Depth PNG units per metre (NICE-SLAM's png_depth_scale)."""
K_NICE_SLAM = np.array([[600.0, 0.0, 599.5], [0.0, 600.0, 339.5], [0.0, 0.0, 1.0]])
_COLOR = re.compile(r"^frame(\d+)\.jpg$")


def read_index(src: Path, config: ConvertConfig) -> DatasetIndex:
    results = require_dir(src / "results", "Replica (NICE-SLAM layout) results folder")
    numbered = sorted((int(m.group(1)), p) for p in results.iterdir() if (m := _COLOR.match(p.name)))
    if not numbered:
        raise InputError(f"{results} holds no frameNNNNNN.jpg files: not a Replica sequence in the NICE-SLAM layout")
    traj = src / "traj.txt"
    if not traj.is_file():
        raise FileNotFoundError(f"{traj} is missing: the Replica (NICE-SLAM layout) poses are needed")
    rows = [line.split() for line in traj.read_text(encoding="utf-8").splitlines() if line.strip()]
    frames: list[DatasetFrame] = []
    skipped: dict[str, int] = {}
    for number, color in numbered:
        depth = results / f"depth{color.stem[len('frame'):]}.png"
        if not depth.is_file():
            skipped["missing_depth"] = skipped.get("missing_depth", 0) + 1
            continue
        if number >= len(rows):
            skipped["missing_pose"] = skipped.get("missing_pose", 0) + 1
            continue
        if len(rows[number]) != 16:
            raise InputError(f"{traj}:{number + 1}: expected 16 numbers (a row-major 4x4), got {len(rows[number])}")
        pose = pose_from_matrix(np.array(rows[number], dtype=float).reshape(4, 4), f"{traj}:{number + 1}")
        if pose is None:
            skipped["invalid_pose"] = skipped.get("invalid_pose", 0) + 1
            continue
        frames.append(DatasetFrame(config.stamp_of_index(number), color, depth, pose))
    width, height = image_size(numbered[0][1])
    intrinsics = intrinsics_from_matrix(camera_matrix(config, K_NICE_SLAM), width, height)
    notes = [f"frame N stamped N / {config.frame_rate_hz:g} s (renders have no times); line N of traj.txt is frame N"]
    if (width, height) != (1200, 680) and config.intrinsics is None:
        notes.append(f"images are {width}x{height}, not NICE-SLAM's 1200x680: the default intrinsics may not fit; "
                     "pass ConvertConfig.intrinsics")
    return DatasetIndex(format=NAME, frames=frames, intrinsics=intrinsics, depth_scale=config.depth_scale or DEPTH_SCALE,
                        skipped=skipped, notes=notes)

"""Registering depth to colour for datasets whose depth camera is not the colour camera.

A Kinect v1 (7-Scenes) has its depth camera beside its colour camera, with other optics: the
7-Scenes frames are not registered, and an object's depth silhouette sits up to about 30 px
beside it in the colour image. Everything downstream (a mask cut in colour, lifted with depth)
needs depth that belongs to the colour pixel, so the converter reprojects it: each depth pixel
is lifted with the depth camera's intrinsics, moved into the colour camera (a translation
along x; the two cameras are mounted parallel) and projected with the colour camera's
intrinsics, the nearest depth winning where several land on one pixel. The written images
then share the colour camera's intrinsics and pose.

The 7-Scenes colour camera (`SEVEN_SCENES_KINECT`) was estimated from the team's excerpt by
`edge_alignment`: the mean colour-gradient magnitude under the reprojected depth discontinuities.
A grid over the colour focal length (520-605 px) and the baseline (-6 to +6 cm) on frames
0, 20, ..., 180 peaked at 528 px and 2 cm (the colour camera 2 cm to the depth camera's +x);
on the other frames (10, 30, ..., 190) the score rose from 33.7 (the frames as given) to 65.6.
A free principal-point shift added less than 1%, so the principal point stays (320, 240).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.camera import CameraIntrinsics
from shared.errors import InputError


@dataclass(frozen=True)
class DepthToColor:
    """A depth camera mounted parallel to the colour camera; the colour camera sits `color_x_in_depth_m`
    along the depth camera's x axis."""

    depth: CameraIntrinsics
    """The depth camera's intrinsics (the dataset's depth images)."""
    color: CameraIntrinsics
    """The colour camera's intrinsics (the written images)."""
    color_x_in_depth_m: float
    """Position of the colour camera's centre along the depth camera's x axis, metres."""

    def color_pose_offset(self) -> np.ndarray:
        """The colour camera's centre in the depth camera's frame (x right, y down, z forward)."""
        return np.array([self.color_x_in_depth_m, 0.0, 0.0])

    def project(self, us: np.ndarray, vs: np.ndarray, z_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth pixels (u, v) with depth z -> colour pixel coordinates (float); the depth along the
        optical axis is the same in both cameras (they are parallel)."""
        uv = self.color.project(self.depth.backproject(us, vs, z_m) - self.color_pose_offset())
        return uv[..., 0], uv[..., 1]

    def register(self, depth_mm: np.ndarray) -> np.ndarray:
        """A depth image (uint16 mm, 0 = none) of the depth camera -> the same depth seen from the colour
        camera, on its pixel grid (nearest depth per pixel; pixels nothing lands on are 0)."""
        depth_mm = np.asarray(depth_mm)
        if depth_mm.shape != (self.depth.height, self.depth.width):
            raise InputError(f"depth image is {depth_mm.shape[1]}x{depth_mm.shape[0]}, the depth camera's is "
                             f"{self.depth.width}x{self.depth.height}")
        vs, us = np.nonzero(depth_mm > 0)
        z_mm = depth_mm[vs, us].astype(np.int64)
        uc, vc = self.project(us, vs, z_mm / 1000.0)
        col, row = np.rint(uc).astype(np.int64), np.rint(vc).astype(np.int64)
        inside = (col >= 0) & (col < self.color.width) & (row >= 0) & (row < self.color.height)
        col, row, z_mm = col[inside], row[inside], z_mm[inside]
        out = np.zeros((self.color.height, self.color.width), dtype=np.uint16)
        order = np.argsort(-z_mm, kind="stable")  # far first, so the nearest is written last and wins
        out[row[order], col[order]] = z_mm[order].astype(np.uint16)
        return out


SEVEN_SCENES_KINECT = DepthToColor(
    depth=CameraIntrinsics(width=640, height=480, fx=585.0, fy=585.0, cx=320.0, cy=240.0),
    color=CameraIntrinsics(width=640, height=480, fx=528.0, fy=528.0, cx=320.0, cy=240.0),
    color_x_in_depth_m=0.02,
)
"""The 7-Scenes Kinect v1: the dataset's depth intrinsics and the colour camera estimated above."""


def edge_alignment(rgb: np.ndarray, depth_m: np.ndarray, registration: DepthToColor | None,
                   jump_m: float = 0.08) -> float:
    """Mean colour-gradient magnitude at the colour pixels where the depth image's foreground
    discontinuities (a jump of more than `jump_m`, on its near side) land; higher is better
    aligned. `registration` None: the depth is taken as registered already."""
    import cv2

    gray = cv2.GaussianBlur(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32), (5, 5), 0)
    magnitude = cv2.GaussianBlur(np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1)), (3, 3), 0)
    z = np.asarray(depth_m, np.float32)
    us, vs, zs = [], [], []
    for axis in (0, 1):
        a, b = np.delete(z, -1, axis=axis), np.delete(z, 0, axis=axis)
        jump = (a > 0) & (b > 0) & (np.abs(a - b) > jump_m)
        for near, shift, depth in ((jump & (a < b), 0, a), (jump & (b < a), 1, b)):
            v, u = np.nonzero(near)
            us.append(u + shift * axis), vs.append(v + shift * (1 - axis)), zs.append(depth[v, u])
    u, v, d = (np.concatenate(x).astype(float) for x in (us, vs, zs))
    if registration is not None:
        u, v = registration.project(u, v, d)
    h, w = magnitude.shape
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    if not inside.any():
        return 0.0
    return float(magnitude[np.rint(v[inside]).astype(int), np.rint(u[inside]).astype(int)].mean())

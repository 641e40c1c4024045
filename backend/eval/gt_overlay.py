"""Audit a hand-made ground-truth object list of a real capture: overlays and visibility counts.

A ground-truth file (YAML, the field names of the synthetic world's objects) lists oriented 3D
boxes in a capture's map frame (z up, metres): `center`, `extent` (size along the box's own
axes) and `yaw` (radians about +z). This tool

- projects every box into chosen frames of the capture and writes PNG overlays (wireframe and
  label) so a reader can check by eye that each box hugs its object;
- counts, per object, the frames in which it is visible: its box projects into the image and at
  least `min_points` depth pixels back-project to points inside the box grown by `margin_m`;
  `--count-visible` writes these counts into the file's `frames_visible` fields;
- offers `fit_box`, a helper for annotating: the box around the map-frame points seen in given
  pixel regions of given frames.

Frames are named by their index in the capture (PosedFrame.index, 0, 1, ...).

    python -m backend.eval.gt_overlay CAPTURE --gt FILE --out DIR [--frames 0 60 150] [--count-visible]
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from backend.eval.ground_truth import points_in_box
from backend.ingest.capture_reader import CaptureReader, CaptureReaderConfig
from backend.ingest.posed_frame import PosedFrame
from shared.camera import CameraIntrinsics
from shared.errors import InputError

_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))
"""Box edges as corner index pairs; corner i has signs (x, y, z) from its bits (4, 2, 1)."""
_NEAR_M = 0.05
"""Edges are clipped to this depth in front of the camera before projection, metres."""


@dataclass(frozen=True)
class Box:
    """An oriented box in the map frame: centre, full size along its own axes, yaw about +z."""

    center: np.ndarray
    extent: np.ndarray
    yaw: float = 0.0

    @classmethod
    def from_entry(cls, entry: dict) -> Box:
        """The box of one ground-truth object entry (its center, extent and yaw fields)."""
        return cls(np.asarray(entry["center"], float), np.asarray(entry["extent"], float), float(entry.get("yaw", 0.0)))

    def rotation(self) -> np.ndarray:
        """3x3 rotation from the box's axes to the map's."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def corners(self) -> np.ndarray:
        """8 x 3 map-frame corners, corner i taking sign -/+ on x, y, z from bits 4, 2, 1 of i."""
        signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], float) * 2.0 - 1.0
        return self.center + (signs * self.extent / 2.0) @ self.rotation().T

    def contains(self, points: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Boolean mask of the N x 3 map points inside the box grown by `margin_m` on every side."""
        return points_in_box(points, self.center, self.extent, self.yaw, margin_m)


def _camera_points(points_map: np.ndarray, frame: PosedFrame) -> np.ndarray:
    """Map points into the frame's optical frame."""
    return frame.T_map_camera.inverse().apply(points_map)


def project_box_edges(box: Box, frame: PosedFrame) -> list[tuple[np.ndarray, np.ndarray]]:
    """The box's edges in pixels, each clipped to the part in front of the camera (z > 5 cm).

    Edges wholly behind the camera are left out; endpoints may lie outside the image."""
    corners = _camera_points(box.corners(), frame)
    intrinsics: CameraIntrinsics = frame.intrinsics
    out = []
    for a, b in _EDGES:
        pa, pb = corners[a], corners[b]
        if pa[2] < _NEAR_M and pb[2] < _NEAR_M:
            continue
        if pa[2] < _NEAR_M or pb[2] < _NEAR_M:  # move the endpoint behind onto the near plane
            t = (_NEAR_M - pa[2]) / (pb[2] - pa[2])
            cut = pa + t * (pb - pa)
            pa, pb = (cut, pb) if pa[2] < _NEAR_M else (pa, cut)
        uv = intrinsics.project(np.stack([pa, pb]))
        out.append((uv[0], uv[1]))
    return out


def box_pixel_rect(box: Box, frame: PosedFrame) -> tuple[int, int, int, int] | None:
    """(u0, v0, u1, v1), half-open, of the image pixels the projected box may cover; None if it
    projects outside the image or lies behind the camera."""
    edges = project_box_edges(box, frame)
    if not edges:
        return None
    uv = np.array([p for edge in edges for p in edge])
    width, height = frame.intrinsics.width, frame.intrinsics.height
    u0, v0 = np.floor(uv.min(axis=0))
    u1, v1 = np.ceil(uv.max(axis=0)) + 1
    u0, v0, u1, v1 = int(max(u0, 0)), int(max(v0, 0)), int(min(u1, width)), int(min(v1, height))
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, v0, u1, v1


def frame_points(frame: PosedFrame, rect: tuple[int, int, int, int] | None = None, step: int = 1,
                 mask: np.ndarray | None = None) -> np.ndarray:
    """Map-frame points of the frame's valid depth pixels: all of them, those in `rect`
    (u0, v0, u1, v1), or those where the H x W boolean `mask` is set; every `step`-th pixel."""
    height, width = frame.depth_m.shape
    u0, v0, u1, v1 = rect if rect is not None else (0, 0, width, height)
    vs, us = np.mgrid[v0:v1:step, u0:u1:step]
    z = frame.depth_m[vs, us]
    keep = z > 0
    if mask is not None:
        keep &= mask[vs, us]
    points = frame.intrinsics.backproject(us[keep], vs[keep], z[keep])
    return frame.T_map_camera.apply(points) if len(points) else points.reshape(0, 3)


def depth_points_in_box(box: Box, frame: PosedFrame, margin_m: float = 0.03) -> int:
    """How many of the frame's depth pixels back-project into the box grown by `margin_m` (0 if
    the box does not project into the image)."""
    rect = box_pixel_rect(Box(box.center, box.extent + 2 * margin_m, box.yaw), frame)
    if rect is None:
        return 0
    return int(box.contains(frame_points(frame, rect), margin_m).sum())


def draw_overlay(frame: PosedFrame, objects: Sequence[dict], counts: dict[int, int] | None = None) -> np.ndarray:
    """BGR image of the frame with every object's box wireframe and an `id category` label."""
    image = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)
    big = 10_000
    for entry in objects:
        box = Box.from_entry(entry)
        edges = project_box_edges(box, frame)
        if not edges or box_pixel_rect(box, frame) is None:
            continue
        hue = (int(entry["id"]) * 47) % 180
        color = tuple(int(c) for c in cv2.cvtColor(np.uint8([[[hue, 255, 230]]]), cv2.COLOR_HSV2BGR)[0, 0])
        thickness = 1 if entry.get("structural") else 2
        for pa, pb in edges:
            a, b = np.clip(pa, -big, big).astype(int), np.clip(pb, -big, big).astype(int)
            cv2.line(image, tuple(a), tuple(b), color, thickness, cv2.LINE_AA)
        label = f"{entry['id']} {entry['category']}"
        if counts is not None:
            label += f" ({counts.get(int(entry['id']), 0)} px)"
        top = min((p for edge in edges for p in edge), key=lambda p: p[1])
        u = int(np.clip(top[0], 2, frame.intrinsics.width - 120))
        v = int(np.clip(top[1] - 4, 12, frame.intrinsics.height - 4))
        cv2.putText(image, label, (u, v), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(image, label, (u, v), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)
    return image


def fit_box(frames: Iterable[PosedFrame], regions: dict[int, tuple[int, int, int, int]],
            z_range: tuple[float, float] | None = None, quantile: float = 0.02) -> Box:
    """An annotation aid: the box (yaw from the minimum-area rectangle in x-y) around the map
    points seen in pixel region (u0, v0, u1, v1) of each frame index in `regions`, optionally only
    points with z in `z_range`, trimming `quantile` of outliers on each side of each axis."""
    clouds = [frame_points(f, regions[f.index]) for f in frames if f.index in regions]
    points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    if z_range is not None:
        points = points[(points[:, 2] >= z_range[0]) & (points[:, 2] <= z_range[1])]
    if len(points) < 10:
        raise InputError(f"only {len(points)} depth points in the given regions of frames {sorted(regions)}")
    (_, _), (_, _), angle = cv2.minAreaRect(points[:, :2].astype(np.float32))
    yaw = float(np.deg2rad(angle))
    c, s = np.cos(yaw), np.sin(yaw)
    local = points @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    lo, hi = np.quantile(local, quantile, axis=0), np.quantile(local, 1.0 - quantile, axis=0)
    center_local = (lo + hi) / 2.0
    center = np.array([c * center_local[0] - s * center_local[1], s * center_local[0] + c * center_local[1], center_local[2]])
    return Box(center, hi - lo, yaw)


def count_visible(capture: Path, objects: Sequence[dict], min_points: int = 200, margin_m: float = 0.03) -> dict[int, int]:
    """Object id -> number of the capture's frames in which the object is visible (see module doc)."""
    boxes = {int(entry["id"]): Box.from_entry(entry) for entry in objects}
    visible = dict.fromkeys(boxes, 0)
    for frame in CaptureReader(capture, CaptureReaderConfig(frame_stride=1)):
        seen = [i for i, box in boxes.items() if depth_points_in_box(box, frame, margin_m) >= min_points]
        for object_id in seen:
            visible[object_id] += 1
        if frame.index % 20 == 0:
            print(f"  frame {frame.index}: {len(seen)} of {len(boxes)} objects visible", flush=True)
    return visible


def write_overlays(capture: Path, objects: Sequence[dict], frame_indices: Sequence[int], out_dir: Path,
                   margin_m: float = 0.03) -> list[Path]:
    """Write overlay_NNNN.png for each wanted frame index of the capture into `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    wanted, written = set(frame_indices), []
    for frame in CaptureReader(capture, CaptureReaderConfig(frame_stride=1)):
        if frame.index not in wanted:
            continue
        counts = {int(e["id"]): depth_points_in_box(Box.from_entry(e), frame, margin_m) for e in objects}
        path = out_dir / f"overlay_{frame.index:04d}.png"
        cv2.imwrite(str(path), draw_overlay(frame, objects, counts))
        written.append(path)
        print(f"  wrote {path}", flush=True)
        if len(written) == len(wanted):
            break
    missing = wanted - {int(p.stem.split("_")[1]) for p in written}
    if missing:
        print(f"  frames not in the capture: {sorted(missing)}", flush=True)
    return written


class _Dumper(yaml.SafeDumper):
    """yaml.safe_dump's dumper, writing multi-line strings as literal blocks."""


_Dumper.add_representer(str, lambda dumper, text: dumper.represent_scalar(
    "tag:yaml.org,2002:str", text, style="|" if "\n" in text else None))


def dump_yaml(data: dict) -> str:
    """The ground-truth file's text: yaml.safe_dump(sort_keys=False), lists of scalars inline."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=None, allow_unicode=True, width=200)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: overlays of chosen frames and, with --count-visible, the frames_visible fields."""
    parser = argparse.ArgumentParser(prog="python -m backend.eval.gt_overlay", description=__doc__.split("\n\n")[0])
    parser.add_argument("capture", type=Path, help="converted capture directory (rag3dsg convert ... --out)")
    parser.add_argument("--gt", type=Path, required=True, help="ground-truth YAML file")
    parser.add_argument("--out", type=Path, required=True, help="folder for the overlay PNGs")
    parser.add_argument("--frames", type=int, nargs="*", default=None,
                        help="capture frame indices to overlay (default: each object's checked_in_frames)")
    parser.add_argument("--count-visible", action="store_true", help="rewrite the file's frames_visible fields")
    parser.add_argument("--min-points", type=int, default=200, help="depth pixels in the box for a frame to count")
    parser.add_argument("--margin", type=float, default=0.03, help="box growth for the count, metres")
    args = parser.parse_args(argv)
    data = yaml.safe_load(args.gt.read_text())
    objects = data.get("objects") or []
    print(f"{args.gt}: {len(objects)} objects", flush=True)
    frames = args.frames
    if frames is None:
        frames = sorted({int(i) for entry in objects for i in entry.get("checked_in_frames") or []})
    if frames:
        print(f"overlays of {len(frames)} frames into {args.out}", flush=True)
        write_overlays(args.capture, objects, frames, args.out, args.margin)
    if args.count_visible:
        print(f"counting visibility over {args.capture} (>= {args.min_points} depth pixels, margin {args.margin} m)", flush=True)
        counts = count_visible(args.capture, objects, args.min_points, args.margin)
        for entry in objects:
            entry["frames_visible"] = counts[int(entry["id"])]
            print(f"  {entry['id']:>3} {entry['category']:<24} {entry['frames_visible']}", flush=True)
        args.gt.write_text(dump_yaml(data))
        print(f"wrote frames_visible into {args.gt}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

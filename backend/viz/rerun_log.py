"""Everything the backend shows in Rerun, logged as it happens and saved as the run's .rrd.

Entity layout (one recording per run):

    world                          map frame, z up
    world/camera                   the camera pose per processed frame (Transform3D)
    world/camera/image             its Pinhole
    world/camera/image/rgb         the colour image (JPEG)
    world/camera/image/depth       the depth image (PNG-encoded millimetres), at `depth_every`
    world/camera/image/segments    the frame's segments (one class per segment), with the depth
    world/trajectory               the camera path, logged once when mapping ends (static)
    world/map/<id>                 `rag3dsg map`: each final object's points in their colours
    world/map/<id>/box             ... and its box, labelled "id: label" (static); a build logs
                                   the graph's nodes instead (backend/viz/rerun_graph.py)
    mapping/objects/<id>           debug level only: the objects as fusion had them every
                                   `debug_objects_every` frames (kept out of the map view)

The final map is static, so it shows on every timeline (`frame`, `capture_time` and the
review's `object`) and only objects that survived maintenance appear in it.

`VizConfig.level` chooses how much goes in: `summary` (the final map and graph, the review;
no camera images), `review` (that plus the colour image of every processed frame and the
depth and segments of every `depth_every`-th), `debug` (depth and segments of every frame, and
the objects during mapping).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from backend.ingest.posed_frame import PosedFrame
from backend.mapping.objects import MapObject
from backend.perception.base import Detection
from shared.errors import ConfigError

VizLevel = Literal["summary", "review", "debug"]
VIZ_LEVELS: tuple[str, ...] = ("summary", "review", "debug")


@dataclass
class VizConfig:
    """What goes into the run's Rerun recording."""

    enabled: bool = True
    """Write RUN/<name>.rrd."""
    level: VizLevel = "review"
    """summary: final map, graph and review, no camera images; review: also the colour image of
    every processed frame and depth + segments every `depth_every` frames; debug: depth + segments
    of every frame and the fused objects during mapping."""
    depth_every: int = 10
    """At level review: log the depth and segment images of every n-th processed frame."""
    jpeg_quality: int = 80
    """JPEG quality of the logged colour images (1-100)."""
    max_points_per_object: int = 4000
    """Points of one object logged at most (evenly subsampled beyond that)."""
    debug_objects_every: int = 10
    """At level debug: log the fused objects every n processed frames."""
    spawn_viewer: bool = False
    """Also stream to a Rerun viewer started on this machine."""

    def __post_init__(self) -> None:
        if self.level not in VIZ_LEVELS:
            raise ConfigError(f"VizConfig.level must be one of {VIZ_LEVELS}, got {self.level!r}")
        if self.depth_every < 1 or self.debug_objects_every < 1 or self.max_points_per_object < 1:
            raise ConfigError("VizConfig.depth_every, debug_objects_every and max_points_per_object must be >= 1")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"VizConfig.jpeg_quality must be in 1..100, got {self.jpeg_quality}")


# Line and point sizes in screen points (Rerun reads a negative radius so): a room of 2 m and an
# office of 15 m then read alike at any zoom, where metric radii swamp a small scene.
POINT_RADIUS = -1.5
LINE_RADIUS = -1.0


def object_color(object_id: int) -> np.ndarray:
    """A stable, distinct RGB colour per object id (golden-ratio hue walk)."""
    import colorsys

    hue = (object_id * 0.618033988749895) % 1.0
    return (np.array(colorsys.hsv_to_rgb(hue, 0.75, 0.95)) * 255).astype(np.uint8)


def subsample(points: np.ndarray, most: int) -> np.ndarray:
    """Every n-th row so that at most `most` remain (deterministic: no random choice)."""
    return points if len(points) <= most else points[:: int(np.ceil(len(points) / most))]


def depth_png(depth_m: np.ndarray) -> bytes:
    """Depth in metres as a 16-bit PNG of millimetres (0 = no depth), about a third of the raw size."""
    import cv2

    mm = np.nan_to_num(depth_m, nan=0.0, posinf=0.0, neginf=0.0) * 1000.0
    ok, png = cv2.imencode(".png", np.clip(np.rint(mm), 0, 65535).astype(np.uint16))
    if not ok:
        raise RuntimeError("OpenCV could not encode a depth image as PNG")
    return png.tobytes()


def viewer_on_path() -> None:
    """Rerun's spawn() looks for the `rerun` viewer on PATH only; a venv's sits beside its Python,
    which is not on PATH when the command is run as .venv/bin/rag3dsg. Put it there."""
    import os
    import shutil
    import sys

    beside = Path(sys.executable).parent
    if shutil.which("rerun") is None and (beside / "rerun").is_file():
        os.environ["PATH"] = f"{beside}{os.pathsep}{os.environ.get('PATH', '')}"


def png_image(rgb: np.ndarray):
    """An RGB image as a lossless PNG for Rerun: for renders (flat colours compress well, and
    the review shows exactly the pixels a provider was given)."""
    import cv2
    import rerun as rr

    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError("OpenCV could not encode an image as PNG")
    return rr.EncodedImage(contents=png.tobytes(), media_type="image/png")


class RerunLog:
    """A Rerun recording stream saved to `path`."""

    def __init__(self, path: Path, config: VizConfig, application_id: str = "rag3dsg", recording_name: str = "map",
                 default_blueprint=None) -> None:
        import rerun as rr

        self.rr = rr
        self.config = config
        self.path = Path(path)
        self.stream = rr.RecordingStream(application_id)
        self.stream.send_recording_name(recording_name)
        if config.spawn_viewer:
            viewer_on_path()
            self.stream.spawn(default_blueprint=default_blueprint)
        self.stream.save(str(self.path), default_blueprint=default_blueprint)
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._trajectory: list[np.ndarray] = []
        self._processed = 0

    def _time(self, frame: PosedFrame) -> None:
        self.stream.set_time("frame", sequence=frame.index)
        self.stream.set_time("capture_time", timestamp=frame.stamp_ns * 1e-9)

    def log_frame(self, frame: PosedFrame, detections: Sequence[Detection]) -> None:
        """The camera pose of every processed frame; its images as the level asks."""
        rr, s, level = self.rr, self.stream, self.config.level
        self._time(frame)
        pose = frame.T_map_camera
        self._trajectory.append(pose.translation.copy())
        self._processed += 1
        if level == "summary":
            return
        s.log("world/camera", rr.Transform3D(translation=pose.translation, quaternion=pose.quat_xyzw()))
        k = frame.intrinsics
        s.log("world/camera/image", rr.Pinhole(image_from_camera=k.matrix(), resolution=[k.width, k.height],
                                               camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3))
        s.log("world/camera/image/rgb", rr.Image(frame.rgb).compress(jpeg_quality=self.config.jpeg_quality))
        if level == "debug" or (self._processed - 1) % self.config.depth_every == 0:
            s.log("world/camera/image/depth", rr.EncodedDepthImage(depth_png(frame.depth_m), media_type="image/png"))
            # no `meter`: the viewer reads 16-bit depth as millimetres by default, and the
            # archetype's docs disagree with each other on which way the factor goes
            segments = np.zeros(frame.depth_m.shape, dtype=np.uint8 if len(detections) < 256 else np.uint16)
            for i, det in enumerate(detections, start=1):
                segments[det.mask & (segments == 0)] = i
            s.log("world/camera/image/segments", rr.SegmentationImage(segments))

    def log_mapping(self, objects: Sequence[MapObject], frame: PosedFrame) -> None:
        """Debug level: the objects as fusion holds them now, every `debug_objects_every` frames."""
        if self.config.level != "debug" or (self._processed - 1) % self.config.debug_objects_every != 0:
            return
        rr, s = self.rr, self.stream
        self._time(frame)
        s.log("mapping/objects", rr.Clear(recursive=True))
        for obj in objects:
            s.log(f"mapping/objects/{obj.id}", rr.Points3D(subsample(obj.points, self.config.max_points_per_object),
                                                           colors=object_color(obj.id), radii=POINT_RADIUS))

    def log_trajectory(self) -> None:
        """The camera path of the whole capture, once (static)."""
        if len(self._trajectory) > 1:
            self.stream.log("world/trajectory", self.rr.LineStrips3D([np.array(self._trajectory)], colors=[[255, 200, 0]],
                                                                    radii=-2.0), static=True)

    def log_final_map(self, objects: Sequence[MapObject]) -> None:
        """The map as mapping ended (static): each object's points in their colours and a box
        labelled with its majority detector label (`rag3dsg map`; a build logs its graph instead)."""
        rr, s = self.rr, self.stream
        for obj in objects:
            keep = subsample(np.arange(len(obj.points)), self.config.max_points_per_object)
            colors = obj.colors[keep] if obj.colors is not None and len(obj.colors) == len(obj.points) else object_color(obj.id)
            s.log(f"world/map/{obj.id}", rr.Points3D(obj.points[keep], colors=colors, radii=POINT_RADIUS), static=True)
            label = obj.labels.most_common(1)[0][0] if obj.labels else "unlabelled"
            s.log(f"world/map/{obj.id}/box", rr.Boxes3D(centers=[obj.center()], sizes=[np.maximum(obj.extent(), 1e-3)],
                                                        colors=[object_color(obj.id)], labels=[f"{obj.id}: {label}"],
                                                        show_labels=True), static=True)

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()

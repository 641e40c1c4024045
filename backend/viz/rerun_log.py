"""Everything the backend shows in Rerun, logged as it happens and saved as the run's .rrd.

Entity layout (one recording per run):

    world                          map frame, z up
    world/camera                   the camera pose per frame (Transform3D) and its Pinhole
    world/camera/image/rgb         the colour image
    world/camera/image/depth       the depth image (metres)
    world/camera/image/segments    the frame's segments (SegmentationImage: one class per segment)
    world/trajectory               the camera path so far
    world/objects/<id>             each fused object's points, coloured by its id
    world/objects/<id>/box         its bounding box and label

Timelines: `frame` (index in the capture) and `capture_time` (the colour stamp).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from backend.ingest.posed_frame import PosedFrame
from backend.mapping.objects import MapObject
from backend.perception.base import Detection


@dataclass
class VizConfig:
    """What goes into the run's Rerun recording."""

    enabled: bool = True
    """Write RUN/<name>.rrd."""
    log_images_every: int = 1
    """Log the colour, depth and segment images of every n-th processed frame (the pose of every frame)."""
    log_objects_every: int = 10
    """Log the current fused objects every n processed frames (and always at the end)."""
    max_points_per_object: int = 20000
    """Points of one object logged at most (evenly subsampled beyond that)."""
    spawn_viewer: bool = False
    """Also stream to a Rerun viewer started on this machine."""


def object_color(object_id: int) -> np.ndarray:
    """A stable, distinct RGB colour per object id (golden-ratio hue walk)."""
    import colorsys

    hue = (object_id * 0.618033988749895) % 1.0
    return (np.array(colorsys.hsv_to_rgb(hue, 0.75, 0.95)) * 255).astype(np.uint8)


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
            self.stream.spawn()
        self.stream.save(str(self.path), default_blueprint=default_blueprint)
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._trajectory: list[np.ndarray] = []
        self._processed = 0

    def _time(self, frame: PosedFrame) -> None:
        self.stream.set_time("frame", sequence=frame.index)
        self.stream.set_time("capture_time", timestamp=frame.stamp_ns * 1e-9)

    def log_frame(self, frame: PosedFrame, detections: Sequence[Detection]) -> None:
        rr, s = self.rr, self.stream
        self._time(frame)
        pose = frame.T_map_camera
        s.log("world/camera", rr.Transform3D(translation=pose.translation, quaternion=pose.quat_xyzw()))
        k = frame.intrinsics
        s.log("world/camera/image", rr.Pinhole(image_from_camera=k.matrix(), resolution=[k.width, k.height],
                                               camera_xyz=rr.ViewCoordinates.RDF))
        self._trajectory.append(pose.translation.copy())
        if len(self._trajectory) > 1:
            s.log("world/trajectory", rr.LineStrips3D([np.array(self._trajectory)], colors=[[255, 200, 0]]))
        if self._processed % max(self.config.log_images_every, 1) == 0:
            s.log("world/camera/image/rgb", rr.Image(frame.rgb).compress(jpeg_quality=85))
            s.log("world/camera/image/depth", rr.DepthImage(frame.depth_m, meter=1.0))
            segments = np.zeros(frame.depth_m.shape, dtype=np.uint16)
            for i, det in enumerate(detections, start=1):
                segments[det.mask & (segments == 0)] = i
            s.log("world/camera/image/segments", rr.SegmentationImage(segments))
        self._processed += 1

    def log_objects(self, objects: Sequence[MapObject], frame: PosedFrame | None = None, final: bool = False) -> None:
        rr, s = self.rr, self.stream
        if frame is not None:
            self._time(frame)
        if not final and (self._processed - 1) % max(self.config.log_objects_every, 1) != 0:
            return
        s.log("world/objects", rr.Clear(recursive=True))
        for obj in objects:
            points = obj.points
            if len(points) > self.config.max_points_per_object:
                points = points[:: int(np.ceil(len(points) / self.config.max_points_per_object))]
            color = object_color(obj.id)
            s.log(f"world/objects/{obj.id}", rr.Points3D(points, colors=color, radii=0.004))
            label = obj.labels.most_common(1)[0][0] if obj.labels else f"object {obj.id}"
            s.log(f"world/objects/{obj.id}/box", rr.Boxes3D(centers=[obj.center()], sizes=[np.maximum(obj.extent(), 1e-3)],
                                                              colors=[color], labels=[f"{obj.id}: {label}"]))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()

"""`rag3dsg view CAPTURE|RUN [--save FILE.rrd]`: a capture or a run in the Rerun viewer.

A run directory (`rag3dsg build` or `map`) holds its recording already: graph.rrd (else map.rrd)
opens as it is, with the blueprint it was written with. A capture (a rosbag2 directory of MCAP
files, or one .mcap file) goes through Rerun's own MCAP importer (rerun.chunk.McapReader, what
`rerun mcap convert` runs) into one recording, with `capture_blueprint()` as its layout.

What that importer (rerun-sdk 0.41) makes of the capture's ROS 2 messages:

    /tf, /tf_static (TFMessage)   Transform3D rows on the entities /tf and /tf_static, one per
                                  transform, parent_frame / child_frame = the frame ids: named
                                  frames, as in ROS. They are not static in Rerun: a transform
                                  holds from its stamp on.
    CameraInfo                    Pinhole from parent_frame = header.frame_id to child_frame =
                                  frame_id + "_image_plane" (K and the resolution; no distortion).
    CompressedImage, Image        EncodedImage / DepthImage (16UC1: millimetres, the viewer's
                                  default depth meter for integers is 1000) in CoordinateFrame
                                  frame_id + "_image_plane": an image lands on its pinhole only
                                  when it shares camera_info's frame_id.
    Imu                           Scalars (gyroscope, accelerometer x y z) in frame imu_link.
    PoseStamped                   InstancePoses3D in its header's frame.
    Odometry, DiagnosticArray     kept as undecoded message structs: no transform from odometry.

Timelines: message_log_time (when the agent received it), message_publish_time (the capture
stamp, as in the header) and ros2_timestamp (the header stamp, only on messages with a Header:
/tf has none, so a view on that timeline has no transforms). Entities without a CoordinateFrame
sit in implicit frames named tf#/<entity path>, which the named TF frames never reach: Rerun's
automatic layout puts a 2D view at "/" and reports "No transform path from
camera_color_optical_frame_image_plane to tf#/...". So the blueprint names every view's target
frame (map for the 3D view, the image plane for the 2D views) and opens on message_publish_time.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Optional

from tyro.conf import Positional, arg

from shared import frames, topics
from shared.capture.layout import METADATA_FILE, capture_files
from shared.atomic_file import atomic_path
from shared.errors import ConfigError, InputError

log = logging.getLogger(__name__)

IMAGE_PLANE = f"{frames.CAMERA_OPTICAL}_image_plane"
"""The frame Rerun's importer gives the colour and depth images (their frame_id + "_image_plane")."""
TIMELINE = "message_publish_time"
"""The capture stamp: the one timeline every topic, /tf included, is on."""
RUN_RECORDINGS = ("graph.rrd", "map.rrd")
"""A run directory's recording, first found first (`rag3dsg build` writes graph.rrd, `rag3dsg map` map.rrd)."""
APPLICATION_ID = "rag3dsg_capture"
"""Rerun application id of a capture's recording (the viewer keeps one blueprint per application)."""


@dataclass(kw_only=True)
class ViewConfig:
    """`rag3dsg view CAPTURE|RUN [--save FILE.rrd]`: open a capture or a run in the Rerun viewer."""

    path: Positional[Annotated[Path, arg(metavar="CAPTURE|RUN")]]
    """A capture (a directory of MCAP files, or one .mcap file), a run directory (holds graph.rrd or map.rrd) or an .rrd file."""
    save: Optional[Path] = None
    """Write the recording to this .rrd file instead of opening the viewer (a run's recording is copied)."""
    port: int = 9876
    """Port of the Rerun viewer to open; a viewer already listening there gets the recording."""

    def __post_init__(self) -> None:
        if self.save is not None and self.save.suffix != ".rrd":
            raise ConfigError(f"--save must name an .rrd file, got {self.save}")
        if not 0 < self.port < 65536:
            raise ConfigError(f"--port must be between 1 and 65535, got {self.port}")


@dataclass
class ViewSource:
    """What `rag3dsg view` found at its path."""

    kind: Literal["run", "recording", "capture"]
    """'run' (a run directory's recording), 'recording' (an .rrd file) or 'capture' (MCAP files)."""
    files: list[Path]
    """The recording (run, recording) or the capture's MCAP files in order."""


def find_source(path: Path) -> ViewSource:
    """Classify `path` as a run directory, an .rrd file or a capture; a clear error otherwise."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no such capture or run directory: {path}")
    if path.is_file():
        if path.suffix == ".rrd":
            return ViewSource("recording", [path])
        if path.suffix == ".mcap":
            return ViewSource("capture", [path])
        raise InputError(f"{path} is neither an .mcap capture file nor an .rrd recording")
    for name in RUN_RECORDINGS:
        if (path / name).is_file():
            return ViewSource("run", [path / name])
    if (path / METADATA_FILE).is_file() or any(path.glob("*.mcap")):
        files = capture_files(path)
        missing = [f for f in files if not f.is_file()]
        if missing:
            raise InputError(f"capture {path}: {missing[0].name} is listed in {METADATA_FILE} but missing")
        if not files:
            raise InputError(f"capture {path} has no .mcap files")
        return ViewSource("capture", files)
    raise InputError(f"{path} is neither a capture (metadata.yaml, .mcap files) nor a run directory "
                     f"({' or '.join(RUN_RECORDINGS)})")


def capture_blueprint():
    """The capture layout: a 3D view in the map frame (the TF tree's axes, the camera frustum with
    the colour image, the depth as a point cloud), the colour and depth images, the IMU plots."""
    import rerun as rr
    import rerun.blueprint as rrb

    def image_view(name: str, topic: topics.Topic):
        return rrb.Spatial2DView(name=name, origin=topic.name, contents=[topic.name, topics.CAMERA_INFO.name],
                                 spatial_information=rrb.SpatialInformation(target_frame=IMAGE_PLANE))

    def axes():  # each TF frame's axes and name
        return rr.TransformAxes3D(0.25, show_frame=True).visualizer()

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="TF tree, camera and depth (map frame)", origin="/",
                # The simulator's instance ids are a 16-bit image too: the importer makes them a depth image.
                contents=["/**", f"- {topics.SIM_INSTANCE.name}"],
                # ROS's map frame is x forward, y left, z up (REP 103).
                spatial_information=rrb.SpatialInformation(target_frame=frames.MAP, show_axes=True,
                                                           axes=rr.ViewCoordinates.FLU),
                overrides={topics.TF.name: axes(), topics.TF_STATIC.name: axes()},
            ),
            rrb.Vertical(
                image_view("colour", topics.COLOR_IMAGE),
                image_view("depth", topics.DEPTH_IMAGE),
                rrb.TimeSeriesView(name="IMU (gyroscope rad/s, accelerometer m/s²)", origin=topics.IMU.name),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
    )


def _send_capture(files: list[Path], recording) -> None:
    import rerun as rr
    from rerun.chunk import McapReader

    for file in files:
        # recover: a file whose footer was never written (a crash) still opens, as far as it is whole.
        rr.send_chunks(McapReader(file, recover=True).stream(), recording=recording)


def save_capture_recording(files: list[Path], out: Path, name: str) -> None:
    """The capture's MCAP files through Rerun's importer into the .rrd `out`, with the capture blueprint."""
    import rerun as rr

    recording = rr.RecordingStream(APPLICATION_ID)
    recording.save(str(out), default_blueprint=capture_blueprint())
    recording.send_recording_name(name)
    try:
        _send_capture(files, recording)
        recording.flush()
    finally:
        recording.disconnect()


def _open_in_viewer(source: ViewSource, name: str, port: int) -> None:
    if source.kind == "capture":
        import rerun as rr

        from backend.viz.rerun_log import viewer_on_path

        viewer_on_path()
        recording = rr.RecordingStream(APPLICATION_ID)
        recording.spawn(port=port, default_blueprint=capture_blueprint())
        recording.send_recording_name(name)
        try:
            _send_capture(source.files, recording)
            recording.flush()
        finally:
            recording.disconnect()
    else:  # the viewer reads the file itself (handing it to a viewer already on the port)
        subprocess.Popen([sys.executable, "-m", "rerun", "--port", str(port), str(source.files[0])],
                         start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _save(source: ViewSource, name: str, out: Path) -> None:
    out = Path(out)
    if any(out.resolve() == f.resolve() for f in source.files):
        raise ConfigError(f"--save {out} is the recording being viewed; choose another file")
    with atomic_path(out) as partial:  # a failure leaves an earlier file at `out` as it was
        if source.kind == "capture":
            save_capture_recording(source.files, partial, name)
        else:
            shutil.copyfile(source.files[0], partial)


def view(config: ViewConfig) -> ViewSource:
    """Open config.path in the viewer, or write its recording to config.save; returns what was found."""
    source = find_source(config.path)
    name = Path(config.path).resolve().name
    if config.save is not None:
        _save(source, name, config.save)
    else:
        _open_in_viewer(source, name, config.port)
    return source

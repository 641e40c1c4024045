"""Captures open in Rerun with working camera views: `rag3dsg view CAPTURE --save FILE.rrd` runs
Rerun's own MCAP importer; the recording is read back and every frame an image, the depth, the
pinhole, the IMU, a pose or the odometry names must have one transform path to `map`, with
transforms that agree with the capture's poses.

The checks read only what Rerun made of the capture (Transform3D parent/child pairs on /tf and
/tf_static, Pinhole parent/child, CoordinateFrame, the odometry's undecoded struct), never the
product's frame list, so a frame the writers forget shows up as unreachable.
"""

from __future__ import annotations

import shutil
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from mcap.reader import make_reader

from backend.cli import main as rag3dsg
from backend.viz.capture_view import IMAGE_PLANE, TIMELINE
from shared import frames, topics
from shared.camera import CameraIntrinsics
from shared.capture.layout import capture_files
from shared.se3 import Pose
from shared.sim.pipeline import SimConfig
from tests.sim_util import record_sim_capture

rerun_chunk = pytest.importorskip("rerun.chunk")

ROOT = frames.MAP


@dataclass
class Recording:
    """What a .rrd holds, by entity: each row's time on TIMELINE and its component values."""

    rows: dict[str, list[tuple[int | None, dict[str, object]]]] = field(default_factory=lambda: defaultdict(list))
    blueprint: dict[str, list[object]] = field(default_factory=lambda: defaultdict(list))
    """Blueprint component -> every value it has (e.g. 'SpatialInformation:target_frame')."""

    def values(self, entity: str, component: str) -> list[object]:
        return [row[component] for _, row in self.rows[entity] if row.get(component) is not None]

    def edges(self) -> dict[tuple[str, str], list[tuple[int, Pose | None]]]:
        """(parent, child) -> [(time, T_parent_child)] from the TF entities; the pinhole's edge has no Pose."""
        out: dict[tuple[str, str], list[tuple[int, Pose | None]]] = defaultdict(list)
        for entity in (topics.TF.name, topics.TF_STATIC.name):
            for time, row in self.rows[entity]:
                if row.get("Transform3D:child_frame") is None:
                    continue
                (parent,), (child,) = row["Transform3D:parent_frame"], row["Transform3D:child_frame"]
                (translation,), (quaternion,) = row["Transform3D:translation"], row["Transform3D:quaternion"]
                out[(parent, child)].append((time, Pose.from_xyzw(translation, quaternion)))
        for time, row in self.rows[topics.CAMERA_INFO.name]:
            if row.get("Pinhole:child_frame") is not None:
                out[(row["Pinhole:parent_frame"][0], row["Pinhole:child_frame"][0])].append((time, None))
        return {key: sorted(value, key=lambda item: item[0]) for key, value in out.items()}

    def referenced_frames(self) -> dict[str, set[str]]:
        """frame -> the entities whose data is in it (CoordinateFrame, the pinhole's parent, and
        the header frame_id / child_frame_id of messages Rerun kept as structs, e.g. the odometry)."""
        out: dict[str, set[str]] = defaultdict(set)
        for entity, rows in self.rows.items():
            for _, row in rows:
                for component, value in row.items():
                    if value is None:
                        continue
                    if component in ("CoordinateFrame:frame", "Pinhole:parent_frame"):
                        out[value[0]].add(entity)
                    elif component.endswith(":message"):
                        for message in value:
                            for frame in (message.get("header", {}).get("frame_id"), message.get("child_frame_id")):
                                if frame:
                                    out[frame].add(entity)
        return out


def read_recording(rrd: Path) -> Recording:
    reader = rerun_chunk.RrdReader(rrd)
    (recording_store,) = reader.recordings()
    (blueprint_store,) = reader.blueprints()
    out = Recording()
    for chunk in reader.stream(store=recording_store):
        batch = chunk.to_record_batch()
        times = (batch.column(TIMELINE).cast(pa.int64()).to_pylist() if TIMELINE in batch.schema.names
                 else [None] * batch.num_rows)
        columns = {name: batch.column(name).to_pylist() for name in batch.schema.names if ":" in name}
        for i, time in enumerate(times):
            out.rows[chunk.entity_path].append((time, {name: values[i] for name, values in columns.items()}))
    for chunk in reader.stream(store=blueprint_store):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                out.blueprint[name] += [v for row in batch.column(name).to_pylist() if row for v in row]
    return out


def mcap_counts(capture: Path) -> dict[str, int]:
    counts: dict[str, int] = defaultdict(int)
    for file in capture_files(capture):
        with open(file, "rb") as stream:
            summary = make_reader(stream).get_summary()
            for channel_id, n in summary.statistics.channel_message_counts.items():
                counts[summary.channels[channel_id].topic] += n
    return counts


def path_to_root(frame: str, parent_of: dict[str, str]) -> list[str]:
    path = [frame]
    while path[-1] in parent_of:
        path.append(parent_of[path[-1]])
        assert len(path) < 50, f"a cycle in the TF tree: {path}"
    return path


def transform_at(edges, path: list[str], time: int) -> Pose:
    """T_root_frame for path [frame, ..., root], each edge's latest transform at or before `time`
    (what the viewer uses); fails when an edge has none yet."""
    pose = Pose.identity()
    for child, parent in zip(path, path[1:]):
        before = [p for t, p in edges[(parent, child)] if t <= time]
        assert before, f"{parent} -> {child} has no transform at or before {time}"
        pose = before[-1] @ pose
    return pose


def tree_of(recording: Recording) -> tuple[dict, dict[str, str]]:
    """The TF edges and each frame's one parent (a frame with two parents fails: Rerun and TF need a tree)."""
    edges = recording.edges()
    parents: dict[str, set[str]] = defaultdict(set)
    for parent, child in edges:
        parents[child].add(parent)
    two = {child: sorted(p) for child, p in parents.items() if len(p) > 1}
    assert not two, f"frames with more than one parent: {two}"
    return edges, {child: next(iter(p)) for child, p in parents.items()}


def assert_opens_with_working_camera_views(capture: Path, rrd: Path) -> Recording:
    assert rag3dsg(["view", str(capture), "--save", str(rrd)]) == 0
    recording = read_recording(rrd)
    counts = mcap_counts(capture)
    # The colour image, the depth (Rerun draws it as a point cloud through the pinhole) and the pinhole, every message.
    assert len(recording.values(topics.COLOR_IMAGE.name, "EncodedImage:blob")) == counts[topics.COLOR_IMAGE.name] > 0
    assert len(recording.values(topics.DEPTH_IMAGE.name, "DepthImage:buffer")) == counts[topics.DEPTH_IMAGE.name] > 0
    assert len(recording.values(topics.CAMERA_INFO.name, "Pinhole:image_from_camera")) == counts[topics.CAMERA_INFO.name]
    # Both images in the frame the pinhole projects into: camera_info and images share the optical frame.
    for topic in (topics.COLOR_IMAGE, topics.DEPTH_IMAGE):
        assert {f[0] for f in recording.values(topic.name, "CoordinateFrame:frame")} == {IMAGE_PLANE}, topic.name
    edges, parent_of = tree_of(recording)
    assert parent_of[IMAGE_PLANE] == frames.CAMERA_OPTICAL
    referenced = recording.referenced_frames()
    assert IMAGE_PLANE in referenced and frames.CAMERA_OPTICAL in referenced and ROOT in referenced
    for frame, entities in referenced.items():
        assert path_to_root(frame, parent_of)[-1] == ROOT, f"{frame} (used by {sorted(entities)}) has no path to {ROOT}"
    # The layout names each view's target frame: the viewer's automatic one (a 2D view at "/",
    # frame tf#/) is what reported "No transform path from ..._image_plane".
    assert set(recording.blueprint["SpatialInformation:target_frame"]) == {ROOT, IMAGE_PLANE}
    assert recording.blueprint["TimePanelBlueprint:timeline"] == [TIMELINE]
    return recording


# The edge agent on a synthetic world ----------------------------------------------------------

@pytest.fixture(scope="module")
def agent_capture(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("agent")
    sim = SimConfig(scene="office", seed=3, seconds=1.0, out=root / "sim")
    sim.render.intrinsics = CameraIntrinsics(width=128, height=96, fx=122.8, fy=122.8, cx=64.0, cy=48.0)  # quicker
    return record_sim_capture(sim, root)


@pytest.mark.slow
def test_an_agent_capture_shows_colour_depth_and_cloud_with_every_frame_on_one_tf_tree(agent_capture, tmp_path):
    recording = assert_opens_with_working_camera_views(agent_capture, tmp_path / "capture.rrd")
    referenced = recording.referenced_frames()
    assert referenced[frames.LIO_WORLD] == {topics.LIO_ODOMETRY.name} and frames.LIO_BODY in referenced
    assert referenced[frames.IMU] == {topics.IMU.name}
    edges, parent_of = tree_of(recording)
    assert path_to_root(IMAGE_PLANE, parent_of) == [IMAGE_PLANE, frames.CAMERA_OPTICAL, frames.BASE_LINK, frames.ODOM, ROOT]
    assert path_to_root(frames.LIO_WORLD, parent_of) == [frames.LIO_WORLD, frames.ODOM, ROOT]
    # Every posed colour frame finds its whole chain in the viewer at its own stamp.
    posed_times = [t for t, row in recording.rows[topics.CAMERA_POSE.name] if row.get("InstancePoses3D:translations")]
    assert posed_times
    for time in posed_times:
        transform_at(edges, path_to_root(frames.CAMERA_OPTICAL, parent_of), time)
    # The odometry (body in camera_init) and the TF tree (body under imu_link under base_link) agree.
    odometry = [(t, m) for t, row in recording.rows[topics.LIO_ODOMETRY.name] for m in row.get(f"{topics.LIO_ODOMETRY.msgtype.replace('/', '.')}:message") or []]
    assert len(odometry) == mcap_counts(agent_capture)[topics.LIO_ODOMETRY.name] > 3
    for time, message in odometry:
        pose = message["pose"]["pose"]
        p, q = pose["position"], pose["orientation"]
        T_init_body = Pose.from_xyzw([p["x"], p["y"], p["z"]], [q["x"], q["y"], q["z"], q["w"]])
        via_odometry = transform_at(edges, path_to_root(frames.LIO_WORLD, parent_of), time) @ T_init_body
        via_tree = transform_at(edges, path_to_root(message["child_frame_id"], parent_of), time)
        dt, dr = via_odometry.distance_to(via_tree)
        assert dt < 1e-4 and dr < 1e-4, (time, dt, dr)


# A capture converted from a public dataset -------------------------------------------------------

@pytest.mark.slow
def test_a_converted_7scenes_capture_places_the_camera_on_the_dataset_pose(team_shared, tmp_path):
    source = team_shared / "data" / "7scenes-redkitchen"
    if not (source / "frame-000000.color.jpg").is_file():
        pytest.skip(f"no 7-Scenes frames in {source}")
    excerpt = tmp_path / "redkitchen"  # four frames are enough and convert in a second
    excerpt.mkdir()
    shutil.copy(source / "camera-intrinsics.txt", excerpt)
    for number in (0, 30, 60, 90):
        for kind in ("color.jpg", "depth.png", "pose.txt"):
            shutil.copy(source / f"frame-{number:06d}.{kind}", excerpt)
    capture = tmp_path / "kitchen"
    assert rag3dsg(["convert", "7scenes", str(excerpt), "--out", str(capture), "--no-register-depth"]) == 0
    recording = assert_opens_with_working_camera_views(capture, tmp_path / "kitchen.rrd")
    edges, parent_of = tree_of(recording)
    assert frames.LIO_WORLD in parent_of and frames.LIO_BODY in parent_of  # the agent's whole tree
    poses = [(t, row) for t, row in recording.rows[topics.CAMERA_POSE.name] if row.get("InstancePoses3D:translations")]
    assert len(poses) == 4
    for time, row in poses:
        pose = Pose.from_xyzw(row["InstancePoses3D:translations"][0], row["InstancePoses3D:quaternions"][0])
        dt, dr = transform_at(edges, path_to_root(frames.CAMERA_OPTICAL, parent_of), time).distance_to(pose)
        assert dt < 1e-4 and dr < 1e-4, (time, dt, dr)


# Runs and bad input ---------------------------------------------------------------------------------

def _small_rrd(path: Path) -> None:
    import rerun as rr

    recording = rr.RecordingStream("rag3dsg_test_run")
    recording.save(str(path))
    recording.log("world/points", rr.Points3D(np.zeros((3, 3))), static=True)
    recording.flush()
    recording.disconnect()


def test_view_of_a_run_saves_its_own_recording(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    _small_rrd(run / "map.rrd")
    assert rag3dsg(["view", str(run), "--save", str(tmp_path / "copy.rrd")]) == 0
    assert (tmp_path / "copy.rrd").read_bytes() == (run / "map.rrd").read_bytes()
    _small_rrd(run / "graph.rrd")  # a build's graph.rrd wins over its map.rrd
    assert rag3dsg(["view", str(run), "--save", str(tmp_path / "copy.rrd")]) == 0
    assert (tmp_path / "copy.rrd").read_bytes() == (run / "graph.rrd").read_bytes()


def test_view_refuses_bad_input_in_one_line_and_keeps_earlier_files(tmp_path, capsys):
    earlier = tmp_path / "earlier.rrd"
    earlier.write_bytes(b"an earlier recording")
    (tmp_path / "neither").mkdir()
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  relative_file_paths: [broken_0.mcap]\n")
    run = tmp_path / "run"
    run.mkdir()
    _small_rrd(run / "graph.rrd")
    one_line = [  # user errors: `rag3dsg view: error: ...`, exit 2
        ([str(tmp_path / "missing")], "no such capture or run directory"),
        ([str(tmp_path / "neither")], "neither a capture"),
        ([str(broken)], "broken_0.mcap is listed in metadata.yaml but missing"),
    ]
    for args, message in one_line:
        assert rag3dsg(["view", *args, "--save", str(earlier)]) == 2, args
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert rag3dsg(["view", str(run), "--save", str(run / "graph.rrd")]) == 2
    assert "is the recording being viewed" in capsys.readouterr().err
    assert rag3dsg(["view", str(run), "--save", str(tmp_path / "out.txt")]) == 2  # a usage error, in tyro's box
    assert "--save must name an .rrd file" in capsys.readouterr().err and not (tmp_path / "out.txt").exists()
    assert earlier.read_bytes() == b"an earlier recording"
    assert (run / "graph.rrd").stat().st_size > 0

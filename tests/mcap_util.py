"""Test helper (not a double): records a small, exactly known capture with the real McapRecorder.

Every message is a real ROS 2 message built by shared.messages; the plan below says how many of
each topic there are and which colour frames have poses, so tests can assert exact answers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from shared.capture.recorder import McapRecorder, RecorderConfig
from shared import frames, messages, topics
from shared.camera import CameraIntrinsics
from shared.se3 import Pose
from shared.timeutil import NS_PER_SECOND

T0_NS = 1_700_000_000_000_000_000
WIDTH, HEIGHT = 160, 120


@dataclass
class CapturePlan:
    """What record_capture writes (rates in Hz, times in seconds after T0_NS)."""

    seconds: float = 2.0
    imu_hz: int = 200
    odometry_hz: int = 10
    camera_hz: int = 15
    unposed_every: int = 5
    """Colour frames i with i % unposed_every == unposed_every - 1 get no pose (ERROR status)."""
    warn_every: int = 5
    """Posed frames i with i % warn_every == 2 are reported as IMU-propagated (WARN)."""
    imu_gap_s: tuple[float, float] | None = None
    """IMU samples with stamps in [start, end) are left out."""
    counts: dict[str, int] = field(default_factory=dict)
    """Filled in by record_capture: messages written per topic."""
    color_stamps: list[int] = field(default_factory=list)
    posed_stamps: list[int] = field(default_factory=list)
    status_levels: dict[str, int] = field(default_factory=dict)


INTRINSICS = CameraIntrinsics(width=WIDTH, height=HEIGHT, fx=120.0, fy=120.0, cx=WIDTH / 2, cy=HEIGHT / 2)


def _jpeg(i: int) -> bytes:
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    image[:, :, 1] = (np.arange(WIDTH) * 255 // WIDTH).astype(np.uint8)
    image[: (i * 7) % HEIGHT, :, 2] = 200
    ok, data = cv2.imencode(".jpg", image)
    assert ok
    return data.tobytes()


def planned_messages(plan: CapturePlan) -> list[tuple[int, topics.Topic, bytes, int]]:
    """(log_time_ns, topic, cdr, stamp_ns) of the whole capture, sorted by log time."""
    out: list[tuple[int, topics.Topic, bytes, int]] = []

    def add(topic: topics.Topic, msg, stamp: int, latency_ns: int) -> None:
        out.append((stamp + latency_ns, topic, messages.encode(msg), stamp))
        plan.counts[topic.name] = plan.counts.get(topic.name, 0) + 1

    extrinsics = frames.Extrinsics()
    add(topics.TF_STATIC, messages.tf_message([
        messages.transform_stamped(T0_NS, frames.BASE_LINK, frames.CAMERA_OPTICAL, extrinsics.T_base_camera()),
        messages.transform_stamped(T0_NS, frames.BASE_LINK, frames.IMU, extrinsics.T_base_imu()),
    ]), T0_NS, 1_000_000)
    for i in range(int(plan.seconds * plan.imu_hz)):
        stamp = T0_NS + i * NS_PER_SECOND // plan.imu_hz
        t = (stamp - T0_NS) / NS_PER_SECOND
        if plan.imu_gap_s and plan.imu_gap_s[0] <= t < plan.imu_gap_s[1]:
            continue
        add(topics.IMU, messages.imu(stamp, frames.IMU, [0.0, 0.0, 9.81], [0.0, 0.0, 0.1]), stamp, 2_000_000)
    for i in range(int(plan.seconds * plan.odometry_hz)):
        stamp = T0_NS + i * NS_PER_SECOND // plan.odometry_hz
        pose = Pose.from_xyzw([0.1 * i, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
        add(topics.LIO_ODOMETRY, messages.odometry(stamp, frames.LIO_WORLD, frames.LIO_BODY, pose), stamp, 30_000_000)
        add(topics.TF, messages.tf_message([
            messages.transform_stamped(stamp, frames.MAP, frames.ODOM, Pose.identity()),
            messages.transform_stamped(stamp, frames.ODOM, frames.BASE_LINK, pose),
        ]), stamp, 31_000_000)
    for i in range(int(plan.seconds * plan.camera_hz)):
        stamp = T0_NS + i * NS_PER_SECOND // plan.camera_hz + 1_000_000
        plan.color_stamps.append(stamp)
        add(topics.COLOR_IMAGE, messages.compressed_image(stamp, frames.CAMERA_OPTICAL, "jpeg", _jpeg(i)), stamp, 20_000_000)
        depth = np.full((HEIGHT, WIDTH), 1000 + i, np.uint16)
        add(topics.DEPTH_IMAGE, messages.depth_image_16uc1(stamp, frames.CAMERA_OPTICAL, depth), stamp, 21_000_000)
        add(topics.CAMERA_INFO, messages.camera_info(stamp, frames.CAMERA_OPTICAL, INTRINSICS), stamp, 21_500_000)
        unposed = i % plan.unposed_every == plan.unposed_every - 1
        if unposed:
            level = messages.DiagnosticLevel.ERROR
        else:
            level = messages.DiagnosticLevel.WARN if i % plan.warn_every == 2 else messages.DiagnosticLevel.OK
            plan.posed_stamps.append(stamp)
            pose = Pose.from_xyzw([0.01 * i, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])
            add(topics.CAMERA_POSE, messages.pose_stamped(stamp, frames.MAP, pose), stamp, 60_000_000)
        plan.status_levels[level.name] = plan.status_levels.get(level.name, 0) + 1
        add(topics.CAMERA_POSE_STATUS, messages.diagnostic_array(
            stamp, [messages.Diagnostic(name="camera pose", level=level, message=level.name)]), stamp, 60_500_000)
    out.sort(key=lambda item: item[0])
    return out


def record_capture(output_dir: Path, plan: CapturePlan | None = None, name: str = "cap",
                   **config: object) -> tuple[McapRecorder, CapturePlan]:
    """Record `plan` (default CapturePlan()) into output_dir/name and close the recorder."""
    plan = plan or CapturePlan()
    recorder = McapRecorder(RecorderConfig(output_dir=output_dir, capture_name=name, **config))  # type: ignore[arg-type]
    for log_time, topic, cdr, stamp in planned_messages(plan):
        assert recorder.write(topic, cdr, log_time, stamp)
    recorder.close()
    return recorder, plan

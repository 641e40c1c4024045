"""The edge agent's data flow, in the order samples travel:

    sources (D435 | CH110 | FAST-LIO2 over Zenoh | simulated)      reader threads, never blocked
      -> queues: colour, depth (bounded, oldest dropped and counted); IMU, odometry (never dropped)
      -> clocks: device stamps onto the host clock (CH110 counter, LiDAR clock)
      -> record every sample as it arrives: /imu/data, /lio/odometry + /tf, colour JPEG + camera_info, depth 16UC1,
         and the messages a source built itself (the SCOUT MINI's /chassis/* and /cmd_vel)
      -> pairing: colour with depth within 50 ms (reported in health)
      -> poses: each colour stamp gets the camera pose interpolated between the bracketing
         odometry states (IMU-propagated across gaps), or is flagged unposed
      -> record /camera/pose and /camera/pose_status per colour frame
      -> health: /agent/health and the console, every interval
    and, with stream.enabled, every message the recorder writes is also published on Zenoh
    (edge_agent/sinks/zenoh_publisher.py) and kept findable for backfill queries; after the
    capture closes the end is announced and backfill is served for the linger time.
    ... until stopped (SIGINT/SIGTERM), the sources run dry, or the recorder stops (free disk
    below its hard floor, or a full disk: `CaptureSummary.recording_stopped` says which); then
    everything pending is decided and written (what the recorder still takes) and the capture is
    closed cleanly.

One worker thread does all of this after the queues, so the recorder has a single writer.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2

from edge_agent.config import AgentConfig
from edge_agent.health import HealthMonitor, StreamCounters
from edge_agent.queues import SampleQueue
from edge_agent.sensors.base import (ColorFrame, DepthFrame, ImuSample, OdometrySample, Sample, SensorSource,
                                     TopicMessage)
from shared.capture.disk_watch import ImagePause
from shared.capture.provenance import CaptureOrigin
from shared.capture.recorder import McapRecorder
from edge_agent.sinks.zenoh_publisher import EdgeStreamer, StreamStats
from edge_agent.sync.clock import ClockAligner, ClockAlignConfig
from edge_agent.sync.pairing import ColorDepthPairer
from edge_agent.sync.poses import CameraPoser, PoseEstimate
from shared import frames, messages, topics
from shared.config import save_config
from shared.messages import Diagnostic, DiagnosticLevel
from shared.se3 import Pose
from shared.stream import new_capture_id
from shared.timeutil import wall_clock_ns

log = logging.getLogger(__name__)

_POSE_LEVEL = {"interpolated": DiagnosticLevel.OK, "imu_propagated": DiagnosticLevel.WARN, "unposed": DiagnosticLevel.ERROR}


@dataclass
class CaptureSummary:
    """What a run recorded."""

    capture_dir: Path
    messages_per_topic: dict[str, int]
    dropped: dict[str, int]
    poses: dict[str, int]
    """Colour frames by pose method: interpolated, imu_propagated, unposed."""
    unpaired: dict[str, int] = field(default_factory=dict)
    wall_seconds: float = 0.0
    cpu_seconds: float = 0.0
    """Process CPU time (all threads) during the run."""
    image_latency_ns: list[int] = field(default_factory=list)
    """Per colour/depth frame: host time when written minus its capture stamp (meaningful in real time only)."""
    stream: StreamStats | None = None
    """What the Zenoh streamer published, dropped and backfilled (None when streaming was off)."""
    skipped_low_disk: dict[str, int] = field(default_factory=dict)
    """Per topic, images the recorder did not write while free disk was below its low-water mark."""
    image_pauses: list[ImagePause] = field(default_factory=list)
    """The recorder's low-disk pauses of images (log-time intervals, skipped per topic)."""
    recording_stopped: str = ""
    """Why the recorder stopped before the run ended ('' when it did not): the run ended there too."""
    skipped_after_stop: dict[str, int] = field(default_factory=dict)
    """Per topic, messages still handed to the recorder after it stopped (the queues' remains), not recorded."""


class EdgePipeline:
    """Runs the data flow above for one capture."""

    def __init__(self, config: AgentConfig, sources: Sequence[SensorSource], T_map_odom: Pose | None = None,
                 virtual_time: bool = False) -> None:
        self.config = config
        self.sources = list(sources)
        self.virtual_time = virtual_time
        # The streamer and the devices first: a missing or short stream key, or a device that is not
        # there, fails before a capture directory is made.
        self.streamer = EdgeStreamer(config.robot, config.stream) if config.stream.enabled else None
        for source in self.sources:
            source.require_present()
        self.recorder = McapRecorder(config.recorder)
        # The capture's id (the one its stream carries) in its own metadata.yaml, from the start.
        capture_id = self.streamer.store.capture_id if self.streamer is not None else new_capture_id()
        self.recorder.annotate(CaptureOrigin(config.robot, capture_id).to_custom_data())
        save_config(config, self.recorder.capture_dir / "agent_config.yaml")
        if self.streamer is not None:
            self.streamer.attach(self.recorder)
        # A replay as fast as possible waits for room instead of dropping: no device is waiting.
        self.queues = {
            "color": SampleQueue("color", config.queues.image_capacity // 2, block_when_full=virtual_time),
            "depth": SampleQueue("depth", config.queues.image_capacity // 2, block_when_full=virtual_time),
            "imu": SampleQueue("imu"),
            "odometry": SampleQueue("odometry"),
        }
        if config.base.enabled:  # the SCOUT MINI's messages, never dropped
            self.queues["chassis"] = SampleQueue("chassis")
        self.counters = {name: StreamCounters() for name in self.queues}
        self.imu_clock = ClockAligner(config.imu_clock, name="imu")
        self.lio_clock = ClockAligner(config.lio_clock, name="lio")
        self.camera_clock = ClockAligner(ClockAlignConfig(), name="camera")
        self.pairer = ColorDepthPairer(config.pairing)
        self.poser = CameraPoser(config.poses, T_map_odom=T_map_odom)
        self.T_map_odom = T_map_odom if T_map_odom is not None else config.poses.map_to_odom.pose()
        self.T_body_base = config.poses.extrinsics.T_base_imu().inverse()
        self.health = HealthMonitor(self.recorder.capture_dir, config.health.stale_after_s, config.recorder.min_free_disk_bytes)
        self.pose_counts = {"interpolated": 0, "imu_propagated": 0, "unposed": 0}
        self._image_latency_ns: deque[int] = deque(maxlen=200_000)
        self._wake = threading.Event()
        self._latest_receive_ns = 0
        self._next_health_ns: int | None = None

    # reader threads -> queues ---------------------------------------------------------
    def _on_sample(self, sample: Sample) -> None:
        if isinstance(sample, ColorFrame):
            self.queues["color"].put(sample)
        elif isinstance(sample, DepthFrame):
            self.queues["depth"].put(sample)
        elif isinstance(sample, ImuSample):
            self.queues["imu"].put(sample)
        elif isinstance(sample, OdometrySample):
            self.queues["odometry"].put(sample)
        elif isinstance(sample, TopicMessage):
            self.queues["chassis"].put(sample)
        self._wake.set()

    def _now_ns(self) -> int:
        """The time pending frames are judged at: what has been processed. In real time, when
        nothing is waiting, the wall clock (so frames are still decided if every sensor stops)."""
        if self.virtual_time or any(len(q) for q in self.queues.values()):
            return self._latest_receive_ns
        return max(self._latest_receive_ns, wall_clock_ns())

    # the worker ------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> CaptureSummary:
        started, cpu_started = time.monotonic(), time.process_time()
        stream_stats: StreamStats | None = None
        if self.streamer is not None:
            self.streamer.start()
        self._write_static_tf()
        self._start_sources()
        try:
            while not stop.is_set():
                self._wake.wait(0.05)
                self._wake.clear()
                self._process_queues()
                self._resolve_poses(self.poser.ready(self._now_ns()))
                self._maybe_report_health()
                if self.sources and all(s.finished for s in self.sources) and not any(len(q) for q in self.queues.values()):
                    break
                if self.recorder.stopped_reason:
                    log.error("the recorder stopped (%s): the agent stops too", self.recorder.stopped_reason)
                    break
        finally:
            for source in self.sources:
                source.stop()
            self._process_queues()
            self._resolve_poses(self.poser.flush())
            try:
                self._maybe_report_health(force=True)
                self.recorder.close()
            finally:
                if self.streamer is not None:
                    stream_stats = self.streamer.finish()
        stats = self.recorder.stats()
        return CaptureSummary(
            capture_dir=self.recorder.capture_dir,
            messages_per_topic=dict(stats.messages_per_topic),
            dropped={name: q.stats().dropped for name, q in self.queues.items()},
            poses=dict(self.pose_counts),
            unpaired={"color": self.pairer.stats.color_unmatched, "depth": self.pairer.stats.depth_unmatched},
            wall_seconds=time.monotonic() - started,
            cpu_seconds=time.process_time() - cpu_started,
            image_latency_ns=list(self._image_latency_ns),
            stream=stream_stats,
            skipped_low_disk=dict(stats.skipped_low_disk),
            image_pauses=stats.image_pauses,
            recording_stopped=stats.stopped_reason,
            skipped_after_stop=dict(stats.skipped_after_stop),
        )

    def _start_sources(self) -> None:
        """Start every source. When one fails (a device that went away since require_present), the
        others are stopped and the capture, which holds only the agent's static transforms, is
        closed and removed before the error goes on: a run that never started leaves no capture."""
        try:
            for source in self.sources:
                source.start(self._on_sample)
        except BaseException:
            for source in self.sources:  # stop() is idempotent, and harmless on a source never started
                source.stop()
            self.recorder.close()
            if self.streamer is not None:
                self.streamer.close()
            recorded = self.recorder.stats().messages_per_topic
            if set(recorded) <= {topics.TF_STATIC.name}:  # never a capture with sensor data in it
                shutil.rmtree(self.recorder.capture_dir, ignore_errors=True)
                log.info("removed %s: no source started, nothing was recorded", self.recorder.capture_dir)
            raise

    def _process_queues(self) -> None:
        # Everything waiting, in the order it reached the host: a frame is then never posed
        # before the odometry that arrived ahead of it, however far the worker lags.
        handlers = {"odometry": self._handle_odometry, "imu": self._handle_imu,
                    "color": self._handle_color, "depth": self._handle_depth}
        if "chassis" in self.queues:
            handlers["chassis"] = self._handle_chassis
        waiting = [(sample.host_receive_ns, order, name, sample)
                   for order, name in enumerate(handlers) for sample in self.queues[name].drain()]
        waiting.sort(key=lambda item: (item[0], item[1]))
        for _, _, name, sample in waiting:
            handlers[name](sample)
            if self.virtual_time:
                # Decide after every sample, as a live agent keeping up would: deciding once per
                # batch let the batch size (the machine's load) choose between interpolation
                # and IMU propagation, so two replays of one run gave different captures.
                self._resolve_poses(self.poser.ready(self._now_ns()))
        for name in self.counters:
            self.counters[name].dropped = self.queues[name].stats().dropped

    def _received(self, stream: str, sample: Sample) -> None:
        counters = self.counters[stream]
        counters.received += 1
        counters.last_receive_ns = sample.host_receive_ns
        self._latest_receive_ns = max(self._latest_receive_ns, sample.host_receive_ns)

    def _write(self, stream: str | None, topic: topics.Topic, msg, log_time_ns: int, stamp_ns: int) -> None:
        if self.recorder.write(topic, messages.encode(msg), log_time_ns, stamp_ns) and stream:
            self.counters[stream].written += 1

    def _handle_imu(self, sample: ImuSample) -> None:
        self._received("imu", sample)
        stamp = sample.stamp_ns if sample.stamp_ns is not None else self.imu_clock.update(sample.device_stamp_ns, sample.host_receive_ns)
        sample = dataclasses.replace(sample, stamp_ns=stamp)
        self.poser.add_imu(sample)
        msg = messages.imu(stamp, frames.IMU, sample.linear_acceleration, sample.angular_velocity,
                           orientation_xyzw=sample.orientation_xyzw)
        self._write("imu", topics.IMU, msg, sample.host_receive_ns, stamp)

    def _handle_odometry(self, sample: OdometrySample) -> None:
        self._received("odometry", sample)
        if sample.stamp_ns is not None:
            stamp = sample.stamp_ns
        elif self.config.lio_time_base == "host":
            stamp = sample.device_stamp_ns
        else:
            stamp = self.lio_clock.update(sample.device_stamp_ns, sample.host_receive_ns)
        sample = dataclasses.replace(sample, stamp_ns=stamp)
        self.poser.add_odometry(sample)
        msg = messages.odometry(stamp, sample.frame_id, sample.child_frame_id, sample.pose,
                                sample.linear_velocity, sample.angular_velocity)
        self._write("odometry", topics.LIO_ODOMETRY, msg, sample.host_receive_ns, stamp)
        T_odom_base = sample.pose @ self.T_body_base  # camera_init is odom, body is the IMU
        tf = messages.tf_message([messages.transform_stamped(stamp, parent, child, pose)
                                  for parent, child, pose in frames.moving_transforms(self.T_map_odom, T_odom_base)])
        self._write(None, topics.TF, tf, sample.host_receive_ns, stamp)

    def _handle_chassis(self, sample: TopicMessage) -> None:
        self._received("chassis", sample)
        self._write("chassis", sample.topic, sample.message, sample.host_receive_ns, sample.stamp_ns)

    def _camera_stamp(self, frame: ColorFrame | DepthFrame) -> int:
        if frame.stamp_ns is not None:
            return frame.stamp_ns
        return self.camera_clock.update(frame.device_stamp_ns, frame.host_receive_ns)

    def _handle_color(self, frame: ColorFrame) -> None:
        self._received("color", frame)
        stamp = self._camera_stamp(frame)
        frame = dataclasses.replace(frame, stamp_ns=stamp)
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality])
        if not ok:
            log.error("JPEG encoding failed for colour frame %d", frame.frame_number)
            return
        self._write("color", topics.COLOR_IMAGE, messages.compressed_image(stamp, frames.CAMERA_OPTICAL, "jpeg", jpeg.tobytes()),
                    frame.host_receive_ns, stamp)
        self._image_latency_ns.append(wall_clock_ns() - stamp)
        self._write(None, topics.CAMERA_INFO, messages.camera_info(stamp, frames.CAMERA_OPTICAL, frame.intrinsics),
                    frame.host_receive_ns, stamp)
        for source in self.sources:  # e.g. the synthetic world's ground truth, beside the frame
            for topic, message in source.frame_companions(frame, stamp):
                self._write(None, topic, message, frame.host_receive_ns, stamp)
        self.pairer.push(frame)
        self.poser.submit(stamp)

    def _handle_depth(self, frame: DepthFrame) -> None:
        self._received("depth", frame)
        stamp = self._camera_stamp(frame)
        frame = dataclasses.replace(frame, stamp_ns=stamp)
        self._write("depth", topics.DEPTH_IMAGE, messages.depth_image_16uc1(stamp, frames.CAMERA_OPTICAL, frame.depth_mm),
                    frame.host_receive_ns, stamp)
        self._image_latency_ns.append(wall_clock_ns() - stamp)
        self.pairer.push(frame)

    def _resolve_poses(self, estimates: list[PoseEstimate]) -> None:
        now = self._now_ns()
        for estimate in estimates:
            self.pose_counts[estimate.method] += 1
            if estimate.posed:
                self._write(None, topics.CAMERA_POSE, messages.pose_stamped(estimate.stamp_ns, frames.MAP, estimate.T_map_camera),
                            now, estimate.stamp_ns)
            status = Diagnostic("camera pose", _POSE_LEVEL[estimate.method], estimate.reason or estimate.method, "",
                                {"method": estimate.method, "gap_ms": f"{estimate.gap_ns / 1e6:.1f}"})
            self._write(None, topics.CAMERA_POSE_STATUS,
                        messages.diagnostic_array(estimate.stamp_ns, [status], frame_id=frames.CAMERA_OPTICAL), now, estimate.stamp_ns)

    def _write_static_tf(self) -> None:
        extrinsics = self.config.poses.extrinsics
        now = wall_clock_ns()  # a replay's timeline also starts at the wall clock's now
        tf = messages.tf_message([messages.transform_stamped(now, parent, child, pose)
                                  for parent, child, pose in frames.static_transforms(extrinsics)])
        self.recorder.write(topics.TF_STATIC, messages.encode(tf), now, now)

    def _maybe_report_health(self, force: bool = False) -> None:
        now = self._now_ns()
        if now == 0:
            return
        if self._next_health_ns is None:
            self._next_health_ns = now + int(self.config.health.interval_s * 1e9)
        if not force and now < self._next_health_ns:
            return
        self._next_health_ns = now + int(self.config.health.interval_s * 1e9)
        extra = {
            "poses": {"message": "ok", **{k: str(v) for k, v in self.pose_counts.items()}},
            "pairing": {"message": "ok", "pairs": str(self.pairer.stats.pairs),
                        "color_unmatched": str(self.pairer.stats.color_unmatched),
                        "depth_unmatched": str(self.pairer.stats.depth_unmatched)},
        }
        levels = {"poses": DiagnosticLevel.WARN if self.pose_counts["unposed"] else DiagnosticLevel.OK}
        for clock in (self.imu_clock, self.lio_clock, self.camera_clock):
            health = clock.health()
            if health.samples:
                extra[f"clock {clock.name}"] = {
                    "message": "; ".join(health.messages[-1:]) or "ok",
                    "offset_ms": f"{(health.offset_ns or 0) / 1e6:.3f}", "drift_ppm": f"{health.drift_ppm:.2f}",
                    "steps": str(health.steps),
                }
                levels[f"clock {clock.name}"] = DiagnosticLevel.WARN if health.anomalies else DiagnosticLevel.OK
        if self.streamer is not None:
            stream = self.streamer.stats()
            extra["stream"] = {"message": "connected" if stream.connected else "no Zenoh session",
                               "published": str(stream.published_total), "dropped": str(stream.dropped_total),
                               "queued": str(stream.queued_messages), "backfill_queries": str(stream.backfill.queries),
                               "backfill_messages": str(stream.backfill.messages),
                               **{f"dropped {name}": str(count) for name, count in sorted(stream.dropped.items())}}
            levels["stream"] = DiagnosticLevel.OK if stream.connected else DiagnosticLevel.WARN
        reported = []
        for source in self.sources:  # e.g. the base: battery, errors, command source
            report = source.health_report()
            if report is not None:
                extra[source.name], levels[source.name] = report
                reported.append(f" | {source.name}: {report[0].get('message', '')}")
        depths = {name: len(q) for name, q in self.queues.items()}
        snapshot = self.health.report(now, self.counters, depths, extra, levels)
        self.recorder.write(topics.AGENT_HEALTH, messages.encode(messages.diagnostic_array(now, snapshot.diagnostics)), now, now)
        if self.config.health.console:
            poses = self.pose_counts
            log.info("%s | poses %d ok, %d imu, %d unposed%s", snapshot.line, poses["interpolated"], poses["imu_propagated"],
                     poses["unposed"], "".join(reported))

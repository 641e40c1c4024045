"""The Intel RealSense D435 through pyrealsense2: live camera or recorded-file playback.

`RealSenseCamera` runs an `rs.pipeline` in its own reader thread (`try_wait_for_frames` with
a timeout, so it never blocks forever) and hands every frameset to the processing core in
`realsense_frames` (the same code the tests drive with an `rs.software_device`). Live, it
survives the camera going away: a devices-changed callback from the SDK, or frames stopping
for `reconnect_after_s`, closes the pipeline; the thread then retries every
`retry_interval_s` until the device is back and counts the reconnect. Nothing raises out of
the reader thread; errors are counted in `stats`.

Recordings: this SDK (2.59) plays back both the legacy ROS 1 `.bag` files written by older
`realsense-viewer` / `rs-record` and the ROS 2 `.db3` files it writes itself. They are read
by `realsense_playback.RecordingReader`, not through `rs.pipeline` (which loses frames at the
start of a non-real-time playback; the reasons and measurements are in that module).
pyrealsense2 is imported when a camera or processor is built, not at module import.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edge_agent.sensors.base import DeviceUnavailable, SampleCallback, SensorSource
from edge_agent.sensors.realsense_frames import (
    ProcessedFrameset,
    RealSenseFrameProcessor,
    RealSenseStats,
    depth_units_to_mm,
    import_pyrealsense2,
    intrinsics_from_sdk,
    stamps_from_sdk,
)
from edge_agent.sensors.realsense_playback import RecordingReader
from shared.camera import CameraIntrinsics
from shared.errors import ConfigError

__all__ = [
    "ProcessedFrameset",
    "RealSenseCamera",
    "RealSenseConfig",
    "RealSenseDeviceInfo",
    "RealSenseFrameProcessor",
    "RealSenseNotFoundError",
    "RealSenseStats",
    "depth_units_to_mm",
    "intrinsics_from_sdk",
    "list_devices",
    "stamps_from_sdk",
]

log = logging.getLogger(__name__)


@dataclass
class RealSenseConfig:
    """How to open the D435 (or a recording of one). Depth is always aligned to colour."""

    serial: str | None = None
    """Serial number of the camera to open; None takes the first RealSense found."""
    color_width: int = 640
    """Colour stream width in pixels."""
    color_height: int = 480
    """Colour stream height in pixels."""
    color_fps: int = 30
    """Colour stream rate in Hz."""
    color_format: str = "rgb8"
    """Colour pixel format requested from the SDK (rgb8, bgr8, rgba8 or bgra8; delivered as RGB)."""
    depth_width: int = 640
    """Depth stream width in pixels (before alignment to colour)."""
    depth_height: int = 480
    """Depth stream height in pixels (before alignment to colour)."""
    depth_fps: int = 30
    """Depth stream rate in Hz."""
    global_time: bool = True
    """Set RS2_OPTION_GLOBAL_TIME_ENABLED on every sensor that supports it, so timestamps are
    capture times on the host's wall clock (stamp_ns known); off, they are on the camera clock."""
    playback_file: str | None = None
    """A recording to play once instead of a live camera (.bag from older SDKs and
    realsense-viewer, .db3 from SDK 2.59); its own stream settings apply, not the ones above."""
    playback_real_time: bool = False
    """Play the recording at its recorded rate (True, may drop frames when the consumer is slow,
    like a live camera) or as fast as the consumer takes frames (False: nothing dropped)."""
    frame_queue_size: int = 16
    """RS2_OPTION_FRAMES_QUEUE_SIZE on each live sensor: frames the SDK buffers per stream."""
    color_auto_exposure: bool | None = None
    """Colour auto exposure on/off; None keeps the camera's setting."""
    depth_auto_exposure: bool | None = None
    """Depth (IR) auto exposure on/off; None keeps the camera's setting."""
    emitter_enabled: bool | None = None
    """IR projector on/off (off degrades depth on texture-less walls); None keeps the setting."""
    wait_timeout_ms: int = 1000
    """Longest single wait for a frameset before the reader checks its state again, ms."""
    reconnect_after_s: float = 3.0
    """Live: with no frames for this long the pipeline is restarted (a silent disconnect), s."""
    retry_interval_s: float = 1.0
    """Live: pause between attempts to (re)open the camera, s."""
    require_device_at_start: bool = True
    """start() raises RealSenseNotFoundError when no matching camera is present; False keeps
    retrying in the background instead (the camera may be plugged in later)."""

    def __post_init__(self) -> None:
        for name in ("color_width", "color_height", "color_fps", "depth_width", "depth_height", "depth_fps",
                     "frame_queue_size", "wait_timeout_ms"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"RealSenseConfig.{name} must be positive, got {getattr(self, name)!r}")
        if self.color_format not in ("rgb8", "bgr8", "rgba8", "bgra8"):
            raise ConfigError(f"RealSenseConfig.color_format must be rgb8, bgr8, rgba8 or bgra8, got {self.color_format!r}")
        if self.reconnect_after_s <= 0 or self.retry_interval_s <= 0:
            raise ConfigError(
                f"RealSenseConfig.reconnect_after_s and retry_interval_s must be positive, got "
                f"{self.reconnect_after_s!r} and {self.retry_interval_s!r}")


@dataclass(frozen=True)
class RealSenseDeviceInfo:
    """One RealSense device the SDK sees."""

    name: str
    serial: str
    usb_type: str
    firmware: str

    def __str__(self) -> str:
        return f"{self.name} serial {self.serial} (USB {self.usb_type or '?'}, firmware {self.firmware or '?'})"


class RealSenseNotFoundError(RuntimeError, DeviceUnavailable):
    """No camera matches the config: the message names the serial asked for and those present."""


def list_devices(context: Any = None) -> list[RealSenseDeviceInfo]:
    """The RealSense devices `context` (default: a new rs.context) sees."""
    rs = import_pyrealsense2()
    context = context if context is not None else rs.context()
    return [_device_info(rs, d) for d in context.query_devices()]


def _device_info(rs: Any, device: Any) -> RealSenseDeviceInfo:
    def info(key: Any) -> str:
        return str(device.get_info(key)) if device.supports(key) else ""
    return RealSenseDeviceInfo(info(rs.camera_info.name), info(rs.camera_info.serial_number),
                               info(rs.camera_info.usb_type_descriptor), info(rs.camera_info.firmware_version))


class RealSenseCamera(SensorSource):
    """The D435 (live, or a recording played back) as a SensorSource of ColorFrame + DepthFrame.

    `context` is the rs.context to find devices in (default: a new one); tests pass one with
    a recording loaded into it to stand in for a connected camera.
    """

    name = "realsense"

    def __init__(self, config: RealSenseConfig, context: Any = None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        super().__init__()
        self.config = config
        self.stats: RealSenseStats = RealSenseStats()
        self._rs = import_pyrealsense2()
        self._context = context if context is not None else self._rs.context()
        self._clock_ns = clock_ns
        self._processor = RealSenseFrameProcessor(stats=self.stats)
        self._pipeline: Any = None
        self._device: Any = None
        self._reader: RecordingReader | None = None
        self._device_lost = threading.Event()
        self._finished = threading.Event()
        self._ever_connected = False
        self._thread: threading.Thread | None = None
        self.intrinsics: CameraIntrinsics | None = None
        """Colour intrinsics of the open stream (depth is aligned to them)."""
        self.device_info: RealSenseDeviceInfo | None = None
        if config.playback_file is not None and not Path(config.playback_file).is_file():
            raise FileNotFoundError(f"RealSense playback file not found: {config.playback_file}")

    @property
    def playback(self) -> bool:
        return self.config.playback_file is not None

    @property
    def finished(self) -> bool:
        return self._finished.is_set()

    @property
    def depth_scale_m(self) -> float | None:
        return self._processor.depth_scale_m

    # lifecycle ---------------------------------------------------------------------------
    def require_present(self) -> None:
        """RealSenseNotFoundError when no matching camera is connected (live, require_device_at_start only)."""
        if not self.playback and self.config.require_device_at_start:
            self._rs_config()

    def start(self, callback: SampleCallback) -> None:
        if self._thread is not None:
            raise RuntimeError("RealSenseCamera already started")
        self._stop.clear()
        if not self.playback:
            self._context.set_devices_changed_callback(self._on_devices_changed)
        try:
            self._open()
        except RuntimeError as exc:  # RealSenseNotFoundError included
            if self.playback or self.config.require_device_at_start:
                raise
            self._record_error(f"{exc}; retrying every {self.config.retry_interval_s} s")
        self._thread = threading.Thread(target=self._run, args=(callback,), name="realsense", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._thread = None
        self._close()

    # opening -----------------------------------------------------------------------------
    def _rs_config(self) -> Any:
        rs, cfg = self._rs, self._rs.config()
        c = self.config
        present = list_devices(self._context)
        wanted = [d for d in present if c.serial is None or d.serial == c.serial]
        if not wanted:
            asked = f"with serial {c.serial!r}" if c.serial else "at all"
            seen = "; ".join(str(d) for d in present) or "none"
            raise RealSenseNotFoundError(
                f"no RealSense camera found {asked} (devices present: {seen}); check the USB 3 cable "
                "and the udev rules (deploy/jetson/realsense.md), or record without it: --camera none")
        cfg.enable_device(wanted[0].serial)
        cfg.enable_stream(rs.stream.color, c.color_width, c.color_height, getattr(rs.format, c.color_format), c.color_fps)
        cfg.enable_stream(rs.stream.depth, c.depth_width, c.depth_height, rs.format.z16, c.depth_fps)
        return cfg

    def _open(self) -> None:
        if self.playback:
            self._open_recording()
            return
        rs = self._rs
        cfg = self._rs_config()
        pipeline = rs.pipeline(self._context)
        # Options must be set before streaming starts: resolve picks the same device start will.
        self._apply_options(cfg.resolve(rs.pipeline_wrapper(pipeline)).get_device())
        profile = pipeline.start(cfg)
        device = profile.get_device()
        self._pipeline, self._device = pipeline, device
        self._opened(device, device.first_depth_sensor(), profile.get_stream(rs.stream.color))

    def _open_recording(self) -> None:
        reader = RecordingReader(str(self.config.playback_file), real_time=self.config.playback_real_time,
                                 queue_size=max(64, self.config.frame_queue_size))
        self._reader = reader
        self._opened(reader.device, reader.depth_sensor, reader.color_profile)

    def _opened(self, device: Any, depth_sensor: Any, color_profile: Any) -> None:
        self._processor.depth_scale_m = float(depth_sensor.as_depth_sensor().get_depth_scale())
        self._processor.reset_frame_numbers()
        self.intrinsics = intrinsics_from_sdk(color_profile.as_video_stream_profile().get_intrinsics())
        self.device_info = _device_info(self._rs, device)
        self._device_lost.clear()
        if self._ever_connected:
            self.stats.reconnects += 1
        self._ever_connected = True
        self.stats.connected = True
        log.info("RealSense %s open: depth scale %.6g m, colour %dx%d", self.device_info,
                 self._processor.depth_scale_m, self.intrinsics.width, self.intrinsics.height)

    def _apply_options(self, device: Any) -> None:
        rs, c = self._rs, self.config
        wanted = [(rs.option.global_time_enabled, float(c.global_time), None),
                  (rs.option.frames_queue_size, float(c.frame_queue_size), None)]
        if c.emitter_enabled is not None:
            wanted.append((rs.option.emitter_enabled, float(c.emitter_enabled), "depth"))
        if c.color_auto_exposure is not None:
            wanted.append((rs.option.enable_auto_exposure, float(c.color_auto_exposure), "color"))
        if c.depth_auto_exposure is not None:
            wanted.append((rs.option.enable_auto_exposure, float(c.depth_auto_exposure), "depth"))
        for sensor in device.query_sensors():
            kind = "depth" if sensor.is_depth_sensor() else "color" if sensor.is_color_sensor() else "other"
            for option, value, only in wanted:
                if (only is not None and only != kind) or not sensor.supports(option):
                    continue
                try:
                    if not sensor.is_option_read_only(option):
                        sensor.set_option(option, value)
                except RuntimeError as exc:
                    self._record_error(f"could not set {option} on the {kind} sensor: {exc}")

    def _close(self) -> None:
        pipeline, self._pipeline, self._device = self._pipeline, None, None
        reader, self._reader = self._reader, None
        self.stats.connected = False
        if reader is not None:
            reader.close()
        if pipeline is not None:
            try:
                pipeline.stop()
            except RuntimeError as exc:  # already stopped, or the device is gone
                log.debug("RealSense pipeline stop: %s", exc)

    def _on_devices_changed(self, event: Any) -> None:
        device = self._device
        try:
            if device is not None and event.was_removed(device):
                log.warning("RealSense %s disconnected", self.device_info)
                self._device_lost.set()
        except RuntimeError as exc:
            log.debug("RealSense devices-changed callback: %s", exc)

    def _record_error(self, message: str) -> None:
        self.stats.errors += 1
        self.stats.last_error = message
        log.warning("RealSense: %s", message)

    # the reader thread -------------------------------------------------------------------
    def _run(self, callback: SampleCallback) -> None:
        if self.playback:
            self._run_recording(callback)
            return
        last_frames_at = time.monotonic()
        while not self._stop.is_set():
            if self._pipeline is None:
                if self._stop.wait(self.config.retry_interval_s):
                    return
                try:
                    self._open()
                    last_frames_at = time.monotonic()
                except Exception as exc:  # noqa: BLE001 - any SDK failure: count and retry
                    self._record_error(f"open failed: {exc}")
                continue
            try:
                ok, frames = self._pipeline.try_wait_for_frames(self.config.wait_timeout_ms)
            except RuntimeError as exc:
                ok, frames = False, None
                self._record_error(f"wait for frames failed: {exc}")
            if not ok:
                self.stats.timeouts += 1
                if self._device_lost.is_set() or time.monotonic() - last_frames_at > self.config.reconnect_after_s:
                    self._record_error("camera lost: restarting the pipeline")
                    self._close()
                continue
            last_frames_at = time.monotonic()
            self._deliver(frames, callback)
        self._close()

    def _run_recording(self, callback: SampleCallback) -> None:
        try:
            while not self._stop.is_set() and self._reader is not None:
                try:
                    framesets, done = self._reader.poll(self.config.wait_timeout_ms)
                except RuntimeError as exc:
                    self._record_error(f"reading the recording failed: {exc}")
                    return
                for frames in framesets:
                    self._deliver(frames, callback)
                if done:
                    return
        finally:
            self._close()
            self._finished.set()

    def _deliver(self, frames: Any, callback: SampleCallback) -> None:
        try:
            out = self._processor.process(frames, self._clock_ns())
        except Exception as exc:  # noqa: BLE001 - a bad frame is counted, never fatal
            self._record_error(f"frame processing failed: {exc}")
            return
        for sample in (out.color, out.depth):
            if sample is None:
                continue
            try:
                callback(sample)
                self.stats.samples += 1
            except Exception as exc:  # noqa: BLE001 - the consumer's failure must not stop capture
                self._record_error(f"callback failed: {exc}")

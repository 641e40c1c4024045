"""Reading a RealSense recording (.bag or .db3) without losing frames.

Why not `rs.config.enable_device_from_file` + `rs.pipeline`: with pyrealsense2 2.59 the
playback starts in real time when the pipeline starts and can only be switched to
non-real-time afterwards; measured on a 12-frameset recording, 4 of 15 runs delivered no
frameset at all and one lost a frameset (real-time playback through the pipeline lost frames
in most runs). Loading the file as a device (`rs.context.load_device`), choosing real time
*before* its sensors start, keeping it paused until both have started, and reading both into
one frame queue delivered every frame in 30 of 30 runs. The SDK's syncer then paired them unreliably (it depends on which sensor
thread runs first), so `FramePairer` pairs depth with colour by timestamp itself and a tiny
`rs.processing_block` packs each pair into an `rs.composite_frame` for the processing core,
which then runs exactly as on a live frameset (`rs.align` and all).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from edge_agent.sensors.realsense_frames import import_pyrealsense2

from shared.errors import InputError


class FramePairer:
    """Pairs depth and colour frames whose timestamps differ by at most `tolerance_ms`.

    Frames arrive in any interleaving. `push` returns what became final: framesets of both
    frames, or a lone frame whose partner cannot arrive any more (the other stream has moved
    past it). `flush` returns everything left, oldest first.
    """

    def __init__(self, make_composite: Callable[[list], Any], tolerance_ms: float) -> None:
        self._make_composite = make_composite
        self._tolerance_ms = tolerance_ms
        self._pending: dict[str, list] = {"color": [], "depth": []}

    def push(self, frame: Any, kind: str) -> list:
        other = "depth" if kind == "color" else "color"
        ts = frame.get_timestamp()
        out = []
        # Partners older than this frame by more than the tolerance will never be matched.
        while self._pending[other] and self._pending[other][0].get_timestamp() < ts - self._tolerance_ms:
            out.append(self._pending[other].pop(0))
        match = next((f for f in self._pending[other] if abs(f.get_timestamp() - ts) <= self._tolerance_ms), None)
        if match is not None:
            self._pending[other].remove(match)
            pair = [frame, match] if kind == "color" else [match, frame]
            out.append(self._make_composite(pair))
        else:
            self._pending[kind].append(frame)
        return out

    def flush(self) -> list:
        left = self._pending["color"] + self._pending["depth"]
        self._pending = {"color": [], "depth": []}
        return sorted(left, key=lambda f: f.get_timestamp())


class CompositeMaker:
    """Packs [colour, depth] into one rs.composite_frame with an SDK processing block."""

    def __init__(self) -> None:
        rs = import_pyrealsense2()
        self._held: list = []
        self._out = rs.frame_queue(4, keep_frames=True)
        self._block = rs.processing_block(self._compose)
        self._block.start(self._out)

    def _compose(self, frame: Any, source: Any) -> None:
        source.frame_ready(source.allocate_composite_frame([*self._held, frame]))

    def __call__(self, frames: list) -> Any:
        self._held = list(frames[:-1])
        self._block.invoke(frames[-1])  # runs _compose synchronously in this thread
        ok, composite = self._out.try_wait_for_frame(1000)
        self._held = []
        if not ok:
            raise RuntimeError("the SDK did not build a composite frame")
        return composite


class RecordingReader:
    """A recording's depth and colour sensors read into one queue; `poll` gives framesets."""

    def __init__(self, path: str, real_time: bool, queue_size: int = 64) -> None:
        rs = self._rs = import_pyrealsense2()
        self._path = path
        self._context = rs.context()
        self.device = self._context.load_device(path)
        self.device.set_real_time(real_time)
        self._queue = rs.frame_queue(queue_size, keep_frames=True)
        self._sensors = []
        color_fps: int | None = None
        for sensor in self.device.query_sensors():
            profiles = [p for p in sensor.profiles if p.stream_type() in (rs.stream.depth, rs.stream.color)]
            if not profiles:
                continue
            sensor.open(profiles[0])
            self._sensors.append(sensor)
            if profiles[0].stream_type() == rs.stream.color:
                color_fps = profiles[0].fps()
                self.color_profile = profiles[0].as_video_stream_profile()
        if color_fps is None or not any(s.is_depth_sensor() for s in self._sensors):
            self.close()
            raise InputError(f"recording {path} lacks a depth or a colour stream")
        self.depth_sensor = next(s for s in self._sensors if s.is_depth_sensor()).as_depth_sensor()
        self._pairer = FramePairer(CompositeMaker(), tolerance_ms=0.5 * 1000.0 / color_fps)
        self._done = False
        # Playback begins when the first sensor starts; paused, no frame of a sensor that has
        # not started yet is thrown away (without the pause 5 of 30 test runs lost frames).
        self.device.pause()
        for sensor in self._sensors:
            sensor.start(self._queue)
        self.device.resume()

    def poll(self, timeout_ms: int) -> tuple[list, bool]:
        """(framesets or lone frames now final, True once the recording is fully read)."""
        if self._done:
            return [], True
        ok, frame = self._queue.try_wait_for_frame(timeout_ms)
        if ok:
            kind = "depth" if frame.is_depth_frame() else "color"
            return self._pairer.push(frame, kind), False
        if self.device.current_status() == self._rs.playback_status.stopped:
            self._done = True
            return self._pairer.flush(), True
        return [], False

    def close(self) -> None:
        for sensor in self._sensors:
            for step in (sensor.stop, sensor.close):
                try:
                    step()
                except RuntimeError:
                    pass
        self._sensors = []
        try:
            self._context.unload_device(self._path)
        except RuntimeError:
            pass

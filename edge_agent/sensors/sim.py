"""Simulated sensors: a `rag3dsg sim` run directory replayed as if the devices were live.

The camera, IMU and LIO odometry streams come out of one replay thread, merged in order of
their simulated host receive times (the real drivers each have their own thread; the pipeline
after them does not care). The stamps
keep the devices' own clocks: the camera's (the D435 with global time enabled, so on the host
clock), the CH110's counter and the LiDAR's clock, each with the offset, drift and jitter the
simulation gave it, so the agent's clock alignment does real work.

This is a simulation and says so: it never stands in for a real device.

Time: `ReplayClock` maps the simulation's time 0 to a host wall-clock instant, and every
simulated clock with it: the simulation gives each device clock as the host clock plus an
offset (and drift and jitter), so a replayed device stamp is that same offset away from the
replayed host clock. In real time it
sleeps until each sample is due; as fast as possible (`realtime=False`) it does not sleep, and
stamps still follow the simulated timeline.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_agent.sensors.base import ColorFrame, DepthFrame, ImuSample, OdometrySample, SampleCallback, SensorSource
from shared import frames as frame_names
from shared import messages
from shared.se3 import Pose
from shared.sim.recording import SimRecording
from shared.timeutil import wall_clock_ns
from shared.topics import SIM_INSTANCE, Topic


_GROUND_TRUTH_HELD = 256
"""Instance images held for colour frames not yet recorded (the agent's queues hold fewer)."""


@dataclass
class SimReplayConfig:
    """Which simulated run to replay, and how fast."""

    run_dir: Path = Path("runs/sim")
    """A directory written by `rag3dsg sim`."""
    realtime: bool = True
    """Deliver samples at their simulated receive times; False: as fast as the consumer takes them."""
    preload_images: bool = False
    """Decode every image before the replay starts (benchmarks: keeps PNG decoding out of the agent's CPU time)."""
    ground_truth: bool = True
    """Hand the instance images to the agent, which records them on /sim/instance (off: the streams a real robot has)."""


class ReplayClock:
    """Simulation time (ns from 0) <-> host wall clock. The timeline starts when the replay
    does (`begin`), not when the clock is made, so loading a run takes no time from it."""

    def __init__(self, realtime: bool, start_wall_ns: int | None = None) -> None:
        self.realtime = realtime
        self._fixed_start = start_wall_ns
        self.start_wall_ns = wall_clock_ns() if start_wall_ns is None else start_wall_ns
        self._start_monotonic = time.monotonic()

    def begin(self) -> None:
        """Start the timeline now (a fixed start_wall_ns given at construction is kept)."""
        self.start_wall_ns = wall_clock_ns() if self._fixed_start is None else self._fixed_start
        self._start_monotonic = time.monotonic()

    def host_ns(self, sim_ns: int) -> int:
        return self.start_wall_ns + int(sim_ns)

    def wait_until(self, sim_ns: int, stop: threading.Event) -> bool:
        """Sleep until `sim_ns` is due (real time only); False if asked to stop meanwhile."""
        if not self.realtime:
            return not stop.is_set()
        delay = self._start_monotonic + sim_ns * 1e-9 - time.monotonic()
        return not stop.wait(delay) if delay > 0 else not stop.is_set()


class SimulatedSensors(SensorSource):
    """The synthetic world's D435, CH110 and FAST-LIO2 in one replay thread.

    The three streams are merged in order of their simulated receive times, so a replay as
    fast as possible delivers exactly the interleaving the devices would have produced, and
    runs are repeatable. `stats_by_stream` counts each stream separately.
    """

    name = "sim"

    def __init__(self, config: SimReplayConfig, clock: ReplayClock | None = None) -> None:
        super().__init__()
        self.config = config
        self.recording = SimRecording(config.run_dir)
        self.clock = clock or ReplayClock(config.realtime)
        self.intrinsics = self.recording.calibration.intrinsics
        self.frames = list(self.recording.frames())
        self.imu_times, self.imu_values = self.recording.imu()
        self.lio_times, self.lio_values = self.recording.lio()
        self._images = {f.index: self._load(f) for f in self.frames} if config.preload_images else None
        self._ground_truth: OrderedDict[int, np.ndarray] = OrderedDict()  # frame number -> instance image, until recorded
        self.stats_by_stream = {"camera": 0, "imu": 0, "lio": 0}
        self._thread: threading.Thread | None = None
        self._done = threading.Event()

    # the three streams as (receive time, order, stream, index), merged by time ------------
    def _schedule(self) -> list[tuple[int, int, str, int]]:
        items = [(int(f.host_receive_ns), 0, "camera", i) for i, f in enumerate(self.frames)]
        items += [(int(t[2]), 1, "imu", i) for i, t in enumerate(self.imu_times)]
        items += [(int(t[2]), 2, "lio", i) for i, t in enumerate(self.lio_times)]
        items.sort()
        return items

    def _load(self, frame):
        instance = frame.load_instance() if self.config.ground_truth else None
        return frame.load_color(), frame.load_depth_mm(), instance

    def _camera(self, i: int) -> list:
        frame = self.frames[i]
        rgb, depth, instance = self._images[frame.index] if self._images is not None else self._load(frame)
        if instance is not None:
            self._ground_truth[frame.index] = instance
            while len(self._ground_truth) > _GROUND_TRUTH_HELD:  # frames a full queue dropped never ask
                self._ground_truth.popitem(last=False)
        received = self.clock.host_ns(frame.host_receive_ns)
        color_stamp = self.clock.host_ns(frame.color_stamp_ns)
        depth_stamp = self.clock.host_ns(frame.depth_stamp_ns)
        return [
            ColorFrame(color_stamp, received, color_stamp, frame.index, rgb, self.intrinsics),
            DepthFrame(depth_stamp, received, depth_stamp, frame.index, depth),
        ]

    def frame_companions(self, frame: ColorFrame, stamp_ns: int) -> list[tuple[Topic, Any]]:
        """The synthetic world's instance image of a colour frame this replay produced, recorded
        on /sim/instance at the frame's stamp (the backend's simulation side channel reads it)."""
        instance = self._ground_truth.pop(frame.frame_number, None)
        if instance is None:
            return []
        return [(SIM_INSTANCE, messages.depth_image_16uc1(stamp_ns, frame_names.CAMERA_OPTICAL, instance))]

    def _imu(self, i: int) -> list:
        _, device, host = (int(x) for x in self.imu_times[i])
        v = self.imu_values[i]
        return [ImuSample(self.clock.host_ns(device), self.clock.host_ns(host), None, v[0:3].copy(), v[3:6].copy(), v[9:13].copy(), v[6:9].copy())]

    def _lio(self, i: int) -> list:
        _, device, host = (int(x) for x in self.lio_times[i])
        v = self.lio_values[i]
        pose = Pose.from_xyzw(v[0:3], v[3:7])
        return [OdometrySample(self.clock.host_ns(device), self.clock.host_ns(host), None, pose, v[7:10].copy(), v[10:13].copy())]

    def start(self, callback: SampleCallback) -> None:
        self.stats.connected = True
        self.clock.begin()
        self._thread = threading.Thread(target=self._run, args=(callback,), name="sim-sensors", daemon=True)
        self._thread.start()

    def _run(self, callback: SampleCallback) -> None:
        build = {"camera": self._camera, "imu": self._imu, "lio": self._lio}
        try:
            for receive_ns, _, stream, index in self._schedule():
                if not self.clock.wait_until(receive_ns, self._stop):
                    break
                for sample in build[stream](index):
                    callback(sample)
                self.stats_by_stream[stream] += 1
                self.stats.samples += 1
        except Exception as exc:  # keep the agent alive; the health report shows it
            self.stats.errors += 1
            self.stats.last_error = f"{type(exc).__name__}: {exc}"
        finally:
            self.stats.connected = False
            self._done.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    @property
    def finished(self) -> bool:
        return self._done.is_set()

    @property
    def duration_ns(self) -> int:
        """Simulated time from start to the last sample's receive time."""
        return max(t for t, *_ in self._schedule()) if self.frames else 0

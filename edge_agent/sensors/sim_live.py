"""The synthetic robot driven live (`edge-agent run --sim SCENE --teleop`): camera, IMU and LIO
odometry rendered, in real time, where the simulated SCOUT MINI actually is.

This is a simulation and says so: it never stands in for a real device.

`LiveSimSensors` owns a simulated base (shared/sim/scout_base.py) on a python-can virtual bus;
the agent drives it like the real robot, through the SCOUT MINI driver and the teleop gate. The
base's true pose, in the frame of its start pose, is placed in the world at the scene's start
pose (the patrol loop's first pose, where the scripted lap starts), and the base refuses steps
into walls and furniture (shared/sim/collision.py). Two threads read the base:

- motion, at `imu_rate_hz` (100 Hz: the base integrates at 100 Hz): the CH110's specific force,
  angular rate, orientation and magnetic field at the IMU's mount (shared/sim/imu.py's model:
  accel = R^T (a - g) + bias + noise, with its noise densities and initial biases; the
  acceleration is the difference of the base's velocities, the lever arm included), and every
  `lio_every`-th sample FAST-LIO2's odometry of the IMU frame in `camera_init` (the IMU frame at
  the start, as shared/sim/lio.py defines it), with small white noise and no drift;
- camera, at `camera_rate_hz`: the world rendered (shared/sim/render.py) at the camera's pose at
  the moment it was read, stamped then. The renderer takes 65-120 ms a frame on one core, so the
  live camera runs at 5 Hz by default, not the D435's 30 Hz; `stop` logs the rate achieved.

Stamps are on the host clock (the sim's devices have no clock of their own here), so the agent
takes LIO stamps as host time (`lio_time_base` 'host'). The same message types and frames as the
replay (edge_agent/sensors/sim.py) come out, so the pipeline and `rag3dsg build` see no difference.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from edge_agent.sensors.base import ColorFrame, DepthFrame, ImuSample, OdometrySample, SampleCallback, SensorSource
from shared import frames as frame_names
from shared import messages
from shared.frames import Extrinsics
from shared.scout_mini.kinematics import PlanarPose
from shared.se3 import Pose
from shared.sim.collision import FootprintChecker
from shared.sim.imu import ImuConfig
from shared.sim.lio import SimulatedLioConfig
from shared.sim.scout_base import SimBaseConfig, SimulatedScoutBase
from shared.sim.world import World
from shared.timeutil import wall_clock_ns
from shared.topics import SIM_INSTANCE, Topic

log = logging.getLogger(__name__)

_GROUND_TRUTH_HELD = 64
"""Instance images held for colour frames not yet recorded."""
_STREAM_RENDER = 5
"""The render noise's stream number (shared/sim/pipeline.py's)."""


def simulated_base(channel: str, interface: str = "virtual") -> SimulatedScoutBase:
    """A started simulated SCOUT MINI answering on `channel` (what `edge-agent doctor --sim` probes):
    the synthetic world's devices are reached through this module, never shared.sim directly."""
    return SimulatedScoutBase(channel, interface).start()


def start_pose(world: World) -> Pose:
    """Where the synthetic robot starts: the scripted lap's first pose, flat on the floor."""
    from shared.sim.trajectory import Trajectory, TrajectoryConfig

    first = Trajectory.from_loop(world.patrol_loop, TrajectoryConfig(), 1.0).pose(0.0)
    return Pose.from_yaw([first.translation[0], first.translation[1], 0.0], first.yaw())


def _in_world(start: Pose, pose: PlanarPose) -> Pose:
    """The base's pose in the map: its start-frame pose composed onto the start pose."""
    return start @ Pose.from_yaw([pose.x, pose.y, 0.0], pose.yaw)


class LiveSimSensors(SensorSource):
    """The synthetic world's D435, CH110 and FAST-LIO2, live, over a simulated base (see the module docstring)."""

    name = "sim"

    def __init__(self, world: World, channel: str, seed: int = 7, camera_rate_hz: float = 5.0,
                 extrinsics: Extrinsics | None = None, ground_truth: bool = True, imu_rate_hz: float = 100.0,
                 lio_every: int = 10) -> None:
        super().__init__()
        from shared.sim.render import RenderConfig, Renderer  # open3d, only when the live sim runs

        self.world, self.seed, self.ground_truth = world, seed, ground_truth
        self.camera_rate_hz, self.imu_rate_hz, self.lio_every = camera_rate_hz, imu_rate_hz, lio_every
        self.extrinsics = extrinsics or Extrinsics()
        self.render_config = RenderConfig()
        self.intrinsics = self.render_config.intrinsics
        self._renderer = Renderer(world, self.render_config)
        self.start_in_map = start_pose(world)
        self.T_map_odom = self.start_in_map @ self.extrinsics.T_base_imu()
        """The LIO odometry frame in the map: the IMU frame at the start (as the replay's calibration)."""
        self.base = SimulatedScoutBase(channel, config=SimBaseConfig(seed=seed))
        checker = FootprintChecker(world)

        def blocked(pose: PlanarPose):
            at = _in_world(self.start_in_map, pose)
            return checker.blocked_by(at.translation[0], at.translation[1], at.yaw())

        self.base.model.blocked = blocked
        self._imu, self._lio = ImuConfig(), SimulatedLioConfig()
        self._rng = np.random.default_rng([seed, 11])
        self._ground_truth: OrderedDict[int, np.ndarray] = OrderedDict()
        self._gt_lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self.stats_by_stream = {"camera": 0, "imu": 0, "lio": 0}
        self.render_seconds = 0.0
        self._started_at = 0.0

    # the base's state --------------------------------------------------------------------
    def _read_base(self) -> tuple[Pose, float, float]:
        with self.base.lock:
            model = self.base.model
            pose = PlanarPose(model.pose.x, model.pose.y, model.pose.yaw)
            linear, angular = model.linear_mps, model.angular_rps
        return _in_world(self.start_in_map, pose), linear, angular

    # SensorSource --------------------------------------------------------------------------
    def start(self, callback: SampleCallback) -> None:
        self.stats.connected = True
        self.base.start()
        self._started_at = time.monotonic()
        for target, name in ((self._motion_loop, "sim-live-motion"), (self._camera_loop, "sim-live-camera")):
            thread = threading.Thread(target=self._guarded, args=(target, callback), name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        self.base.stop()
        self.stats.connected = False
        elapsed = max(time.monotonic() - self._started_at, 1e-9) if self._started_at else 0.0
        frames = self.stats_by_stream["camera"]
        if elapsed:
            log.info("live sim: %d camera frames in %.1f s (%.1f Hz, render %.0f ms a frame), %d IMU, %d LIO; "
                     "the base was stopped by an obstacle on %d steps", frames, elapsed, frames / elapsed,
                     1000.0 * self.render_seconds / max(frames, 1), self.stats_by_stream["imu"],
                     self.stats_by_stream["lio"], self.base.model.blocked_steps)

    @property
    def finished(self) -> bool:
        return False  # driven live: it ends when the agent stops

    def frame_companions(self, frame: ColorFrame, stamp_ns: int) -> list[tuple[Topic, Any]]:
        """The instance image of a colour frame this source rendered, on /sim/instance (as the replay)."""
        with self._gt_lock:
            instance = self._ground_truth.pop(frame.frame_number, None)
        if instance is None:
            return []
        return [(SIM_INSTANCE, messages.depth_image_16uc1(stamp_ns, frame_names.CAMERA_OPTICAL, instance))]

    def _guarded(self, loop, callback: SampleCallback) -> None:
        try:
            loop(callback)
        except Exception as exc:  # keep the agent alive; the health report shows it
            log.exception("live sim: %s failed", threading.current_thread().name)
            self.stats.errors += 1
            self.stats.last_error = f"{type(exc).__name__}: {exc}"

    # the streams ------------------------------------------------------------------------------
    def _camera_loop(self, callback: SampleCallback) -> None:
        period, index = 1.0 / self.camera_rate_hz, 0
        T_base_camera = self.extrinsics.T_base_camera()
        next_at = time.monotonic()
        while not self._stop.is_set():
            T_map_base, _, _ = self._read_base()
            stamp = wall_clock_ns()
            started = time.perf_counter()
            frame = self._renderer.render(T_map_base @ T_base_camera, np.random.default_rng([self.seed, _STREAM_RENDER, index]))
            self.render_seconds += time.perf_counter() - started
            if self.ground_truth:
                with self._gt_lock:
                    self._ground_truth[index] = frame.instance
                    while len(self._ground_truth) > _GROUND_TRUTH_HELD:
                        self._ground_truth.popitem(last=False)
            received = wall_clock_ns()
            callback(ColorFrame(stamp, received, stamp, index, frame.color, self.intrinsics))
            callback(DepthFrame(stamp, received, stamp, index, frame.depth_mm))
            self.stats_by_stream["camera"] += 1
            self.stats.samples += 1
            index += 1
            next_at = max(next_at + period, time.monotonic())  # a slow render lowers the rate, never queues
            self._stop.wait(max(0.0, next_at - time.monotonic()))

    def _motion_loop(self, callback: SampleCallback) -> None:
        imu, period = self._imu, 1.0 / self.imu_rate_hz
        T_base_imu = self.extrinsics.T_base_imu()
        lever = T_base_imu.translation
        gravity = np.array([0.0, 0.0, -imu.gravity_mps2])
        field_map = np.asarray(imu.magnetic_field_ut, dtype=float)
        accel_sigma = imu.accel_noise_density * math.sqrt(self.imu_rate_hz)
        gyro_sigma = imu.gyro_noise_density * math.sqrt(self.imu_rate_hz)
        bias_a, bias_g = np.asarray(imu.accel_bias_initial, float), np.asarray(imu.gyro_bias_initial, float)
        reference = Rotation.from_euler("z", imu.ahrs_yaw_offset_rad)
        odom_from_map = self.T_map_odom.inverse()
        previous: tuple[float, np.ndarray] | None = None
        count, next_at = 0, time.monotonic()
        while not self._stop.is_set():
            T_map_base, linear, angular = self._read_base()
            now, stamp = time.monotonic(), wall_clock_ns()
            T_map_imu = T_map_base @ T_base_imu
            omega = np.array([0.0, 0.0, angular])
            # The IMU point's velocity: the base's forward speed plus the turn acting on the lever arm.
            velocity = T_map_base.rotation.apply([linear, 0.0, 0.0]) + np.cross(omega, T_map_base.rotation.apply(lever))
            accel_map = np.zeros(3) if previous is None else (velocity - previous[1]) / max(now - previous[0], 1e-3)
            previous = (now, velocity)
            to_imu = T_map_imu.rotation.inv()
            noise = self._rng.standard_normal(6)
            orientation = (reference.inv() * T_map_imu.rotation).as_quat()
            callback(ImuSample(stamp, wall_clock_ns(), None,
                               to_imu.apply(accel_map - gravity) + bias_a + accel_sigma * noise[:3],
                               to_imu.apply(omega) + bias_g + gyro_sigma * noise[3:],
                               orientation if orientation[3] >= 0 else -orientation,
                               to_imu.apply(field_map)))
            self.stats_by_stream["imu"] += 1
            count += 1
            if count % self.lio_every == 0:
                white = self._rng.standard_normal(9)
                pose = odom_from_map @ T_map_imu
                pose = Pose(pose.rotation * Rotation.from_rotvec(white[:3] * self._lio.rotation_noise_rad),
                            pose.translation + white[3:6] * self._lio.position_noise_m)
                callback(OdometrySample(stamp, wall_clock_ns(), None, pose,
                                        to_imu.apply(velocity) + white[6:9] * self._lio.velocity_noise_mps,
                                        to_imu.apply(omega)))
                self.stats_by_stream["lio"] += 1
            self.stats.samples += 1
            next_at = max(next_at + period, time.monotonic() - period)
            self._stop.wait(max(0.0, next_at - time.monotonic()))

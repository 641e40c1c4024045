"""`rag3dsg sim`: one synthetic run, from a seed to the files the edge agent replays.

    scene (seed) -> world.json
                 -> trajectory along the patrol loop -> IMU, LIO odometry, camera clocks
                 -> camera pose per frame -> render RGB, depth (D435 noise), instance ids
                 -> recording directory (see shared/sim/recording.py)

Every random stream draws from its own generator derived from the seed and a fixed stream
number, and each frame's render noise from (seed, frame index), so runs are byte-identical
for a seed and frames can be rendered in any order.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from shared.config import save_config
from shared.frames import Extrinsics
from shared.sim import recording as rec
from shared.sim.render import RenderConfig, Renderer
from shared.sim.scenes import SCENES, SceneConfig, generate_world
from shared.sim.sensors import (
    CameraTimingConfig,
    ImuConfig,
    SimulatedLioConfig,
    simulate_camera_times,
    simulate_imu,
    simulate_lio,
)
from shared.sim.trajectory import Trajectory, TrajectoryConfig
from shared.errors import ConfigError
from shared.run_dir import staged_run_dir

# Fixed stream numbers: changing one changes only that stream's randomness.
_STREAM_TRAJECTORY, _STREAM_IMU, _STREAM_LIO, _STREAM_CAMERA, _STREAM_RENDER = 1, 2, 3, 4, 5
_GROUND_TRUTH_RATE_HZ = 100.0


@dataclass
class SimConfig:
    """One synthetic run: which world, for how long, and how every sensor behaves."""

    scene: str = "office"
    """Layout: one of office, living_room, kitchen."""
    seed: int = 7
    """Seed of everything random in the run; the same seed gives the same bytes."""
    seconds: float = 20.0
    """Length of the capture in seconds."""
    out: Path = Path("runs/sim")
    """Directory to write the run into (created; must be empty or absent unless --overwrite)."""
    overwrite: bool = False
    """Replace an existing run directory at --out (only once the new run is complete)."""
    png_compression: int = 1
    """PNG compression level 0-9 for the image files (1 is fastest to write, 9 smallest)."""
    write_workers: int = 2
    """Threads that encode and write PNG files while the next frame renders."""
    world: SceneConfig = field(default_factory=SceneConfig)
    """How the procedural scene is generated."""
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    """How the robot drives the patrol loop."""
    extrinsics: Extrinsics = field(default_factory=Extrinsics)
    """Where the sensors sit on the robot."""
    render: RenderConfig = field(default_factory=RenderConfig)
    """Camera intrinsics, shading and the D435 depth noise model."""
    camera: CameraTimingConfig = field(default_factory=CameraTimingConfig)
    """Camera frame rate and clock."""
    imu: ImuConfig = field(default_factory=ImuConfig)
    """IMU rate, noise, biases and clock."""
    lio: SimulatedLioConfig = field(default_factory=SimulatedLioConfig)
    """LIO odometry rate, drift, noise and clock."""

    def __post_init__(self) -> None:
        if self.scene not in SCENES:
            raise ConfigError(f"unknown scene {self.scene!r}; choose one of {', '.join(SCENES)}")
        if not self.seconds > 0:
            raise ConfigError(f"seconds must be positive, got {self.seconds}")
        if not 0 <= self.png_compression <= 9:
            raise ConfigError(f"png_compression must be 0..9, got {self.png_compression}")
        if self.write_workers < 1:
            raise ConfigError(f"write_workers must be at least 1, got {self.write_workers}")


@dataclass
class SimSummary:
    """What a run produced and how long it took."""

    out: Path
    n_objects: int
    n_frames: int
    n_imu: int
    n_lio: int
    render_seconds: float
    """Wall time spent in the renderer alone."""
    total_seconds: float
    """Wall time of the whole run, including file writing."""


def _rng(seed: int, stream: int, *more: int) -> np.random.Generator:
    return np.random.default_rng([seed, stream, *more])


_RUN_MARKERS = ("manifest.json", "world.json")
"""A directory holding one of these is a simulated run, which --overwrite may replace."""


def run_sim(config: SimConfig, progress: Callable[[int, int], None] | None = None) -> SimSummary:
    """Generate, simulate and render one run into `config.out`: written under a temporary name beside
    it and moved into place once complete, so a failed run leaves an earlier one as it was (shared/run_dir.py)."""
    with staged_run_dir(config.out, config.overwrite, _RUN_MARKERS) as out:
        summary = _render_into(out, config, progress)
    summary.out = Path(config.out)
    return summary


def _render_into(out: Path, config: SimConfig, progress: Callable[[int, int], None] | None) -> SimSummary:
    started = time.perf_counter()
    for sub in ("camera/color", "camera/depth", "camera/instance", "ground_truth"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    save_config(config, out / "sim_config.yaml")

    world = generate_world(config.scene, config.seed, config.world)
    world.save(out / "world.json")

    trajectory = Trajectory.from_loop(world.patrol_loop, config.trajectory, config.seconds)
    imu = simulate_imu(trajectory, config.extrinsics, config.imu, config.seconds, _rng(config.seed, _STREAM_IMU))
    lio = simulate_lio(trajectory, config.extrinsics, config.lio, config.seconds, _rng(config.seed, _STREAM_LIO))
    times = simulate_camera_times(config.camera, config.seconds, _rng(config.seed, _STREAM_CAMERA))

    T_map_odom = trajectory.pose(0.0) @ config.extrinsics.T_base_imu()
    calibration = rec.Calibration(config.render.intrinsics, config.extrinsics, T_map_odom)
    (out / "calibration.json").write_text(json.dumps(calibration.to_dict(), indent=1, sort_keys=True) + "\n")

    _write_streams(out, imu, lio)
    _write_base_poses(out, trajectory, config.seconds)

    renderer = Renderer(world, config.render)
    T_base_camera = config.extrinsics.T_base_camera()
    n_frames = len(times.t_true_ns)
    pose_rows = np.zeros((n_frames, 7))
    render_seconds = 0.0
    with ThreadPoolExecutor(max_workers=config.write_workers) as pool:
        pending = []
        for i, t_ns in enumerate(times.t_true_ns):
            T_map_camera = trajectory.pose(int(t_ns) * 1e-9) @ T_base_camera
            pose_rows[i] = [*T_map_camera.translation, *T_map_camera.quat_xyzw()]
            t0 = time.perf_counter()
            frame = renderer.render(T_map_camera, _rng(config.seed, _STREAM_RENDER, i))
            render_seconds += time.perf_counter() - t0
            color_path, depth_path, instance_path = rec.frame_image_paths(out, i)
            pending += [
                pool.submit(rec.write_png, color_path, frame.color, config.png_compression),
                pool.submit(rec.write_png, depth_path, frame.depth_mm, config.png_compression),
                pool.submit(rec.write_png, instance_path, frame.instance, config.png_compression),
            ]
            # Bound the queue so memory stays flat on long runs; re-raises any write error.
            while len(pending) > 6 * config.write_workers:
                pending.pop(0).result()
            if progress:
                progress(i + 1, n_frames)
        for job in pending:
            job.result()

    index = np.arange(n_frames)
    rec.write_table(
        out / "camera" / "frames.csv",
        rec.FRAMES_COLUMNS,
        np.stack([index, times.t_true_ns, times.color_stamp_ns, times.depth_stamp_ns, times.host_receive_ns], axis=1),
        None,
    )
    rec.write_table(
        out / "ground_truth" / "camera_poses.csv",
        ("index", "t_true_ns", *rec.POSE_COLUMNS),
        np.stack([index, times.t_true_ns], axis=1),
        pose_rows,
    )
    counts = {"objects": len(world.objects_of_interest()), "frames": n_frames, "imu": len(imu.t_true_ns), "lio": len(lio.t_true_ns)}
    rec.write_manifest(out, counts)
    return SimSummary(out, counts["objects"], n_frames, counts["imu"], counts["lio"], render_seconds, time.perf_counter() - started)


def _write_streams(out: Path, imu, lio) -> None:
    rec.write_table(
        out / "imu.csv",
        rec.IMU_COLUMNS,
        np.stack([imu.t_true_ns, imu.device_stamp_ns, imu.host_receive_ns], axis=1),
        np.hstack([imu.accel, imu.gyro, imu.mag, imu.orientation_xyzw]),
    )
    poses = np.array([[*p.translation, *p.quat_xyzw()] for p in lio.poses])
    rec.write_table(
        out / "lio.csv",
        rec.LIO_COLUMNS,
        np.stack([lio.t_true_ns, lio.device_stamp_ns, lio.host_receive_ns], axis=1),
        np.hstack([poses.reshape(-1, 7), lio.linear_velocity, lio.angular_velocity]),
    )


def _write_base_poses(out: Path, trajectory: Trajectory, seconds: float) -> None:
    t_ns = np.arange(0, int(round(seconds * 1e9)) + 1, int(1e9 / _GROUND_TRUTH_RATE_HZ), dtype=np.int64)
    state = trajectory.state(t_ns * 1e-9)
    quats = state.rotation.as_quat()
    quats[quats[:, 3] < 0] *= -1
    rec.write_table(out / "ground_truth" / "base_poses.csv", ("t_ns", *rec.POSE_COLUMNS), t_ns[:, None], np.hstack([state.position, quats]))


def describe(summary: SimSummary) -> str:
    per_frame_ms = 1000.0 * summary.render_seconds / max(summary.n_frames, 1)
    return (
        f"wrote {summary.out}: {summary.n_objects} objects, {summary.n_frames} frames, "
        f"{summary.n_imu} IMU samples, {summary.n_lio} odometry states "
        f"in {summary.total_seconds:.1f} s (render {per_frame_ms:.1f} ms/frame)"
    )


__all__ = ["SimConfig", "SimSummary", "run_sim", "describe"]

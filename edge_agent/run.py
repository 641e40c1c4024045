"""`edge-agent run`: choose the sources (devices or the synthetic world), then run the pipeline
until SIGINT/SIGTERM or until a finite source (simulation, playback) is done."""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Optional

from edge_agent.config import AgentConfig
from edge_agent.pipeline import CaptureSummary, EdgePipeline
from edge_agent.sensors.base import SensorSource
from edge_agent.systemd_notify import ServiceNotifier
from shared.se3 import Pose
from shared.errors import ConfigError

if TYPE_CHECKING:
    from shared.sim.world import World

log = logging.getLogger(__name__)


def simulated_sources(config: AgentConfig) -> tuple[list[SensorSource], Pose]:
    """Render (or reuse) a synthetic run and replay it; the agent takes the sim's calibration."""
    from edge_agent.sensors.sim import SimReplayConfig, SimulatedSensors
    from shared.sim.recording import SimRecording

    sim = config.sim
    run_dir = sim.replay
    if run_dir is None:
        from shared.sim.pipeline import SimConfig, describe, run_sim

        run_dir = Path(config.recorder.output_dir) / "sim"
        log.info("rendering the synthetic %s world (seed %d, %.1f s) into %s", sim.scene, sim.seed, sim.seconds, run_dir)
        summary = run_sim(SimConfig(scene=sim.scene, seed=sim.seed, seconds=sim.seconds, out=run_dir, overwrite=True))
        log.info(describe(summary))
    calibration = SimRecording(run_dir).calibration
    # The simulated robot's sensors sit where the simulation put them.
    config.poses.extrinsics = calibration.extrinsics
    if not config.recorder.capture_name:
        config.recorder.capture_name = "capture"
    source = SimulatedSensors(SimReplayConfig(run_dir=run_dir, realtime=sim.realtime, preload_images=sim.preload_images,
                                              ground_truth=sim.record_ground_truth))
    return [source], calibration.T_map_odom


def live_simulated_sources(config: AgentConfig) -> tuple[list[SensorSource], Pose, "World"]:
    """The synthetic robot driven live (--sim SCENE --teleop): the SCOUT MINI driver on a virtual CAN
    bus of its own, the simulated base on it (owned by the live sensors, which render where it is),
    and the teleop gate over the driver: an operator drives it exactly as the robot."""
    import uuid

    from edge_agent.sensors.scout_mini import ScoutMini
    from edge_agent.sensors.sim_live import LiveSimSensors
    from shared.sim.scenes import generate_world

    sim = config.sim
    world = generate_world(sim.scene, sim.seed)
    channel = f"sim-scout-{uuid.uuid4().hex[:10]}"
    live = LiveSimSensors(world, channel, seed=sim.seed, camera_rate_hz=sim.camera_rate_hz,
                          ground_truth=sim.record_ground_truth)
    config.poses.extrinsics = live.extrinsics
    config.lio_time_base = "host"  # the live sim stamps every stream on the host clock
    config.base.enabled, config.base.interface, config.base.channel = True, "virtual", channel
    config.teleop.enabled = True
    if not config.recorder.capture_name:
        config.recorder.capture_name = "capture"
    log.info("driving the synthetic %s world live for %.0f s: camera at %.1f Hz (the renderer cannot keep 30 Hz), "
             "IMU %.0f Hz, LIO %.0f Hz; the simulated base is on virtual CAN %s", sim.scene, sim.seconds,
             sim.camera_rate_hz, live.imu_rate_hz, live.imu_rate_hz / live.lio_every, channel)
    # The driver first: stopped first, its last zero reaches a base that still listens.
    return [ScoutMini(config.base), live], live.T_map_odom, world


def live_sources(config: AgentConfig) -> list[SensorSource]:
    sources: list[SensorSource] = []
    if config.camera == "realsense":
        from edge_agent.sensors.realsense import RealSenseCamera

        try:
            sources.append(RealSenseCamera(config.realsense))
        except ImportError as error:  # pyrealsense2 missing: its message says how to install it
            raise ConfigError(f"{error}; or record without the camera: --camera none") from error
    if config.imu == "ch110":
        from edge_agent.sensors.ch110_serial import Ch110Imu

        sources.append(Ch110Imu(config.ch110))
    if config.odometry == "zenoh":
        from edge_agent.sensors.lio import ZenohLioOdometry

        sources.append(ZenohLioOdometry(config.lio))
    if config.base.enabled:
        from edge_agent.sensors.scout_mini import ScoutMini

        sources.append(ScoutMini(config.base))
    if not sources:
        raise ConfigError("no sources configured: set camera, imu, odometry or base.enabled, or --sim SCENE")
    return sources


def _report_frames(pipeline: EdgePipeline, total: int, progress: Callable[[int, int], None],
                   done: threading.Event, every_s: float = 0.5) -> threading.Thread:
    """A thread calling `progress(frames posed, total)` every `every_s` until `done` is set: the
    pipeline's worker loop stays as it is, and a count read a moment late costs nothing."""
    def report() -> None:
        while not done.wait(every_s):
            progress(sum(pipeline.pose_counts.values()), total)

    thread = threading.Thread(target=report, name="agent-progress", daemon=True)
    thread.start()
    return thread


def _the_base(sources: list[SensorSource]) -> SensorSource:
    """The source the teleop gate drives (the SCOUT MINI driver: it has `send_motion`)."""
    bases = [source for source in sources if callable(getattr(source, "send_motion", None))]
    if not bases:
        raise ConfigError("--teleop.enabled needs a base: --base.enabled")
    return bases[0]


class _TeleopBeside:
    """The teleop gate over the run's base, closed before the pipeline stops its sources: on `stop`
    it closes (its runner's last zero reaches a live driver), then lets the pipeline stop."""

    def __init__(self, config: AgentConfig, sources: list[SensorSource], stop: threading.Event) -> None:
        from edge_agent.teleop.zenoh_commands import RobotTeleop
        from shared.zenoh_session import open_session

        base = _the_base(sources)
        try:
            self._session = open_session(config.teleop.zenoh)
        except (ConfigError, ImportError):
            raise
        except Exception as error:  # zenoh's own ZError: an endpoint in use or unreachable
            raise ConfigError(f"teleop: cannot open its Zenoh session ({str(error).split(' at /')[0]}); "
                              "check --teleop.zenoh.*") from error
        self.pipeline_stop = threading.Event()
        self._closed = threading.Lock()
        self._done = False
        try:
            self.robot = RobotTeleop(config.teleop, config.robot, base, session=self._session)
        except BaseException:
            self._session.close()
            raise
        self._relay = threading.Thread(target=self._stop_after, args=(stop,), name="teleop-stop", daemon=True)
        self._relay.start()

    def _stop_after(self, stop: threading.Event) -> None:
        while not self.pipeline_stop.is_set():
            if stop.wait(0.05):
                self.close()
                self.pipeline_stop.set()

    def close(self) -> None:
        with self._closed:
            if not self._done:
                self._done = True
                try:
                    self.robot.close()
                finally:
                    self._session.close()
        self.pipeline_stop.set()  # the pipeline ended by itself: the relay ends too


def _check_link_files(config: AgentConfig) -> None:
    """The stream's key and every session's TLS files, checked before anything is opened or written:
    a missing, expired or mismatched file is one line and no capture directory."""
    from shared.tls_files import check_tls_files

    sessions = [(config.stream.enabled, config.stream.zenoh), (config.teleop.enabled, config.teleop.zenoh),
                (config.odometry == "zenoh" and config.sim.scene is None and config.sim.replay is None, config.lio.zenoh)]
    for used, zenoh in sessions:
        if used and zenoh.tls.enabled:
            check_tls_files(zenoh.tls)
    if config.stream.enabled and config.stream.key_file:
        from shared.stream import load_stream_key

        load_stream_key(config.stream.key_file)


def run_agent(config: AgentConfig, stop: threading.Event | None = None,
              progress: Optional[Callable[[int, int], None]] = None) -> CaptureSummary:
    """Build the sources and run one capture. SIGINT/SIGTERM stop it cleanly (main thread only).
    `progress(frames, total)`: the frames posed so far, of the replay's frames (total 0 from devices)."""
    stop = stop or threading.Event()
    _check_link_files(config)
    simulated = config.sim.scene is not None or config.sim.replay is not None
    live_world = None
    if simulated and config.sim.teleop:
        sources, T_map_odom, live_world = live_simulated_sources(config)
    elif simulated:
        sources, T_map_odom = simulated_sources(config)
    else:
        sources, T_map_odom = live_sources(config), None
    # The gate first: no base, or a Zenoh endpoint it cannot open, is refused before a capture directory exists.
    teleop = _TeleopBeside(config, sources, stop) if config.teleop.enabled else None
    try:
        pipeline = EdgePipeline(config, sources, T_map_odom=T_map_odom,
                                virtual_time=simulated and not config.sim.realtime and live_world is None)
    except BaseException:
        if teleop is not None:
            teleop.close()
        raise
    log.info("recording to %s", pipeline.recorder.capture_dir)
    if live_world is not None:  # the synthetic world's ground truth travels with its capture
        live_world.save(pipeline.recorder.capture_dir / "world.json")
    elif simulated:
        # The synthetic world's ground truth travels with its capture (evaluation, simulated providers).
        import shutil

        shutil.copyfile(Path(sources[0].config.run_dir) / "world.json", pipeline.recorder.capture_dir / "world.json")

    def request_stop(signum, _frame):
        if stop.is_set():
            log.warning("still finishing the capture; it will close as soon as the queues are written")
        log.info("%s received: finishing the capture", signal.Signals(signum).name)
        stop.set()

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, request_stop)
    reported = threading.Event()
    total = sum(len(getattr(source, "frames", ())) for source in sources) if simulated else 0
    reporter = _report_frames(pipeline, total, progress, reported) if progress is not None else None
    # Driven live, the synthetic run lasts --seconds, as a rendered one does.
    timer = threading.Timer(config.sim.seconds, stop.set) if live_world is not None else None
    if timer is not None:
        timer.daemon = True
        timer.start()
    # Under systemd (Type=notify): READY=1 once sensor data is recorded, watchdog pings, STOPPING=1.
    notifier = ServiceNotifier(stop, ready=lambda: set(pipeline.recorder.stats().messages_per_topic) - {"/tf_static"})
    try:
        return pipeline.run(stop if teleop is None else teleop.pipeline_stop)
    finally:
        notifier.close()
        if timer is not None:
            timer.cancel()
        if teleop is not None:
            teleop.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if reporter is not None:
            reported.set()
            reporter.join()
            progress(sum(pipeline.pose_counts.values()), total)


def describe_summary(summary: CaptureSummary) -> str:
    total = sum(summary.messages_per_topic.values())
    poses = summary.poses
    lines = [
        f"capture: {summary.capture_dir} ({total} messages in {summary.wall_seconds:.1f} s, {summary.cpu_seconds:.1f} s CPU)",
        f"poses: {poses.get('interpolated', 0)} interpolated, {poses.get('imu_propagated', 0)} IMU-propagated, "
        f"{poses.get('unposed', 0)} unposed",
        "dropped: " + ", ".join(f"{k} {v}" for k, v in summary.dropped.items()),
    ]
    if summary.skipped_low_disk:
        lines.append("not recorded while the disk was low: "
                     + ", ".join(f"{topic} {n}" for topic, n in sorted(summary.skipped_low_disk.items())))
    for pause in summary.image_pauses:
        lines.append(f"images paused for low disk: {pause.describe()}")
    if summary.recording_stopped:
        lines.append(f"RECORDING STOPPED EARLY: {summary.recording_stopped}; not recorded after it: "
                     + (", ".join(f"{t} {n}" for t, n in sorted(summary.skipped_after_stop.items())) or "nothing"))
    if summary.stream is not None:
        stream = summary.stream
        lines.append(f"stream: {stream.published_total} published, {stream.dropped_total} not streamed (backfill has them), "
                     f"{stream.backfill.queries} backfill queries answered with {stream.backfill.messages} messages")
    return "\n".join(lines)

"""`edge-agent doctor`: check the robot before a run and print a checklist with a fix for each failure.

Each check is a small function returning a `CheckResult` (PASS / FAIL / SKIP, one detail line, a fix
line on FAIL); `CHECKS` is the one table of them, in the order they print. Every check that touches
a device is bounded by a timeout, so the whole run takes a few seconds. A device the config does not
use (`--camera none`, base.enabled off, ...) is SKIP, never FAIL. With `--sim SCENE` the synthetic
devices stand in for the hardware: the CAN check talks to a simulated SCOUT MINI on a virtual bus
(shared/sim/scout_base.py, reached through edge_agent/sensors/sim_live.py), the camera, IMU and LIO are the synthetic world's (edge_agent/sensors/sim.py).

The hardware probes are injectable (`DoctorProbes`): tests pass a pyrealsense2 context or a free-space
function instead of the defaults; the product always uses the real ones.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Optional

from edge_agent.config import AgentConfig
from shared.errors import ConfigError

Status = Literal["PASS", "FAIL", "SKIP"]

RGBD_PAIR_BYTES = 685_000
"""Bytes one recorded RGB-D pair takes on disk (JPEG q90 colour + 16-bit depth, no chunk compression:
BENCHMARKS.md "MCAP chunk compression")."""
SYSTEM_STATE_CAN_ID = 0x211
"""The base's system state frame (AgileX V2, shared/scout_mini/agilex_v2.dbc), sent every 20 ms."""
OTHER_STREAMS_BYTES_PER_S = 100_000
"""IMU at 200 Hz, odometry, poses, TF, chassis and health together: a generous bound, bytes per second."""


@dataclass
class DoctorConfig(AgentConfig):
    """`edge-agent doctor`: the same config as `edge-agent run`, plus how long the checks may take."""

    capture_s: float = 600.0
    """Planned capture length, seconds (the disk check asks for room for it; --sim uses sim.seconds)."""
    imu_listen_s: float = 1.0
    """Seconds the CH110 port is read to measure its rate."""
    can_listen_s: float = 0.5
    """Seconds the CAN bus is listened to for the base's 0x211."""
    lio_listen_s: float = 1.5
    """Seconds the LIO odometry key is subscribed to."""
    zenoh_timeout_s: float = 2.0
    """Longest the Zenoh router check may take, seconds."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("capture_s", "imu_listen_s", "can_listen_s", "lio_listen_s", "zenoh_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"doctor {name} must be positive, got {getattr(self, name)!r}")


@dataclass
class CheckResult:
    """One line of the checklist."""

    name: str
    status: Status
    detail: str
    fix: str = ""
    required: bool = True
    """A FAIL of a required check makes the exit code non-zero."""


@dataclass
class DoctorProbes:
    """What the checks reach the machine through (tests pass their own)."""

    realsense_devices: Optional[Callable[[], list]] = None
    """The RealSense devices present (RealSenseDeviceInfo list); None = pyrealsense2's, from a new rs.context()."""
    free_bytes: Callable[[Path], int] = field(default=lambda path: shutil.disk_usage(path).free)
    """Free bytes on the file system holding `path`."""
    chronyc: Optional[str] = field(default_factory=lambda: shutil.which("chronyc"))
    """The chronyc binary, or None where chrony is not installed."""


def _simulated(config: DoctorConfig) -> bool:
    return config.sim.scene is not None or config.sim.replay is not None


def _sim_pass(name: str, config: DoctorConfig, what: str) -> CheckResult:
    scene = config.sim.scene or f"replay {config.sim.replay}"
    return CheckResult(name, "PASS", f"simulated: the synthetic world's {what} ({scene}); no hardware to probe")


def check_camera(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    name = "camera"
    if _simulated(config):
        return _sim_pass(name, config, "RGB-D camera")
    if config.camera == "none":
        return CheckResult(name, "SKIP", "not used (--camera none)")
    if config.realsense.playback_file:
        exists = Path(config.realsense.playback_file).is_file()
        return CheckResult(name, "PASS" if exists else "FAIL", f"playback of {config.realsense.playback_file}",
                           "" if exists else "give an existing .bag/.db3 in --realsense.playback-file")
    try:
        from edge_agent.sensors.realsense import list_devices
        devices = (probes.realsense_devices or list_devices)()
    except ImportError as error:
        return CheckResult(name, "FAIL", f"pyrealsense2 is not installed ({error})",
                           "pip install 'rag3dsg[edge]' (deploy/jetson/realsense.md)")
    wanted = [d for d in devices if config.realsense.serial in (None, d.serial)]
    if not wanted:
        asked = f"with serial {config.realsense.serial}" if config.realsense.serial else "at all"
        seen = "; ".join(str(d) for d in devices) or "none"
        return CheckResult(name, "FAIL", f"no RealSense camera found {asked} (devices present: {seen})",
                           "plug the D435 into a USB 3 port with a USB 3 cable and install librealsense's udev rules "
                           "(deploy/jetson/realsense.md), or record without it: --camera none")
    device = wanted[0]
    if device.usb_type and not device.usb_type.startswith("3"):
        return CheckResult(name, "FAIL", f"{device} is on USB {device.usb_type}: too slow for 640x480 RGB-D at 30 Hz",
                           "use a USB 3 port and cable (blue port; deploy/jetson/realsense.md)")
    return CheckResult(name, "PASS", str(device))


def check_imu(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    name = "CH110 IMU"
    if _simulated(config):
        return _sim_pass(name, config, "IMU")
    if config.imu == "none":
        return CheckResult(name, "SKIP", "not used (--imu none)")
    from edge_agent.sensors.ch110_serial import Ch110Imu

    cfg = config.ch110
    port = cfg.port
    if not os.path.exists(port):
        return CheckResult(name, "FAIL", f"serial port {port} does not exist",
                           "check the USB cable and the udev rule for /dev/ch110 (deploy/jetson/ch110.md), "
                           "set --ch110.port, or record without it: --imu none")
    if not os.access(port, os.R_OK | os.W_OK):
        return CheckResult(name, "FAIL", f"no permission to open {port}",
                           "add the user to the dialout group: sudo usermod -aG dialout $USER (deploy/jetson/ch110.md)")
    imu = Ch110Imu(cfg)  # the agent's own reader: same parser, same port settings
    counter = {"samples": 0}

    def count(_sample: Any) -> None:
        counter["samples"] += 1

    imu.start(count)
    try:
        time.sleep(config.imu_listen_s)
    finally:
        imu.stop()
    rate = counter["samples"] / config.imu_listen_s
    expected = cfg.expected_rate_hz
    detail = f"{port}: {counter['samples']} samples in {config.imu_listen_s:g} s = {rate:.0f} Hz (expected {expected:g} Hz)"
    if imu.stats.last_error and counter["samples"] == 0:
        detail += f"; {imu.stats.last_error}"
    if rate >= cfg.rate_warning_fraction * expected:
        return CheckResult(name, "PASS", detail)
    fix = ("nothing arrives: check the baud rate (--ch110.baud must equal the device's) and that the CH110 "
           "outputs 0x91 packets (deploy/jetson/ch110.md)" if counter["samples"] == 0 else
           "the rate is low: set the device's output rate and a baud rate that carries it (deploy/jetson/ch110.md)")
    return CheckResult(name, "FAIL", detail, fix)


def check_base(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    name = "SCOUT MINI (CAN)"
    base_cfg = config.base
    if _simulated(config) and (config.sim.teleop or base_cfg.enabled):  # the live sim drives a simulated base
        return _listen_for_base(name, "virtual", f"doctor-sim-{uuid.uuid4().hex[:8]}", base_cfg.bitrate,
                                config.can_listen_s, simulated=True)
    if not base_cfg.enabled:
        return CheckResult(name, "SKIP", "not used (base.enabled is off; --sim SCENE --teleop simulates one)")
    channel = base_cfg.channel
    up_fix = f"sudo ip link set {channel} up type can bitrate {base_cfg.bitrate} (deploy/jetson/scout_mini.md)"
    if base_cfg.interface == "socketcan":
        flags = Path(f"/sys/class/net/{channel}/flags")
        if not flags.exists():
            return CheckResult(name, "FAIL", f"CAN interface {channel} does not exist",
                               "plug in the USB-CAN adapter and load gs_usb: sudo modprobe gs_usb, then " + up_fix)
        if not int(flags.read_text().strip(), 16) & 1:
            return CheckResult(name, "FAIL", f"CAN interface {channel} is down", up_fix)
    return _listen_for_base(name, base_cfg.interface, channel, base_cfg.bitrate, config.can_listen_s)


def _listen_for_base(name: str, interface: str, channel: str, bitrate: int, listen_s: float,
                     simulated: bool = False) -> CheckResult:
    """Open the bus and wait up to `listen_s` for the base's 0x211 (system state, sent every 20 ms)."""
    import can

    sim_base = None
    if simulated:
        from edge_agent.sensors.sim_live import simulated_base

        sim_base = simulated_base(channel, interface)
    try:
        try:
            bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        except Exception as error:  # CanError, OSError: the bus cannot be opened
            return CheckResult(name, "FAIL", f"cannot open {interface} {channel}: {type(error).__name__}: {error}",
                               f"sudo ip link set {channel} up type can bitrate {bitrate} (deploy/jetson/scout_mini.md)")
        try:
            deadline = time.monotonic() + listen_s
            frames = 0
            while (left := deadline - time.monotonic()) > 0:
                message = bus.recv(timeout=left)
                if message is None:
                    break
                frames += 1
                if message.arbitration_id == SYSTEM_STATE_CAN_ID:
                    where = "simulated base on virtual CAN" if simulated else f"{interface} {channel}"
                    return CheckResult(name, "PASS", f"{where}: the base answers (0x211 system state)")
        finally:
            bus.shutdown()
    finally:
        if sim_base is not None:
            sim_base.stop()
    return CheckResult(name, "FAIL", f"{interface} {channel} is open but no 0x211 from the base in {listen_s:g} s "
                       f"({frames} other frames)",
                       "switch the SCOUT MINI on, check the CAN cable (CAN_H/CAN_L, 120 ohm termination) and the "
                       "bit rate 500000 (deploy/jetson/scout_mini.md)")


def check_lio(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    name = "LIO odometry"
    if _simulated(config):
        return _sim_pass(name, config, "LIO odometry")
    if config.odometry == "none":
        return CheckResult(name, "SKIP", "not used (--odometry none)")
    from edge_agent.sensors.lio import ZenohLioOdometry

    lio = ZenohLioOdometry(config.lio)  # the agent's own subscriber: same key, same decoding
    try:
        lio.start(lambda _sample: None)
    except Exception as error:  # zenoh's own error type, ImportError, a bad endpoint
        return CheckResult(name, "FAIL", f"cannot open the Zenoh session for {config.lio.key!r}: {error}",
                           "check --lio.zenoh (deploy/jetson/agent.yaml) and pip install 'rag3dsg[edge]'")
    try:
        time.sleep(config.lio_listen_s)
    finally:
        lio.stop()
    samples, errors = lio.stats.samples, lio.stats.errors
    detail = f"Zenoh key {config.lio.key!r}: {samples} odometry messages in {config.lio_listen_s:g} s"
    if samples:
        return CheckResult(name, "PASS", detail + f" ({samples / config.lio_listen_s:.0f} Hz)")
    if errors:
        return CheckResult(name, "FAIL", detail + f", {errors} undecodable: {lio.stats.last_error}",
                           "the key carries something else than nav_msgs/Odometry CDR: check --lio.key")
    return CheckResult(name, "FAIL", detail,
                       "start FAST-LIO2 and zenoh-bridge-ros2dds (its /Odometry becomes the key 'Odometry'), and "
                       "check the MID-360's network (deploy/jetson/clocks.md); or record without it: --odometry none")


def check_clocks(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    """The host clock against NTP/PTP through chrony; the device clocks the agent aligns itself at run time."""
    name = "clocks"
    if _simulated(config):
        return CheckResult(name, "SKIP", "simulated: every synthetic stream is stamped on the host clock", required=False)
    if probes.chronyc is None:
        return CheckResult(name, "SKIP", "offset unknown: chronyc is not installed (the agent still aligns the "
                           "CH110 and LiDAR clocks itself, reported on /agent/health)",
                           "sudo apt install chrony, and PTP for the MID-360 (deploy/jetson/clocks.md)", required=False)
    try:
        out = subprocess.run([probes.chronyc, "tracking"], capture_output=True, text=True, timeout=2.0)
    except (OSError, subprocess.TimeoutExpired) as error:
        return CheckResult(name, "FAIL", f"chronyc tracking failed: {error}", "sudo systemctl restart chrony "
                           "(deploy/jetson/clocks.md)", required=False)
    fields = {key.strip(): value.strip() for key, value in
              (line.split(":", 1) for line in out.stdout.splitlines() if ":" in line)}
    system_time, leap = fields.get("System time", ""), fields.get("Leap status", "")
    if out.returncode != 0 or not system_time:
        return CheckResult(name, "FAIL", f"chronyc tracking: {(out.stderr or out.stdout).strip()[:120]}",
                           "sudo systemctl restart chrony (deploy/jetson/clocks.md)", required=False)
    try:
        offset_s = float(system_time.split()[0])
    except ValueError:
        offset_s = float("nan")
    if leap == "Normal" and abs(offset_s) < 0.005:
        return CheckResult(name, "PASS", f"chrony: {system_time}, leap status {leap}", required=False)
    return CheckResult(name, "FAIL", f"chrony: {system_time}, leap status {leap or '?'}",
                       "wait for chrony to converge or check its sources: chronyc sources (deploy/jetson/clocks.md)",
                       required=False)


def capture_bytes_per_s(config: DoctorConfig) -> float:
    """Bytes per second the configured streams write (RGB-D pairs at the camera rate, plus the rest)."""
    if _simulated(config):
        camera_hz = config.sim.camera_rate_hz if config.sim.teleop else 30.0
    else:
        camera_hz = config.realsense.color_fps if config.camera != "none" else 0.0
    return camera_hz * RGBD_PAIR_BYTES + OTHER_STREAMS_BYTES_PER_S


def check_disk(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    name = "disk"
    out = Path(config.recorder.output_dir)
    probe = out
    while not probe.exists() and probe != probe.parent:  # the recorder creates the folder; measure where it will be
        probe = probe.parent
    seconds = config.sim.seconds if _simulated(config) else config.capture_s
    rate = capture_bytes_per_s(config)
    needed = int(rate * seconds) + config.recorder.min_free_disk_bytes
    free = probes.free_bytes(probe)
    detail = (f"{out}: {free / 1e9:.1f} GB free; a {seconds:g} s capture needs {needed / 1e9:.1f} GB "
              f"({rate / 1e6:.1f} MB/s + the recorder's {config.recorder.min_free_disk_bytes / 1e9:.1f} GB reserve)")
    if free >= needed:
        return CheckResult(name, "PASS", detail)
    return CheckResult(name, "FAIL", detail, "free space, point --recorder.output-dir (--out) at a larger disk, "
                       "or plan a shorter capture (--capture-s)")


def check_zenoh_router(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    name = "Zenoh router"
    if not config.stream.enabled:
        return CheckResult(name, "SKIP", "streaming is off (stream.enabled)")
    if not config.stream.zenoh.connect:
        return CheckResult(name, "SKIP", "no router to reach: stream.zenoh has no connect endpoint (peer mode on the LAN)")
    from dataclasses import replace

    from shared.zenoh_session import open_session

    zenoh_cfg = replace(config.stream.zenoh, mode="client", listen=[])  # a client opens only with a router answering

    result: dict[str, Any] = {}

    def attempt() -> None:  # zenoh.open in client mode blocks until a router answers or its own timeout
        try:
            open_session(zenoh_cfg).close()
            result["ok"] = True
        except Exception as error:
            result["error"] = error

    thread = threading.Thread(target=attempt, name="doctor-zenoh", daemon=True)
    thread.start()
    thread.join(config.zenoh_timeout_s)
    endpoints = ", ".join(zenoh_cfg.connect)
    if result.get("ok"):
        return CheckResult(name, "PASS", f"client session to {endpoints} opened")
    error = result.get("error")  # zenoh's message ends with the Rust source location: not for the user
    why = str(error).split("  at ")[0].strip() if error else f"no answer within {config.zenoh_timeout_s:g} s"
    return CheckResult(name, "FAIL", f"cannot reach the router at {endpoints}: {why}",
                       "start the router on the server and check the address, port and firewall (deploy/README.md)")


def check_tls(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    """The stream's certificates (shared/tls_files.py): present, in date, signed by the CA and
    matching their key; the same check the agent makes before it opens its session."""
    name = "TLS"
    tls = config.stream.zenoh.tls
    if not config.stream.enabled or not tls.enabled:
        return CheckResult(name, "SKIP", "TLS: not configured (stream.zenoh.tls.root_ca is empty)", required=False)
    from shared.errors import ConfigError
    from shared.tls_files import check_tls_files

    try:
        check_tls_files(tls)
    except ConfigError as error:
        return CheckResult(name, "FAIL", str(error),
                           "issue the robot a certificate from the server's CA: deploy/server/make_certs.py issue robot "
                           f"{config.robot} (deploy/server/README.md), and point stream.zenoh.tls at it")
    return CheckResult(name, "PASS", f"{tls.certificate}: in date, signed by {tls.root_ca}, matches {tls.private_key}")


def check_stream_key(config: DoctorConfig, probes: DoctorProbes) -> CheckResult:
    """The stream key the agent signs with (stream.key_file): readable, long enough, private;
    `edge-agent run` refuses to start without it once it is configured."""
    name = "stream key"
    path = config.stream.key_file
    if not config.stream.enabled:
        return CheckResult(name, "SKIP", "streaming is off (stream.enabled)", required=False)
    fix = ("make one on the robot and copy the same file to the server's key_dir as <robot>.key: "
           f"python -c \"import secrets; print(secrets.token_hex(32))\" > {path or '/etc/rag3dsg/stream.key'}; "
           "chmod 600 it (deploy/README.md)")
    if not path:
        return CheckResult(name, "FAIL", "stream.key_file is not set: the stream is unsigned, so the server cannot "
                                         "tell the robot from anyone else the router admits", fix, required=False)
    from shared.stream import load_stream_key

    try:
        load_stream_key(path)
    except (OSError, ValueError) as error:
        return CheckResult(name, "FAIL", str(error), fix)
    return CheckResult(name, "PASS", f"{path}: readable; the server's key_dir needs the same file as {config.robot}.key")


CHECKS: tuple[Callable[[DoctorConfig, DoctorProbes], CheckResult], ...] = (
    check_camera, check_imu, check_base, check_lio, check_clocks, check_disk, check_zenoh_router, check_tls,
    check_stream_key,
)
"""The checklist, in the order it prints."""


def run_checks(config: DoctorConfig, probes: DoctorProbes | None = None) -> list[CheckResult]:
    probes = probes or DoctorProbes()
    return [check(config, probes) for check in CHECKS]


def format_results(results: list[CheckResult]) -> str:
    width = max(len(r.name) for r in results)
    lines = []
    for r in results:
        lines.append(f"{r.status:<4}  {r.name:<{width}}  {r.detail}")
        if r.status == "FAIL" or (r.fix and r.status == "SKIP"):
            lines.append(f"{'':<4}  {'':<{width}}  fix: {r.fix}")
    failed = [r.name for r in results if r.status == "FAIL" and r.required]
    optional = [r.name for r in results if r.status == "FAIL" and not r.required]
    lines.append(f"doctor: {len(failed)} required check(s) failed: {', '.join(failed)}" if failed
                 else "doctor: ready to run" + (f" (failed, not required: {', '.join(optional)})" if optional else ""))
    return "\n".join(lines)


def exit_code(results: list[CheckResult]) -> int:
    """1 when a required check failed, else 0."""
    return 1 if any(r.status == "FAIL" and r.required for r in results) else 0

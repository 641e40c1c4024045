"""`edge-agent doctor` against the simulated robot and with each device missing.

Real parts throughout: pyrealsense2's own context (no camera on the test machine), the agent's CH110
reader on a pseudo-terminal (tests/test_ch110_serial.py PtyDevice), python-can's virtual bus with the
simulated SCOUT MINI (shared/sim/scout_base.py) or nothing on it, Zenoh sessions on loopback. The test
doubles here say what they are: RealSenseDeviceInfo lists standing in for enumerated cameras (an
rs.software_device does not enumerate in an rs.context), and a free-space function for a small disk.
"""

from __future__ import annotations

import threading
import time
import uuid

import numpy as np
import pytest

from edge_agent.cli import main
from edge_agent.doctor import DoctorConfig, DoctorProbes, exit_code, format_results, run_checks
from edge_agent.sensors.base import OdometrySample
from edge_agent.sensors.ch110 import encode_frame
from edge_agent.sensors.lio import odometry_cdr
from edge_agent.sensors.realsense import RealSenseDeviceInfo
from shared.config import parse_cli
from shared.se3 import Pose
from shared.sim.scout_base import SimulatedScoutBase
from shared.zenoh_session import open_session
from tests.ch110_util import packets_from_record, simulated_record
from tests.pki_util import make_certs_module
from tests.test_ch110_serial import PtyDevice
from tests.zenoh_util import connecting, free_tcp_port

NOTHING_ELSE = ["--camera", "none", "--imu", "none", "--odometry", "none"]
"""Flags that leave only the device under test (everything else SKIP)."""


def doctor(args: list[str], tmp_path, probes: DoctorProbes | None = None) -> tuple[dict, str, int]:
    """Run the checks for `args` (capture into tmp_path); the results by name, the printed text, the exit code."""
    config = parse_cli(DoctorConfig, [*args, "--out", str(tmp_path / "captures")], prog="edge-agent doctor")
    results = run_checks(config, probes or DoctorProbes(free_bytes=lambda _path: 10**12))
    text = format_results(results)
    print(text)
    return {r.name: r for r in results}, text, exit_code(results)


def assert_only_failure(results: dict, name: str, text: str, code: int, *fix_words: str) -> None:
    assert code == 1
    assert results[name].status == "FAIL"
    assert [r.name for r in results.values() if r.status == "FAIL" and r.required] == [name]
    lines = text.splitlines()
    fail_at = next(i for i, line in enumerate(lines) if line.startswith("FAIL") and name in line)
    fix_line = lines[fail_at + 1]
    assert fix_line.strip().startswith("fix:")
    for word in fix_words:
        assert word in fix_line, (word, fix_line)


def test_a_healthy_simulated_robot_passes_everything_that_applies(tmp_path, capsys):
    started = time.monotonic()
    code = main(["doctor", "--sim", "office", "--teleop", "--seconds", "10", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0, out
    lines = out.splitlines()
    for name in ("camera", "CH110 IMU", "SCOUT MINI (CAN)", "LIO odometry", "disk"):
        assert any(l.startswith("PASS") and name in l for l in lines), (name, out)
    assert not any(l.startswith("FAIL") for l in lines)
    assert "simulated base on virtual CAN: the base answers" in out
    assert "TLS: not configured" in out
    assert lines[-1] == "doctor: ready to run"
    assert time.monotonic() - started < 5.0  # "a few seconds", with room for a loaded machine


def test_nothing_used_is_all_skip_and_exit_0(tmp_path):
    results, _, code = doctor(NOTHING_ELSE, tmp_path)
    assert code == 0
    assert {n: r.status for n, r in results.items() if n in ("camera", "CH110 IMU", "SCOUT MINI (CAN)", "LIO odometry")} \
        == {"camera": "SKIP", "CH110 IMU": "SKIP", "SCOUT MINI (CAN)": "SKIP", "LIO odometry": "SKIP"}
    assert results["disk"].status == "PASS"


def test_no_realsense_in_the_sdk_context_fails_with_the_udev_fix(tmp_path):
    from edge_agent.sensors.realsense import list_devices

    pytest.importorskip("pyrealsense2")
    if list_devices():
        pytest.skip("a RealSense camera is plugged into this machine")
    results, text, code = doctor(["--imu", "none", "--odometry", "none"], tmp_path)  # the real SDK, no camera
    assert "no RealSense camera found at all (devices present: none)" in results["camera"].detail
    assert_only_failure(results, "camera", text, code, "USB 3", "udev", "deploy/jetson/realsense.md", "--camera none")


def test_a_camera_on_usb_2_fails_and_on_usb_3_passes_with_model_and_firmware(tmp_path):
    def enumerated(usb):  # stands in for what pyrealsense2 enumerates
        return DoctorProbes(free_bytes=lambda _p: 10**12, realsense_devices=lambda: [
            RealSenseDeviceInfo("Intel RealSense D435", "012345678901", usb, "5.16.0.1")])

    args = ["--imu", "none", "--odometry", "none"]
    results, text, code = doctor(args, tmp_path, enumerated("2.1"))
    assert_only_failure(results, "camera", text, code, "USB 3")
    results, _, code = doctor(args, tmp_path, enumerated("3.2"))
    assert code == 0 and results["camera"].status == "PASS"
    assert results["camera"].detail == "Intel RealSense D435 serial 012345678901 (USB 3.2, firmware 5.16.0.1)"
    results, text, code = doctor([*args, "--realsense.serial", "999"], tmp_path, enumerated("3.2"))
    assert_only_failure(results, "camera", text, code, "USB 3")
    assert "with serial 999" in results["camera"].detail


def test_a_missing_ch110_port_fails_with_the_udev_fix(tmp_path):
    args = ["--camera", "none", "--odometry", "none", "--ch110.port", str(tmp_path / "no-such-tty")]
    results, text, code = doctor(args, tmp_path)
    assert f"serial port {tmp_path / 'no-such-tty'} does not exist" == results["CH110 IMU"].detail
    assert_only_failure(results, "CH110 IMU", text, code, "udev", "deploy/jetson/ch110.md", "--imu none")


def test_a_ch110_port_that_sends_nothing_fails(tmp_path):
    device = PtyDevice(tmp_path / "ch110")
    try:
        args = ["--camera", "none", "--odometry", "none", "--ch110.port", str(device.link), "--imu-listen-s", "0.5"]
        results, text, code = doctor(args, tmp_path)
    finally:
        device.close()
    assert "0 samples in 0.5 s = 0 Hz (expected 200 Hz)" in results["CH110 IMU"].detail
    assert_only_failure(results, "CH110 IMU", text, code, "baud")


def test_a_ch110_streaming_at_its_rate_passes(tmp_path):
    device = PtyDevice(tmp_path / "ch110")
    frames = [encode_frame(p) for p in packets_from_record(simulated_record(400))]
    stop = threading.Event()

    def stream():  # 200 Hz, like the device, until the check is over
        start = time.monotonic()
        for i, frame in enumerate(frames):
            if stop.is_set():
                return
            time.sleep(max(0.0, start + i / 200.0 - time.monotonic()))
            device.write(frame)

    writer = threading.Thread(target=stream, daemon=True)
    writer.start()
    try:
        results, _, code = doctor(["--camera", "none", "--odometry", "none", "--ch110.port", str(device.link)], tmp_path)
    finally:
        stop.set()
        writer.join()
        device.close()
    assert code == 0, results["CH110 IMU"].detail
    assert results["CH110 IMU"].status == "PASS"


def test_a_can_bus_without_the_base_fails_and_with_the_simulated_base_passes(tmp_path):
    channel = f"doctor-test-{uuid.uuid4().hex[:8]}"
    args = [*NOTHING_ELSE, "--base.enabled", "--base.interface", "virtual", "--base.channel", channel]
    results, text, code = doctor(args, tmp_path)
    assert "no 0x211 from the base in 0.5 s" in results["SCOUT MINI (CAN)"].detail
    assert_only_failure(results, "SCOUT MINI (CAN)", text, code, "switch the SCOUT MINI on", "500000")
    with SimulatedScoutBase(channel):
        results, _, code = doctor(args, tmp_path)
    assert code == 0 and results["SCOUT MINI (CAN)"].status == "PASS"


def test_a_missing_socketcan_interface_fails_with_the_ip_link_fix(tmp_path):
    args = [*NOTHING_ELSE, "--base.enabled", "--base.channel", "can9doctor"]
    results, text, code = doctor(args, tmp_path)
    assert results["SCOUT MINI (CAN)"].detail == "CAN interface can9doctor does not exist"
    assert_only_failure(results, "SCOUT MINI (CAN)", text, code,
                        "sudo ip link set can9doctor up type can bitrate 500000", "gs_usb")


def lio_args(port: int, listen_s: float = 1.0) -> list[str]:
    return ["--camera", "none", "--imu", "none", "--lio.zenoh.listen", f"tcp/127.0.0.1:{port}",
            "--lio.zenoh.no-multicast-scouting", "--lio-listen-s", str(listen_s)]


def test_silent_lio_odometry_fails_with_the_bridge_fix(tmp_path):
    results, text, code = doctor(lio_args(free_tcp_port()), tmp_path)  # a loopback session, nothing published
    assert results["LIO odometry"].detail == "Zenoh key 'Odometry': 0 odometry messages in 1 s"
    assert_only_failure(results, "LIO odometry", text, code, "zenoh-bridge-ros2dds", "--odometry none")


def test_lio_odometry_arriving_passes(tmp_path):
    port = free_tcp_port()
    stop = threading.Event()
    sample = OdometrySample(device_stamp_ns=1, host_receive_ns=0, stamp_ns=None, pose=Pose.identity(),
                            linear_velocity=np.zeros(3), angular_velocity=np.zeros(3))

    def bridge():  # stands where zenoh-bridge-ros2dds is: connects to the agent's session and publishes at 20 Hz
        while not stop.is_set():
            try:
                session = open_session(connecting(port))
                break
            except Exception:  # the doctor's session is not listening yet
                time.sleep(0.05)
        else:
            return
        publisher = session.declare_publisher("Odometry")
        while not stop.wait(0.05):
            publisher.put(odometry_cdr(sample))
        publisher.undeclare()
        session.close()

    thread = threading.Thread(target=bridge, daemon=True)
    thread.start()
    try:
        # 3 s: the stand-in bridge has to find the doctor's session first, which a loaded machine
        # can take more than the 1 s of the silent case to do (it failed once so under load)
        results, _, code = doctor(lio_args(port, listen_s=3.0), tmp_path)
    finally:
        stop.set()
        thread.join()
    assert code == 0, results["LIO odometry"].detail
    assert results["LIO odometry"].status == "PASS"


def test_too_little_disk_for_the_planned_capture_fails(tmp_path):
    small = DoctorProbes(free_bytes=lambda _path: 2 * 10**9)  # stands in for a nearly full disk
    results, text, code = doctor([*NOTHING_ELSE, "--camera", "realsense", "--capture-s", "600"], tmp_path,
                                 DoctorProbes(free_bytes=small.free_bytes, realsense_devices=lambda: [
                                     RealSenseDeviceInfo("Intel RealSense D435", "1", "3.2", "5.16.0.1")]))
    assert results["disk"].detail.endswith("2.0 GB free; a 600 s capture needs 13.5 GB (20.6 MB/s + the recorder's "
                                           "1.1 GB reserve)")
    assert_only_failure(results, "disk", text, code, "--capture-s", "--out")
    results, _, code = doctor([*NOTHING_ELSE, "--capture-s", "600"], tmp_path, small)  # no camera: 0.1 MB/s fits
    assert code == 0 and results["disk"].status == "PASS"


def test_an_unreachable_zenoh_router_fails_and_a_running_one_passes(tmp_path):
    import zenoh

    port = free_tcp_port()
    args = [*NOTHING_ELSE, "--stream.enabled", "--stream.zenoh.connect", f"tcp/127.0.0.1:{port}",
            "--stream.zenoh.no-multicast-scouting"]
    results, text, code = doctor(args, tmp_path)
    assert f"cannot reach the router at tcp/127.0.0.1:{port}" in results["Zenoh router"].detail
    assert "orchestrator.rs" not in text
    assert_only_failure(results, "Zenoh router", text, code, "start the router")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(conf)
    try:
        results, _, code = doctor(args, tmp_path)
    finally:
        router.close()
    assert code == 0, results["Zenoh router"].detail
    assert results["Zenoh router"].status == "PASS"


CHRONY_TRACKING = """Reference ID    : C0A80101 (192.168.1.1)
Stratum         : 3
System time     : {offset} seconds fast of NTP time
Last offset     : +0.000001234 seconds
Leap status     : {leap}
"""


def fake_chronyc(tmp_path, offset: str, leap: str) -> str:
    """A stand-in for chronyc: a script printing what `chronyc tracking` prints."""
    script = tmp_path / "chronyc"
    script.write_text("#!/bin/sh\ncat <<'END'\n" + CHRONY_TRACKING.format(offset=offset, leap=leap) + "END\n")
    script.chmod(0o755)
    return str(script)


def test_clocks_from_chronyc_tracking_and_unknown_without_it(tmp_path):
    def clocks(chronyc):
        results, text, code = doctor(NOTHING_ELSE, tmp_path, DoctorProbes(free_bytes=lambda _p: 10**12, chronyc=chronyc))
        return results["clocks"], text, code

    result, _, code = clocks(fake_chronyc(tmp_path, "0.000012345", "Normal"))
    assert (result.status, code) == ("PASS", 0)
    assert result.detail == "chrony: 0.000012345 seconds fast of NTP time, leap status Normal"
    result, text, code = clocks(fake_chronyc(tmp_path, "0.250000000", "Not synchronised"))
    assert result.status == "FAIL" and "chronyc sources" in result.fix and "fix: wait for chrony" in text
    assert code == 0  # not required: the agent aligns the device clocks itself
    assert text.splitlines()[-1] == "doctor: ready to run (failed, not required: clocks)"
    result, text, code = clocks(None)
    assert result.status == "SKIP" and result.detail.startswith("offset unknown: chronyc is not installed")
    assert "fix: sudo apt install chrony" in text and code == 0


def _tls_flags(ca, who) -> list[str]:
    return ["--stream.enabled", "--stream.zenoh.tls.root-ca", str(ca / "ca.pem"),
            "--stream.zenoh.tls.certificate", str(who / "cert.pem"), "--stream.zenoh.tls.private-key", str(who / "key.pem")]


def test_the_robots_certificate_passes_and_one_from_another_ca_or_missing_fails_with_the_fix(tmp_path):
    pytest.importorskip("cryptography")
    certs = make_certs_module()
    certs.make_ca(tmp_path / "ca")
    certs.issue("robot", "scout", tmp_path / "ca", tmp_path / "scout")
    certs.make_ca(tmp_path / "other-ca")
    certs.issue("robot", "scout", tmp_path / "other-ca", tmp_path / "impostor")

    results, _, code = doctor([*NOTHING_ELSE, *_tls_flags(tmp_path / "ca", tmp_path / "scout")], tmp_path)
    assert code == 0 and results["TLS"].status == "PASS", results["TLS"]
    results, text, code = doctor([*NOTHING_ELSE, *_tls_flags(tmp_path / "ca", tmp_path / "impostor")], tmp_path)
    assert_only_failure(results, "TLS", text, code, "make_certs.py issue robot scout")
    (tmp_path / "scout" / "key.pem").unlink()
    results, text, code = doctor([*NOTHING_ELSE, *_tls_flags(tmp_path / "ca", tmp_path / "scout")], tmp_path)
    assert_only_failure(results, "TLS", text, code, "make_certs.py")
    assert "key.pem" in results["TLS"].detail
    results, _, _ = doctor(NOTHING_ELSE, tmp_path)
    assert results["TLS"].status == "SKIP"


def test_the_stream_key_is_checked_when_streaming(tmp_path):
    streaming = [*NOTHING_ELSE, "--stream.enabled"]  # peer mode, no router to check
    results, text, code = doctor([*streaming, "--stream.key-file", str(tmp_path / "none.key")], tmp_path)
    assert_only_failure(results, "stream key", text, code, "secrets.token_hex(32)", "chmod 600")
    assert "cannot be read" in results["stream key"].detail
    (tmp_path / "short.key").write_text("abcd")
    results, text, code = doctor([*streaming, "--stream.key-file", str(tmp_path / "short.key")], tmp_path)
    assert_only_failure(results, "stream key", text, code, "secrets.token_hex(32)")
    (tmp_path / "good.key").write_text("ab" * 32)
    (tmp_path / "good.key").chmod(0o600)
    results, _, code = doctor([*streaming, "--stream.key-file", str(tmp_path / "good.key")], tmp_path)
    assert code == 0 and results["stream key"].status == "PASS" and "scout.key" in results["stream key"].detail
    results, _, code = doctor([*streaming, "--stream.key-file", ""], tmp_path)  # unsigned: warned, not required
    assert code == 0 and results["stream key"].status == "FAIL" and not results["stream key"].required
    results, _, _ = doctor(NOTHING_ELSE, tmp_path)
    assert results["stream key"].status == "SKIP"

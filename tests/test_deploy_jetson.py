"""deploy/jetson/: the units, udev rules, .network and bridge config parse and say what the robot
needs; setup.sh is idempotent in --dry-run and real --root runs; the agent's sd_notify messages
arrive on a real datagram socket, in order."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from edge_agent import systemd_notify
from edge_agent.sensors.lio import LioConfig

JETSON = Path(__file__).resolve().parents[1] / "deploy" / "jetson"
SETUP = JETSON / "setup.sh"


def parse_ini(path: Path) -> dict[str, dict[str, list[str]]]:
    """A systemd-style INI file: [Section] then Key=value lines (keys may repeat); comments '#'/';'."""
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line[0] in "#;":
            continue
        if re.fullmatch(r"\[[A-Za-z]+\]", line):
            current = sections.setdefault(line[1:-1], {})
            continue
        key, sep, value = line.partition("=")
        assert sep and current is not None and re.fullmatch(r"[A-Za-z]+", key), f"{path.name}:{number}: {line!r}"
        current.setdefault(key, []).append(value)
    return sections


UDEV_MATCH_KEYS = {"SUBSYSTEM", "SUBSYSTEMS", "KERNEL", "ACTION", "DRIVERS", "ATTRS", "ENV"}
UDEV_ASSIGN_KEYS = {"SYMLINK", "GROUP", "MODE", "NAME", "ENV", "TAG"}
UDEV_TOKEN = re.compile(r'(?P<key>[A-Z]+)(\{(?P<attr>[A-Za-z_]+)\})?(?P<op>==|!=|\+=|:=|=)"(?P<value>[^"]*)"')


def parse_udev(path: Path) -> list[list[dict[str, str]]]:
    """udev rules: each line comma-separated `KEY=="v"` matches and `KEY="v"` assignments, known keys only."""
    rules = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens = []
        for text in line.split(", "):
            token = UDEV_TOKEN.fullmatch(text.strip())
            assert token, f"{path.name}:{number}: not KEY==\"value\" or KEY=\"value\": {text!r}"
            known = UDEV_MATCH_KEYS if token["op"] in ("==", "!=") else UDEV_ASSIGN_KEYS
            assert token["key"] in known, f"{path.name}:{number}: unknown key {token['key']} for {token['op']}"
            tokens.append(token.groupdict())
        assert any(t["op"] == "==" for t in tokens) and any(t["op"] != "==" for t in tokens), f"{path.name}:{number}"
        rules.append(tokens)
    return rules


def matches(rule: list[dict[str, str]]) -> dict[str, str]:
    return {(t["attr"] or t["key"]): t["value"] for t in rule if t["op"] == "=="}


def test_the_udev_rules_name_the_devices():
    (ch110,) = parse_udev(JETSON / "99-ch110.rules")
    assert matches(ch110) == {"SUBSYSTEM": "tty", "idVendor": "10c4", "idProduct": "ea60"}
    assert {"key": "SYMLINK", "attr": None, "op": "+=", "value": "ch110"} in ch110
    d435 = parse_udev(JETSON / "99-realsense-d435.rules")
    assert all(matches(rule)["idVendor"] == "8086" and matches(rule)["idProduct"] == "0b07" for rule in d435)
    (can,) = parse_udev(JETSON / "99-usb-can.rules")
    assert matches(can)["DRIVERS"] == "gs_usb" and (matches(can)["idVendor"], matches(can)["idProduct"]) == ("1d50", "606f")
    assert {"key": "NAME", "attr": None, "op": "=", "value": "can0"} in can


def test_the_udev_parser_rejects_a_broken_rule(tmp_path):
    bad = tmp_path / "bad.rules"
    bad.write_text('SUBSYSTEM=="tty", ATTRS{idVendor}=10c4, SYMLINK+="x"\n')
    with pytest.raises(AssertionError, match="not KEY"):
        parse_udev(bad)


def test_can0_comes_up_at_500_kbits_and_scout_mini_md_points_at_the_file():
    network = parse_ini(JETSON / "80-can0.network")
    assert network["Match"] == {"Name": ["can0"]}
    assert network["CAN"] == {"BitRate": ["500000"], "RestartSec": ["100ms"]}
    assert network["Link"] == {"RequiredForOnline": ["no"]}
    assert "80-can0.network" in (JETSON / "scout_mini.md").read_text()


def test_the_edge_agent_unit_is_a_notify_service_after_its_devices():
    unit = parse_ini(JETSON / "edge-agent.service")
    service = unit["Service"]
    assert service["Type"] == ["notify"] and service["Restart"] == ["on-failure"]
    assert service["KillSignal"] == ["SIGTERM"] and int(service["TimeoutStopSec"][0]) >= 60
    assert int(service["WatchdogSec"][0]) > 0 and service["StandardOutput"] == ["journal"]
    after = " ".join(unit["Unit"]["After"]).split()
    wants = " ".join(unit["Unit"]["Wants"]).split()
    for dependency in ("network-online.target", "dev-ch110.device", "sys-subsystem-net-devices-can0.device"):
        assert dependency in after and dependency in wants
    assert service["ExecStart"][0].startswith("/opt/rag3dsg/venv/bin/edge-agent run ")


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
@pytest.mark.parametrize("name", ["edge-agent.service", "zenoh-bridge-ros2dds.service"])
def test_systemd_analyze_verifies_the_units(tmp_path, name):
    # verify also checks that ExecStart's binary exists: point it at ones that exist here.
    text = (JETSON / name).read_text()
    text = text.replace("/opt/rag3dsg/venv/bin/edge-agent", shutil.which("true") or "/bin/true")
    text = text.replace("/usr/local/bin/zenoh-bridge-ros2dds", shutil.which("true") or "/bin/true")
    (tmp_path / name).write_text(text)
    done = subprocess.run(["systemd-analyze", "verify", str(tmp_path / name)], capture_output=True, text=True)
    assert done.returncode == 0 and name not in done.stderr, done.stderr


def test_the_bridge_carries_only_odometry_under_the_key_the_agent_reads():
    import zenoh

    config = zenoh.Config.from_json5((JETSON / "zenoh-bridge-ros2dds.json5").read_text())
    import json

    allow = json.loads(config.get_json("plugins/ros2dds/allow"))
    assert allow.pop("publishers") == ["/Odometry"] and all(v == [] for v in allow.values()) and len(allow) == 5
    namespace = json.loads(config.get_json("plugins/ros2dds/namespace"))
    # The bridge's key is the topic without its slash, under the namespace ("/" adds nothing).
    assert namespace == "/" and LioConfig().key == "Odometry"


def tree_hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() + oct(p.stat().st_mode)
            for p in sorted(root.rglob("*")) if p.is_file()}


def setup(*args: str) -> subprocess.CompletedProcess:
    done = subprocess.run(["bash", str(SETUP), *args], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done


def test_setup_dry_run_twice_prints_every_action_and_changes_nothing(tmp_path):
    first = setup("--dry-run", "--root", str(tmp_path))
    second = setup("--dry-run", "--root", str(tmp_path))
    assert list(tmp_path.iterdir()) == []
    # The same actions both times, but for the stream key's random content (never printed).
    assert first.stdout == second.stdout
    for action in ("pip install", "[edge]", "/etc/udev/rules.d/99-ch110.rules", "80-can0.network",
                   "edge-agent.service", "systemctl enable", "udevadm control --reload-rules"):
        assert action in first.stdout, action


def test_a_second_real_run_into_a_root_changes_nothing(tmp_path):
    args = ("--root", str(tmp_path), "--no-install", "--no-systemctl", "--ch110-serial", "0001")
    setup(*args)
    installed = tree_hashes(tmp_path)
    assert "etc/systemd/system/edge-agent.service" in installed and "etc/rag3dsg/stream.key" in installed
    rule = (tmp_path / "etc/udev/rules.d/99-ch110.rules").read_text()
    assert 'ATTRS{serial}=="0001"' in rule
    assert matches(parse_udev(tmp_path / "etc/udev/rules.d/99-ch110.rules")[0])["serial"] == "0001"
    assert oct((tmp_path / "etc/rag3dsg/stream.key").stat().st_mode & 0o777) == "0o600"
    from shared.stream import load_stream_key

    assert len(load_stream_key(tmp_path / "etc/rag3dsg/stream.key")) == 32  # the key the agent reads
    second = setup(*args)
    assert tree_hashes(tmp_path) == installed
    assert "+ install" not in second.stdout and "+ mkdir" not in second.stdout


def test_setup_refuses_bad_options_in_one_line(tmp_path):
    done = subprocess.run(["bash", str(SETUP), "--root", str(tmp_path), "--ch110-usb-id", "10C4-EA60"],
                          capture_output=True, text=True)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "--ch110-usb-id" in done.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(shutil.which("shellcheck") is None, reason="shellcheck not installed")
def test_shellcheck_passes():
    subprocess.run(["shellcheck", str(SETUP)], check=True)


class NotifySocket:
    """systemd's side, for the test: a datagram socket that collects what the agent sends."""

    def __init__(self, address: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(5)

    def receive_until(self, message: str) -> list[str]:
        got = []
        while message not in got:
            got.append(self.sock.recv(4096).decode())
        return got


def test_notifier_sends_ready_watchdog_and_stopping_in_order(tmp_path, monkeypatch):
    server = NotifySocket(str(tmp_path / "notify"))
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))
    monkeypatch.setenv("WATCHDOG_USEC", "100000")  # pings every 50 ms
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    stop, recording = threading.Event(), threading.Event()
    notifier = systemd_notify.ServiceNotifier(stop, ready=recording.is_set, poll_s=0.01)
    time.sleep(0.1)
    server.sock.settimeout(0.05)
    with pytest.raises(socket.timeout):  # nothing before the capture records
        server.sock.recv(4096)
    server.sock.settimeout(5)
    recording.set()
    got = server.receive_until("WATCHDOG=1")
    got += server.receive_until("WATCHDOG=1")
    stop.set()
    got += server.receive_until("STOPPING=1")
    notifier.close()
    assert got[0] == "READY=1" and got[-1] == "STOPPING=1"
    assert set(got[1:-1]) == {"WATCHDOG=1"} and len(got) >= 4
    server.sock.settimeout(0.1)
    with pytest.raises(socket.timeout):  # STOPPING=1 once, nothing after it
        server.sock.recv(4096)


def test_notify_reaches_an_abstract_socket(monkeypatch):
    name = f"rag3dsg-test-{os.getpid()}"
    server = NotifySocket("\0" + name)
    monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
    assert systemd_notify.notify("READY=1")
    assert server.sock.recv(4096) == b"READY=1"


def test_without_notify_socket_nothing_is_sent_and_no_thread_starts(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    before = threading.active_count()
    notifier = systemd_notify.ServiceNotifier(threading.Event(), ready=lambda: True)
    assert threading.active_count() == before and not systemd_notify.notify("READY=1")
    notifier.close()


def test_the_watchdog_interval_is_half_of_watchdog_usec_for_this_process_only(monkeypatch):
    monkeypatch.setenv("WATCHDOG_USEC", "30000000")
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    assert systemd_notify.watchdog_interval_s() == 15.0
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid() + 1))
    assert systemd_notify.watchdog_interval_s() is None
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    monkeypatch.setenv("WATCHDOG_USEC", "soon")
    assert systemd_notify.watchdog_interval_s() is None


def test_a_dead_notify_socket_is_a_warning_not_a_crash(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "nobody"))
    assert not systemd_notify.notify("READY=1")
    assert "sd_notify 'READY=1'" in caplog.text


@pytest.mark.slow
def test_run_agent_tells_systemd_ready_then_stopping(tmp_path, monkeypatch):
    from shared.sim.pipeline import SimConfig, run_sim
    from tests.sim_util import replay_agent_config
    from edge_agent.run import run_agent

    run_sim(SimConfig(scene="office", seed=3, seconds=1.0, out=tmp_path / "sim"))
    server = NotifySocket(str(tmp_path / "notify"))
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)
    summary = run_agent(replay_agent_config(tmp_path / "sim", tmp_path / "captures"))
    assert summary.capture_dir.is_dir()
    assert server.receive_until("STOPPING=1") == ["READY=1", "STOPPING=1"]

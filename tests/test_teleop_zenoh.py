"""Teleoperation end to end on loopback Zenoh: the keyboard client under a real pseudo-terminal,
the robot's gate (edge_agent/teleop/) over a recording base double, one operator at a time,
and the stop after the last command, in real threads."""

from __future__ import annotations

import fcntl
import os
import struct
import termios
import threading
import time

import pytest

from backend.teleop.client import run_teleop
from backend.teleop.config import TeleopClientConfig
from backend.teleop.link import OperatorLink
from edge_agent.teleop.zenoh_commands import RobotTeleop, TeleopConfig
from shared.errors import UserError
from shared.teleop import cmd_vel_key, decode_twist, teleop_key
from shared.zenoh_session import open_session
from tests.doubles.recording_base import RecordingBase
from tests.zenoh_util import connecting, free_tcp_port, listening, wait_until

ROBOT = "scout"


@pytest.fixture
def robot():
    """The robot's side: a session listening on a free port, the gate over a recording base."""
    port = free_tcp_port()
    session = open_session(listening(port))
    base = RecordingBase()
    teleop = RobotTeleop(TeleopConfig(enabled=True, lease_timeout_s=1.0), ROBOT, base, session=session)
    yield teleop, base, session, port
    teleop.close()
    session.close()


class TwistSpy:
    """Every Twist on the robot's cmd_vel key, as (linear, angular)."""

    def __init__(self, session) -> None:
        self.twists: list[tuple[float, float]] = []
        self._lock = threading.Lock()
        self.subscriber = session.declare_subscriber(cmd_vel_key(ROBOT), self._on_sample)

    def _on_sample(self, sample) -> None:
        with self._lock:
            self.twists.append(decode_twist(sample.payload.to_bytes()))

    def runs(self) -> list[tuple[float, float]]:
        """The Twists with consecutive repeats collapsed."""
        with self._lock:
            out = []
            for twist in self.twists:
                rounded = (round(twist[0], 6), round(twist[1], 6))
                if not out or out[-1] != rounded:
                    out.append(rounded)
            return out


class Terminal:
    """A pseudo-terminal: the client gets the slave side, the test types into the master and drains it."""

    def __init__(self, columns: int = 200) -> None:
        self.master, self.slave = os.openpty()
        fcntl.ioctl(self.slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
        self.out = os.fdopen(os.dup(self.slave), "w", buffering=1)
        self.screen = bytearray()
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        while True:
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            if not data:
                return
            self.screen += data

    def type(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def close(self) -> None:
        self.out.close()
        os.close(self.slave)
        os.close(self.master)


def client_config(port: int, **options) -> TeleopClientConfig:
    return TeleopClientConfig(robot=ROBOT, zenoh=connecting(port), operator="tester", connect_timeout_s=5.0, **options)


def test_the_keyboard_client_under_a_pty_sends_forward_then_turning_then_zero_and_latches_the_estop(robot):
    teleop, base, session, port = robot
    spy = TwistSpy(session)
    terminal = Terminal()
    before = termios.tcgetattr(terminal.slave)
    result, errors = {}, []

    def client():
        try:
            result["value"] = run_teleop(client_config(port), fd_in=terminal.slave, out=terminal.out)
        except BaseException as error:  # surfaced below
            errors.append(error)

    thread = threading.Thread(target=client, daemon=True)
    thread.start()
    try:
        assert wait_until(lambda: (teleop.gate.state().holder or "").startswith("tester/"), 10.0), errors
        assert wait_until(lambda: termios.tcgetattr(terminal.slave)[3] & termios.ICANON == 0, 3.0)  # cbreak while driving
        for keys, pause in ((b"w", 0.15), (b"\x1b[A", 0.15), (b"d", 0.3), (b" ", 0.4)):  # up arrow: a repeat of w
            terminal.type(keys)
            time.sleep(pause)
        assert spy.runs() == [(0.4, 0.0), (0.0, -0.4), (0.0, 0.0)]  # step 2 of 5 of 1 m/s and 1 rad/s
        terminal.type(b"e")
        assert wait_until(lambda: teleop.gate.state().estop, 3.0)
        terminal.type(b"w")  # refused locally while latched: nothing goes out
        time.sleep(0.2)
        assert spy.runs() == [(0.4, 0.0), (0.0, -0.4), (0.0, 0.0)]
        terminal.type(b"c")
        assert wait_until(lambda: not teleop.gate.state().estop, 3.0)
        terminal.type(b"q")
        thread.join(5.0)
        assert not thread.is_alive() and not errors, errors
        assert teleop.gate.state().holder is None  # released on quit
        assert termios.tcgetattr(terminal.slave) == before  # the terminal as it was
    finally:
        terminal.type(b"q")
        thread.join(5.0)
        terminal.close()
    moving = [c for c in base.commands() if c != (0.0, 0.0)]
    assert moving and moving[0][0] > 0 and moving[0][1] == 0.0
    assert any(linear == 0.0 and angular < 0 for linear, angular in moving)
    assert max(abs(linear) for linear, _ in moving) <= 0.4 + 1e-9
    assert base.commands()[-1] == (0.0, 0.0)
    assert b"driving scout as tester/" in terminal.screen and b"step 2/5" in terminal.screen
    assert b"no base data yet" in terminal.screen
    assert result["value"].estops == 1


def test_a_second_operator_is_refused_while_the_first_holds_the_lease(robot):
    teleop, base, _, port = robot
    first_session, second_session = open_session(connecting(port)), open_session(connecting(port))
    terminal = Terminal()
    try:
        first = OperatorLink(first_session, ROBOT, "first/1")
        assert first.claim(5.0).ok
        first.start_lease_keeper(0.2)
        with pytest.raises(UserError, match="robot scout refused the claim: the robot is held by first/1"):
            run_teleop(client_config(port), fd_in=terminal.slave, out=terminal.out)
        second = OperatorLink(second_session, ROBOT, "second/2")
        assert wait_until(lambda: (second.request("state") or first.last_reply).holder == "first/1")
        n = base.count()
        for _ in range(10):  # the second operator's Twists are ignored, counted as refused
            second.put_twist(0.5, 0.0)
            time.sleep(0.02)
        assert wait_until(lambda: teleop.gate.state().refused >= 10, 2.0)
        assert all(command == (0.0, 0.0) for command in base.commands()[n:])
        assert second.request("estop").ok  # anyone may stop the robot...
        cleared = second.request("clear")
        assert not cleared.ok and "only the operator holding the robot" in cleared.reason  # ...only the holder clears it
        assert first.request("clear").ok
        first.close()  # releases
        assert teleop.gate.state().holder is None
        assert second.claim(2.0).ok
    finally:
        terminal.close()
        first_session.close()
        second_session.close()


def test_after_the_last_command_the_base_gets_zero_within_300_ms(robot):
    teleop, base, _, port = robot
    operator = open_session(connecting(port))
    try:
        link = OperatorLink(operator, ROBOT, "op/1")
        assert link.claim(5.0).ok
        start = base.count()
        for _ in range(10):  # 0.5 s at 20 Hz, then the operator falls silent without a zero
            link.put_twist(0.5, 0.2)
            last = time.monotonic()
            time.sleep(0.05)
        assert base.wait_for(lambda linear, _: linear > 0, 1.0, since=start) is not None
        stopped = base.wait_for(lambda linear, angular: linear == 0.0 and angular == 0.0, 1.0, since=base.count())
        assert stopped is not None
        assert stopped[0] - last < 0.300, f"zero came {1000 * (stopped[0] - last):.0f} ms after the last command"
    finally:
        operator.close()


def test_a_vanished_operators_lease_lapses_and_a_bad_request_is_answered(robot):
    teleop, _, session, port = robot
    gone = open_session(connecting(port))
    link = OperatorLink(gone, ROBOT, "gone/1")
    assert link.claim(5.0).ok
    gone.close()  # no release: the client crashed
    other = open_session(connecting(port))
    try:
        newcomer = OperatorLink(other, ROBOT, "new/2")
        assert not newcomer.request("claim").ok
        assert wait_until(lambda: newcomer.request("claim").ok, 3.0)  # lease_timeout_s 1.0 here
        replies = list(other.get(teleop_key(ROBOT), payload=b'{"op": "drive"}', timeout=2.0))
        assert len(replies) == 1 and b"bad teleop request" in replies[0].ok.payload.to_bytes()
        assert teleop.server.stats.bad_queries == 1
    finally:
        other.close()


def test_without_a_gate_the_client_says_what_to_start():
    terminal = Terminal()
    try:
        with pytest.raises(UserError, match=r"no command gate answers on rag3dsg/nobody/@teleop .*--teleop.enabled"):
            run_teleop(TeleopClientConfig(robot="nobody", zenoh=listening(free_tcp_port()), connect_timeout_s=0.3),
                       fd_in=terminal.slave, out=terminal.out)
    finally:
        terminal.close()


def test_standard_input_that_is_not_a_terminal_is_refused(tmp_path):
    read_end, write_end = os.pipe()
    try:
        with pytest.raises(UserError, match="standard input is not one"):
            run_teleop(TeleopClientConfig(), fd_in=read_end)
    finally:
        os.close(read_end)
        os.close(write_end)


def run_cli_on_pty(args: list[str], terminal: Terminal):
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-m", "backend.cli", "teleop", *args], stdin=terminal.slave,
                            stdout=terminal.slave, stderr=terminal.slave, start_new_session=True)


@pytest.mark.skipif(__import__("importlib").util.find_spec("evdev") is not None, reason="evdev is installed here")
def test_the_gamepad_without_evdev_is_one_line_before_anything_is_claimed():
    terminal = Terminal()
    try:
        child = run_cli_on_pty(["--input", "gamepad", "--zenoh.no-multicast-scouting"], terminal)
        assert child.wait(30) == 2
        assert wait_until(lambda: b"pip install evdev" in terminal.screen, 2.0)
        assert b"rag3dsg teleop: error: --input gamepad needs the evdev package (Linux): pip install evdev" in terminal.screen
    finally:
        terminal.close()


def test_rag3dsg_teleop_in_its_own_process_drives_and_quits_cleanly(robot):
    teleop, base, session, port = robot
    spy = TwistSpy(session)
    terminal = Terminal()
    before = termios.tcgetattr(terminal.slave)
    child = run_cli_on_pty(["--robot", ROBOT, "--operator", "cli", "--zenoh.connect", f"tcp/127.0.0.1:{port}",
                            "--zenoh.no-multicast-scouting", "--start-step", "5"], terminal)
    try:
        assert wait_until(lambda: teleop.gate.state().holder is not None, 30.0)
        assert wait_until(lambda: termios.tcgetattr(terminal.slave)[3] & termios.ICANON == 0, 5.0)
        terminal.type(b"\x1b[D")  # left arrow: turn left at the top step
        assert wait_until(lambda: (0.0, 1.0) in spy.runs(), 3.0)
        terminal.type(b"q")
        assert child.wait(10) == 0
        assert termios.tcgetattr(terminal.slave) == before  # the process put the terminal back
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(5)
        terminal.close()
    assert teleop.gate.state().holder is None
    assert b"rag3dsg teleop: released scout" in terminal.screen
    assert any(angular > 0 for _, angular in base.commands())

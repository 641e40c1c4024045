"""`edge-agent run --base.enabled --teleop.enabled`: an operator on loopback Zenoh drives the
simulated SCOUT MINI (shared/sim/scout_base.py, python-can's virtual bus) through the command
gate and the real driver, and the capture's /chassis/odom and /cmd_vel show the motion."""

from __future__ import annotations

import math
import os
import signal
import socket
import threading
import time
import uuid

import pytest
from rosbags.highlevel import AnyReader

from edge_agent.cli import main as edge_agent
from shared import messages, topics
from shared.sim.scout_base import SimBaseConfig, SimulatedScoutBase
from tests.scripted_operator import ScriptedOperator
from tests.zenoh_util import free_tcp_port


def read_topics(capture, names):
    out = {name: [] for name in names}
    with AnyReader(sorted(capture.glob("*.mcap"))) as reader:
        for connection, _stamp, raw in reader.messages([c for c in reader.connections if c.topic in names]):
            out[connection.topic].append(messages.decode(raw, connection.msgtype))
    return out


def test_teleop_needs_a_base_and_says_so_in_one_line(tmp_path, capsys):
    code = edge_agent(["run", "--camera", "none", "--imu", "none", "--odometry", "zenoh", "--teleop.enabled",
                       "--out", str(tmp_path), "--recorder.capture-name", "cap"])
    assert code == 2
    assert "--teleop.enabled needs a base: --base.enabled" in capsys.readouterr().err
    assert not (tmp_path / "cap").exists()


@pytest.mark.slow
def test_an_operator_drives_the_simulated_base_through_edge_agent_run(tmp_path):
    channel, port = f"scout-{uuid.uuid4().hex[:10]}", free_tcp_port()
    capture, errors = tmp_path / "cap", []

    def operator() -> None:
        try:
            driver = ScriptedOperator(port, "scout")
            try:
                driver.claim()
                driver.drive(0.5, 0.0, 1.5)
            finally:
                driver.close()
            time.sleep(0.3)
        except BaseException as error:  # reported by the assertion below
            errors.append(error)
        finally:
            os.kill(os.getpid(), signal.SIGINT)

    with SimulatedScoutBase(channel, config=SimBaseConfig(seed=3)):
        thread = threading.Thread(target=operator, daemon=True)
        thread.start()
        code = edge_agent(["run", "--camera", "none", "--imu", "none", "--odometry", "none", "--base.enabled",
                           "--base.interface", "virtual", "--base.channel", channel, "--teleop.enabled",
                           "--teleop.zenoh.listen", f"tcp/127.0.0.1:{port}", "--teleop.zenoh.no-multicast-scouting",
                           "--out", str(tmp_path), "--recorder.capture-name", "cap", "--health.no-console"])
        thread.join(10)
    assert not errors, errors
    assert code == 0
    recorded = read_topics(capture, {topics.CHASSIS_ODOMETRY.name, topics.CMD_VEL.name})
    applied = [(c.twist.linear.x, c.twist.angular.z) for c in recorded[topics.CMD_VEL.name]]
    assert max(linear for linear, _ in applied) == pytest.approx(0.5, abs=1e-3)  # the operator's speed, ramped up to
    assert applied[-1] == (0.0, 0.0)
    last = messages.pose_from_msg(recorded[topics.CHASSIS_ODOMETRY.name][-1]).translation
    # 1.5 s at up to 0.5 m/s after a 0.5 s ramp (1 m/s^2): about 0.6 m straight ahead.
    assert 0.4 < last[0] < 0.8 and abs(last[1]) < 0.1
    assert max(o.twist.twist.linear.x for o in recorded[topics.CHASSIS_ODOMETRY.name]) > 0.4


def test_a_teleop_endpoint_in_use_is_one_line_and_no_capture(tmp_path, capsys):
    port = free_tcp_port()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        code = edge_agent(["run", "--camera", "none", "--imu", "none", "--odometry", "none", "--base.enabled",
                           "--base.interface", "virtual", "--base.channel", f"scout-{uuid.uuid4().hex[:10]}",
                           "--teleop.enabled", "--teleop.zenoh.listen", f"tcp/127.0.0.1:{port}",
                           "--teleop.zenoh.no-multicast-scouting", "--out", str(tmp_path), "--recorder.capture-name", "cap"])
    assert code == 2
    err = capsys.readouterr().err
    assert "teleop: cannot open its Zenoh session" in err and "Address already in use" in err and "Traceback" not in err
    assert not (tmp_path / "cap").exists()


@pytest.mark.slow
def test_the_scripted_teleop_sequence_moves_the_base_a_metre_and_a_quarter_turn(tmp_path):
    """Issue 18's closed loop through the whole teleop path (operator over Zenoh -> gate ->
    driver -> virtual CAN -> simulated base): 2 s forward at 0.5 m/s, then 90 degrees at 1 rad/s.
    With the gate's and the base's 1 m/s^2 ramps (0.125 m up, 0.125 m down) that is 1.0 m; the
    capture's /chassis/odom must say 1.0 m within 5 % and 90 degrees within 5."""
    import math

    channel, port = f"scout-{uuid.uuid4().hex[:10]}", free_tcp_port()
    capture, errors = tmp_path / "cap", []

    def operator() -> None:
        try:
            driver = ScriptedOperator(port, "scout")
            try:
                driver.claim()
                driver.drive(0.5, 0.0, 2.0)
                driver.drive(0.0, 1.0, math.pi / 2)
            finally:
                driver.close()
            time.sleep(1.0)  # the base brakes and its last odometry is recorded
        except BaseException as error:  # reported by the assertion below
            errors.append(error)
        finally:
            os.kill(os.getpid(), signal.SIGINT)

    with SimulatedScoutBase(channel, config=SimBaseConfig(seed=3)):
        thread = threading.Thread(target=operator, daemon=True)
        thread.start()
        code = edge_agent(["run", "--camera", "none", "--imu", "none", "--odometry", "none", "--base.enabled",
                           "--base.interface", "virtual", "--base.channel", channel, "--teleop.enabled",
                           "--teleop.zenoh.listen", f"tcp/127.0.0.1:{port}", "--teleop.zenoh.no-multicast-scouting",
                           "--out", str(tmp_path), "--recorder.capture-name", "cap", "--health.no-console"])
        thread.join(15)
    assert not errors, errors
    assert code == 0
    last = messages.pose_from_msg(read_topics(capture, {topics.CHASSIS_ODOMETRY.name})[topics.CHASSIS_ODOMETRY.name][-1])
    assert math.hypot(last.translation[0], last.translation[1]) == pytest.approx(1.0, rel=0.05)
    assert math.degrees(last.yaw()) == pytest.approx(90.0, abs=5.0)

"""`edge-agent run --sim office --teleop`: a scripted operator on loopback Zenoh drives the live
synthetic robot (edge_agent/sensors/sim_live.py) through the SCOUT MINI driver and the teleop
gate; the capture follows the base's motion and `rag3dsg build` (simulated providers) makes a graph of it."""

from __future__ import annotations

import logging
import math
import os
import signal
import threading

import pytest
from rosbags.highlevel import AnyReader

from edge_agent.cli import main as edge_agent
from shared import messages, topics
from tests.scripted_operator import ScriptedOperator
from tests.zenoh_util import free_tcp_port

DRIVE_S = (5.0, math.pi / 2 / 0.8, 5.0)
"""Forward at 0.4 m/s, a quarter turn at 0.8 rad/s, forward again."""


def read_topics(capture, names):
    out = {name: [] for name in names}
    with AnyReader(sorted(capture.glob("*.mcap"))) as reader:
        for connection, _stamp, raw in reader.messages([c for c in reader.connections if c.topic in names]):
            out[connection.topic].append(messages.decode(raw, connection.msgtype))
    return out


@pytest.mark.slow
def test_a_scripted_operator_drives_the_live_synthetic_robot_and_the_capture_builds_a_graph(tmp_path, caplog):
    from backend.graph.scene_graph import SceneGraph
    from backend.pipeline import BuildConfig, build_graph
    from tests.sim_util import simulated_build

    port, errors, capture = free_tcp_port(), [], tmp_path / "cap"

    def operator() -> None:
        try:
            driver = ScriptedOperator(port, "scout")
            try:
                driver.claim(timeout_s=30.0)
                driver.drive(0.4, 0.0, DRIVE_S[0])
                driver.drive(0.0, 0.8, DRIVE_S[1])
                driver.drive(0.4, 0.0, DRIVE_S[2])
            finally:
                driver.close()
        except BaseException as error:  # reported by the assertion below
            errors.append(error)
            os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=operator, daemon=True)
    thread.start()
    with caplog.at_level(logging.INFO):
        code = edge_agent(["run", "--sim", "office", "--teleop", "--seconds", "22", "--teleop.zenoh.listen",
                           f"tcp/127.0.0.1:{port}", "--teleop.zenoh.no-multicast-scouting", "--out", str(tmp_path),
                           "--recorder.capture-name", "cap", "--health.no-console"])
    thread.join(15)
    assert not errors, errors
    assert code == 0 and (capture / "world.json").exists()
    rate_line = [r.getMessage() for r in caplog.records if r.getMessage().startswith("live sim: ")]
    assert rate_line, "the live sim logs its camera rate"
    print(rate_line[-1])

    recorded = read_topics(capture, {topics.CHASSIS_ODOMETRY.name, topics.LIO_ODOMETRY.name, topics.CAMERA_POSE.name,
                                     topics.COLOR_IMAGE.name})
    odometry = messages.pose_from_msg(recorded[topics.CHASSIS_ODOMETRY.name][-1])
    assert math.hypot(*odometry.translation[:2]) > 2.0  # about 4 m driven (less where a wall stopped it)
    assert math.degrees(abs(odometry.yaw())) > 45.0
    lio = messages.pose_from_msg(recorded[topics.LIO_ODOMETRY.name][-1])
    assert math.hypot(*lio.translation[:2]) > 2.0  # the LIO odometry saw the same motion
    assert len(recorded[topics.COLOR_IMAGE.name]) >= 20 and len(recorded[topics.CAMERA_POSE.name]) >= 20

    config = simulated_build(BuildConfig(capture=capture, out=tmp_path / "build"), frame_stride=2)
    build_graph(config)
    assert SceneGraph.load(tmp_path / "build" / "graph.json").nodes

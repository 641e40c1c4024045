"""The streaming must-show, with the real edge agent and the real backend on loopback, no doubles:
the agent replays a synthetic capture in real time and streams it through a Zenoh router (a
Python session in router mode); `rag3dsg live` follows it in client mode; mid-run the router
goes away for several seconds and comes back on the same port. Afterwards the backend's kept
capture equals the agent's MCAP file message for message, and its graph equals the offline
build of that file."""

from __future__ import annotations

import threading
import time

import pytest

from backend.graph.scene_graph import SceneGraph
from backend.live import LiveConfig, run_live
from backend.pipeline import BuildConfig, build_graph
from edge_agent.config import AgentConfig
from edge_agent.run import run_agent
from shared.sim.pipeline import SimConfig, run_sim
from shared.zenoh_session import ZenohConfig, open_session
from tests.capture_compare import first_difference, messages
from tests.sim_util import simulated_build
from tests.zenoh_util import free_tcp_port

ROBOT = "scout-it"
CUT_S = 3.0


@pytest.mark.slow
def test_a_link_cut_mid_run_loses_nothing_and_the_live_graph_equals_the_offline_one(tmp_path):
    run_sim(SimConfig(scene="office", seed=7, seconds=8.0, out=tmp_path / "sim"))
    port = free_tcp_port()
    endpoint = [f"tcp/127.0.0.1:{port}"]

    def router():
        return open_session(ZenohConfig(mode="router", listen=endpoint, multicast_scouting=False))

    client = ZenohConfig(mode="client", connect=endpoint, multicast_scouting=False)
    current_router = router()

    live = simulated_build(LiveConfig(out=tmp_path / "live", world=tmp_path / "sim" / "world.json"), frame_stride=5)
    live.source.robot = ROBOT
    live.source.zenoh = client
    live.source.start_timeout_s = 60.0
    results: list = []
    backend = threading.Thread(target=lambda: results.append(run_live(live)), daemon=True)
    backend.start()

    agent = AgentConfig()
    agent.robot = ROBOT
    agent.sim.replay = tmp_path / "sim"
    agent.sim.realtime = True
    agent.recorder.output_dir = tmp_path
    agent.recorder.capture_name = "agent"
    agent.health.console = False
    agent.stream.enabled = True
    agent.stream.zenoh = client
    agent.stream.backfill.linger_s = 30.0
    captured: list = []
    robot = threading.Thread(target=lambda: captured.append(run_agent(agent)), daemon=True)
    robot.start()
    try:
        time.sleep(2.5)  # streaming for a while ...
        current_router.close()  # ... then the link is gone: both sides lose the router
        time.sleep(CUT_S)
        current_router = router()  # and back on the same port; both clients reconnect
        robot.join(120)
        backend.join(240)
    finally:
        current_router.close()
    assert captured and not robot.is_alive(), "the agent did not finish"
    assert results and not backend.is_alive(), "rag3dsg live did not finish"
    result = results[0]
    assert result.complete
    stats = result.stream
    assert stats.received_backfill > 0  # the cut really lost messages, and backfill brought them back
    assert not first_difference(messages(result.capture), messages(captured[0].capture_dir))
    # The robot's capture and the server's copy name the same capture id, each in its own metadata.yaml.
    from shared.capture.info import capture_info

    origin, received = capture_info(captured[0].capture_dir).origin, capture_info(result.capture).received
    assert origin.robot == received.robot == ROBOT and received.complete
    assert origin.capture_id == received.capture_id == stats.capture_id

    offline = build_graph(simulated_build(BuildConfig(capture=captured[0].capture_dir, out=tmp_path / "offline"), frame_stride=5))
    live_graph = SceneGraph.load(tmp_path / "live" / "graph.json")
    assert live_graph.nodes and live_graph.nodes == offline.graph.nodes and live_graph.edges == offline.graph.edges

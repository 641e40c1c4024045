"""`rag3dsg serve` end to end on loopback, no doubles: a Zenoh router with mutual TLS and the
access control generated for two robots (backend/router.py, deploy/server/router.json5), two
real edge agents (processes) replaying a synthetic capture in real time, each with its own
certificate and stream key, and one service following both (each run a `rag3dsg live` process).

Must-shows of the deployment issue: robots with valid certificates stream to the service at once
and their graphs are built, loss-free (each kept capture equals its agent's file); one robot's
certificate cannot put on another's keys (that run sees nothing of it); a client without a
certificate cannot connect; killing a robot mid-run leaves the others untouched and its capture
kept and marked incomplete.
"""

from __future__ import annotations

import io
import json
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

from backend.pipeline import BuildConfig  # noqa: E402
from backend.router import RouterConfig, open_router  # noqa: E402
from backend.serve.config import ServeConfig  # noqa: E402
from backend.serve.service import Serve  # noqa: E402
from shared.sim.pipeline import SimConfig, run_sim  # noqa: E402
from shared.stream import StreamAttachment  # noqa: E402
from shared.zenoh_session import ZenohConfig, open_session  # noqa: E402
from tests.capture_compare import first_difference, messages  # noqa: E402
from tests.pki_util import REPO, make_pki, tls, tls_flags  # noqa: E402
from tests.sim_util import simulated_build  # noqa: E402
from tests.zenoh_util import free_tcp_port, wait_until  # noqa: E402

ROBOTS = ("alpha", "beta", "gamma")
"""alpha and beta stream to the end; gamma is killed mid-run."""


def client(endpoint: str, pki: Path | None, who: str = "") -> ZenohConfig:
    from shared.tls_files import TlsConfig

    return ZenohConfig(mode="client", connect=[endpoint], multicast_scouting=False,
                       tls=tls(pki, who) if pki is not None else TlsConfig())


def start_agent(robot: str, sim: Path, out: Path, endpoint: str, pki: Path, keys: Path, log_name: str = "") -> subprocess.Popen:
    command = [sys.executable, "-m", "edge_agent.cli", "run", "--robot", robot, "--sim.replay", str(sim),
               "--sim.realtime", "--out", str(out), "--health.no-console", "--stream.enabled",
               "--stream.zenoh.mode", "client", "--stream.zenoh.connect", endpoint,
               "--stream.zenoh.no-multicast-scouting", *tls_flags("stream.zenoh", pki, f"robot-{robot}"),
               "--stream.key-file", str(keys / f"{robot}.key"), "--stream.backfill.linger-s", "20"]
    log = open(out.parent / f"{log_name or robot}-agent.log", "w")
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=REPO)


def run_status(runs: Path, robot: str, index: int = -1) -> dict:
    found = sorted((runs / robot).glob("*/status.json"))
    try:
        return json.loads(found[index].read_text())
    except (IndexError, ValueError):
        return {}


def finished(runs: Path) -> list[dict]:
    try:
        return json.loads((runs / "serve.json").read_text())["finished"]
    except (OSError, ValueError, KeyError):
        return []


@pytest.mark.slow
def test_two_robots_complete_through_the_mtls_router_while_a_third_is_killed_mid_run(tmp_path):
    run_sim(SimConfig(scene="office", seed=7, seconds=10.0, out=tmp_path / "sim"))
    pki = make_pki(tmp_path / "pki", [("router", "main"), ("backend", "server"), ("operator", "alice"),
                                      *(("robot", r) for r in ROBOTS)])
    keys = tmp_path / "keys"
    keys.mkdir()
    for robot in ROBOTS:
        (keys / f"{robot}.key").write_text(secrets.token_hex(32))
        (keys / f"{robot}.key").chmod(0o600)
    endpoint = f"tls/localhost:{free_tcp_port()}"
    router = open_router(RouterConfig(zenoh_config=str(REPO / "deploy/server/router.json5"), listen=[endpoint],
                                      tls=tls(pki, "router-main"), robots=list(ROBOTS), backends=["server"],
                                      operators=["alice"]))
    config = ServeConfig(runs=tmp_path / "runs", robots=list(ROBOTS), key_dir=keys, require_keys=True,
                         build=simulated_build(BuildConfig(), frame_stride=5), world=tmp_path / "sim/world.json",
                         progress_every_s=5.0)
    config.source.zenoh = client(endpoint, pki, "backend-server")
    config.source.end_of_stream_timeout_s = 4.0
    stop, said = threading.Event(), io.StringIO()
    service = threading.Thread(target=Serve(config, stop, out=said).run, daemon=True)
    service.start()
    agents: dict[str, subprocess.Popen] = {}
    try:
        # No certificate: the router's TLS handshake refuses the session.
        with pytest.raises(Exception, match="Unable to connect"):
            open_session(client(endpoint, None)).close()
        time.sleep(1.0)
        agents = {r: start_agent(r, tmp_path / "sim", tmp_path / f"robot-{r}", endpoint, pki, keys) for r in ROBOTS}
        assert wait_until(lambda: run_status(config.runs, "gamma").get("delivered", 0) > 300, 60), said.getvalue()
        # Robot gamma's certificate tries to speak for beta (data and its end of capture): the router drops it.
        gamma = open_session(client(endpoint, pki, "robot-gamma"))
        forged = StreamAttachment(seq=3, log_time_ns=1, capture_id=42).to_bytes()
        gamma.put("rag3dsg/beta/imu/data", b"\x00\x01\x00\x00forged", attachment=forged)
        gamma.put("rag3dsg/beta/@end", b"forged end")
        gamma.close()
        agents["gamma"].send_signal(signal.SIGKILL)  # mid-run: no end of capture, no goodbye
        assert agents["alpha"].wait(120) == 0 and agents["beta"].wait(120) == 0
        assert wait_until(lambda: len(finished(config.runs)) >= 3, 240), said.getvalue()
    finally:
        stop.set()
        service.join(120)
        for agent in agents.values():
            if agent.poll() is None:
                agent.kill()
        router.close()
    assert not service.is_alive()

    for robot in ("alpha", "beta"):  # both streamed at once, both whole, both built
        assert run_status(config.runs, robot)["state"] == "complete", said.getvalue()
        run = next((config.runs / robot).iterdir())
        stream = json.loads((run / "stream.json").read_text())
        assert stream["complete"] and stream["lost"] == []
        assert stream["unauthenticated"] == stream["other_capture"] == stream["bad_samples"] == stream["conflicts"] == 0
        assert not first_difference(messages(run / "capture"), messages(tmp_path / f"robot-{robot}/capture"))
        assert json.loads((run / "graph.json").read_text())["nodes"]

    gamma_status = run_status(config.runs, "gamma")
    assert gamma_status["state"] == "incomplete" and "went away" in gamma_status["problem"]
    gamma_run = next((config.runs / "gamma").iterdir())
    kept = messages(gamma_run / "capture")
    # The killed agent's own file lacks its summary; its complete chunks are what recover keeps.
    from shared.capture.recover import recover

    recovery = recover(tmp_path / "robot-gamma/capture", None, tmp_path / "gamma-recovered")
    assert not any(f.chunks_skipped for f in recovery.files)  # so a message's index is its stream seq
    on_robot = messages(tmp_path / "gamma-recovered/capture")
    assert len(kept) > 300 and len(on_robot) > 300
    # A kept capture is numbered from 0 without holes (sources.McapSource), so it is compared
    # with the robot's file less the ranges stream.json reports lost: the robot died before
    # those could be backfilled. Each side may run on past the other (the kill cut the robot's
    # last chunk short; the service may have given up on a gap and stopped before the robot's end).
    lost = json.loads((gamma_run / "stream.json").read_text())["lost"]
    expected = [m for m in on_robot if not any(r["first_seq"] <= m[0] <= r["last_seq"] for r in lost)]
    common = min(len(kept), len(expected))
    assert common > 300, (len(kept), len(expected), lost)
    assert not first_difference(kept[:common], expected[:common], compare_seq=False), lost
    # Both ways of losing them say the robot was gone: killed while recording, or while lingering
    # for backfill after its end of capture.
    assert all("robot gamma" in r["reason"] and "gone for" in r["reason"] for r in lost), lost
    assert (gamma_run / "live.log").read_text()
    assert "robot gamma: run" in said.getvalue() and "incomplete" in said.getvalue()

@pytest.mark.slow
def test_a_robot_away_too_long_is_marked_then_received_whole_when_it_returns_and_stop_interrupts(tmp_path):
    """The robot's link (a cuttable TCP forwarder) goes down for longer than the service waits:
    the first run ends incomplete, the robot comes back with the same capture, a second run gets
    every message by backfill and completes, and the first run points at it. Then the agent is
    started again, killed and restarted at once (a new capture under the same name): that run
    ends superseded and the service follows the new capture; stopped mid-run, that last run is
    interrupted, its capture kept."""
    from tests.tcp_link import CuttableLink

    run_sim(SimConfig(scene="office", seed=7, seconds=10.0, out=tmp_path / "sim"))
    pki = make_pki(tmp_path / "pki", [("router", "main"), ("backend", "server"), ("robot", "alpha")])
    keys = tmp_path / "keys"
    keys.mkdir()
    (keys / "alpha.key").write_text(secrets.token_hex(32))
    (keys / "alpha.key").chmod(0o600)
    port = free_tcp_port()
    router = open_router(RouterConfig(zenoh_config=str(REPO / "deploy/server/router.json5"),
                                      listen=[f"tls/localhost:{port}"], tls=tls(pki, "router-main"),
                                      robots=["alpha"], backends=["server"]))
    link = CuttableLink(port)
    config = ServeConfig(runs=tmp_path / "runs", key_dir=keys, build=simulated_build(BuildConfig(), frame_stride=5),
                         world=tmp_path / "sim/world.json", progress_every_s=5.0, stop_timeout_s=60.0)
    config.source.zenoh = client(f"tls/localhost:{port}", pki, "backend-server")
    config.source.end_of_stream_timeout_s = 3.0
    config.source.superseded_after_s = 3.0
    stop, said = threading.Event(), io.StringIO()
    service = threading.Thread(target=Serve(config, stop, out=said).run, daemon=True)
    service.start()
    agents: list[subprocess.Popen] = []
    try:
        time.sleep(1.0)
        agents.append(start_agent("alpha", tmp_path / "sim", tmp_path / "robot-1", f"tls/localhost:{link.port}", pki,
                                  keys, "first"))
        assert wait_until(lambda: run_status(config.runs, "alpha").get("delivered", 0) > 200, 60), said.getvalue()
        link.cut()
        assert wait_until(lambda: len(finished(config.runs)) >= 1, 60), said.getvalue()
        link.restore()  # the agent's session reconnects; the capture is still recording (or lingering)
        assert agents[0].wait(120) == 0
        assert wait_until(lambda: len(finished(config.runs)) >= 2, 180), said.getvalue()
        # The agent crashes and its unit restarts it at once, under the same name: a new capture.
        agents.append(start_agent("alpha", tmp_path / "sim", tmp_path / "robot-2", f"tls/localhost:{port}", pki,
                                  keys, "second"))
        assert wait_until(lambda: run_status(config.runs, "alpha", 2).get("delivered", 0) > 100, 60), said.getvalue()
        agents[1].kill()
        agents.append(start_agent("alpha", tmp_path / "sim", tmp_path / "robot-3", f"tls/localhost:{port}", pki,
                                  keys, "third"))
        assert wait_until(lambda: run_status(config.runs, "alpha", 3).get("delivered", 0) > 100, 90), said.getvalue()
    finally:
        stop.set()
        service.join(120)
        for agent in agents:
            if agent.poll() is None:
                agent.kill()
        link.close()
        router.close()
    assert not service.is_alive()
    runs = sorted(p for p in (config.runs / "alpha").iterdir())
    assert len(runs) == 4, said.getvalue()
    first, second, third, fourth = (json.loads((r / "status.json").read_text()) for r in runs)
    assert first["state"] == "incomplete" and first["continued_in"] == str(runs[1])
    assert second["state"] == "complete" and second["capture"] == first["capture"]
    assert not first_difference(messages(runs[1] / "capture"), messages(tmp_path / "robot-1/capture"))
    stream = json.loads((runs[1] / "stream.json").read_text())
    assert stream["received_backfill"] > 0 and stream["complete"]
    assert third["state"] == "incomplete" and "agent restarted" in third["problem"]
    assert third["superseded_by"] == fourth["capture"] != third["capture"]
    assert fourth["state"] == "interrupted"
    assert len(messages(runs[3] / "capture")) > 100  # closed properly on SIGTERM: readable as it is
    assert json.loads((config.runs / "serve.json").read_text())["running"] is False

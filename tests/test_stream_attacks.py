"""The live stream against a peer that publishes as the robot (issue 14, findings 1-3), over real
Zenoh sessions on loopback: the real EdgeStreamer and McapRecorder on one side, the real
ZenohLiveSource on the other, and an attacker session that knows the capture id and the sequence
numbers (a worst case: a sniffer learns both). With the stream key, what the backend delivers is
the robot's files message for message and the run is complete; without it, the same attacks
are detected and the run is never called complete."""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from backend.ingest.live_source import LiveSourceConfig, ZenohLiveSource
from backend.ingest.sources import RawMessage
from edge_agent.sinks.backfill import BackfillConfig
from shared.capture.recorder import McapRecorder, RecorderConfig
from edge_agent.sinks.zenoh_publisher import EdgeStreamer, StreamConfig
from shared import topics
from shared.camera import CameraIntrinsics
from shared.sim.pipeline import SimConfig, run_sim
from shared.stream import CaptureEnd, StreamAttachment, backfill_key, end_of_capture_key
from shared.topics import zenoh_key
from shared.zenoh_session import open_session
from tests.capture_compare import mcap_library_messages
from tests.mcap_util import CapturePlan, planned_messages
from tests.zenoh_util import connecting, free_tcp_port, listening, wait_until

ROBOT = "scout"
REPO = Path(__file__).resolve().parents[1]



def write_key(path: Path) -> str:
    path.write_text(secrets.token_hex(32) + "\n")
    path.chmod(0o600)
    return str(path)


def source_config(port: int, key_file: str) -> LiveSourceConfig:
    return LiveSourceConfig(robot=ROBOT, zenoh=listening(port), key_file=key_file, reorder_window_s=0.1,
                            backfill_retry_initial_s=0.05, backfill_retry_max_s=0.2, end_query_interval_s=0.3,
                            start_timeout_s=30.0)


class Attacker:
    """A test double of a hostile peer: a plain Zenoh session that puts what it is told on the robot's keys."""

    def __init__(self, port: int) -> None:
        self.session = open_session(connecting(port))
        self.health = self.session.declare_publisher(zenoh_key(ROBOT, topics.AGENT_HEALTH))

    def inject(self, capture_id: int, first_seq: int, count: int, payload: bytes, log_time_ns: int) -> None:
        for seq in range(first_seq, first_seq + count):
            self.health.put(payload, attachment=StreamAttachment(seq, log_time_ns, capture_id).to_bytes())

    def forge_end(self, end: CaptureEnd) -> None:
        self.session.put(end_of_capture_key(ROBOT), end.to_bytes())

    def close(self) -> None:
        self.session.close()


def run_attacked_capture(tmp_path: Path, keyed: bool, before=None, middle=None):
    """Record a 1 s capture while streaming it to a ZenohLiveSource; `before(attacker, plan)` runs
    before the agent starts, `middle(attacker, streamer, plan)` halfway. Returns (delivered, stats, files)."""
    port = free_tcp_port()
    key_file = write_key(tmp_path / "stream.key") if keyed else ""
    source = ZenohLiveSource(source_config(port, key_file)).start()
    delivered: list[RawMessage] = []
    consumer = threading.Thread(target=lambda: delivered.extend(source), daemon=True)
    consumer.start()
    attacker = Attacker(port)
    plan = planned_messages(CapturePlan(seconds=1.0))
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path / "robot", capture_name="cap"))
    streamer = EdgeStreamer(ROBOT, StreamConfig(enabled=True, zenoh=connecting(port), key_file=key_file,
                                                backfill=BackfillConfig(linger_s=3.0)))
    try:
        assert wait_until(lambda: attacker.health.matching_status.matching, 10.0)
        if before is not None:
            before(attacker, plan)
        streamer.attach(recorder).start()
        assert wait_until(lambda: streamer.publisher(topics.IMU).matching_status.matching, 10.0)
        half = len(plan) // 2
        for log_time, topic, cdr, stamp in plan[:half]:
            assert recorder.write(topic, cdr, log_time, stamp)
        assert wait_until(lambda: source.snapshot().delivered >= half - 50, 20.0)
        if middle is not None:
            middle(attacker, streamer, plan)
            time.sleep(0.3)
        for log_time, topic, cdr, stamp in plan[half:]:
            assert recorder.write(topic, cdr, log_time, stamp)
        recorder.close()
        streamer.finish()
        consumer.join(30.0)
        assert not consumer.is_alive(), "the backend never finished the stream"
        stats = source.snapshot()
    finally:
        source.close()
        attacker.close()
        streamer.close()
    return delivered, stats, mcap_library_messages(recorder.capture_dir)


def health_payload(plan) -> tuple[bytes, int]:
    log_time, _, cdr, _ = next(m for m in plan if m[1].name == topics.IMU.name)
    return cdr, log_time


# forged end -----------------------------------------------------------------------------------
def forged_end_at_the_current_count(attacker, streamer, plan):
    attacker.forge_end(CaptureEnd(streamer.store.message_count, streamer.store.capture_id))


def forged_end_behind_the_stream(attacker, streamer, plan):
    attacker.forge_end(CaptureEnd(streamer.store.message_count // 2, streamer.store.capture_id))


def test_a_forged_end_is_rejected_with_the_stream_key(tmp_path):
    delivered, stats, files = run_attacked_capture(tmp_path, keyed=True, middle=forged_end_at_the_current_count)
    assert delivered == files and stats.complete
    assert stats.unauthenticated == 1 and stats.end_message_count == len(files)


@pytest.mark.slow  # 4-8 s: the fast lane keeps within its 4-minute budget; .ci/run runs the slow lane
def test_without_a_key_a_forged_end_behind_the_stream_is_ignored(tmp_path):
    delivered, stats, files = run_attacked_capture(tmp_path, keyed=False, middle=forged_end_behind_the_stream)
    assert delivered == files and stats.complete and stats.rejected_ends == 1


@pytest.mark.slow  # 4-8 s: the fast lane keeps within its 4-minute budget; .ci/run runs the slow lane
def test_without_a_key_a_forged_end_that_fits_is_caught_by_the_messages_after_it(tmp_path):
    """It used to end the stream there and say complete: true, lost: []."""
    delivered, stats, files = run_attacked_capture(tmp_path, keyed=False, middle=forged_end_at_the_current_count)
    assert len(delivered) < len(files) and stats.beyond_end > 0 and not stats.complete


# sequence injection ---------------------------------------------------------------------------
def injected_ahead(attacker, streamer, plan):
    payload, log_time = health_payload(plan)
    attacker.inject(streamer.store.capture_id, streamer.store.message_count, 13, payload, log_time)


def test_messages_injected_ahead_of_the_robot_are_rejected_with_the_stream_key(tmp_path):
    delivered, stats, files = run_attacked_capture(tmp_path, keyed=True, middle=injected_ahead)
    assert delivered == files and stats.complete and stats.unauthenticated == 13 and stats.conflicts == 0


@pytest.mark.slow  # 4-8 s: the fast lane keeps within its 4-minute budget; .ci/run runs the slow lane
def test_without_a_key_injected_messages_make_the_run_incomplete(tmp_path):
    """It used to keep the fakes, drop the robot's as duplicates and say complete."""
    delivered, stats, files = run_attacked_capture(tmp_path, keyed=False, middle=injected_ahead)
    assert delivered != files and stats.conflicts > 0 and stats.end_verified is False and not stats.complete


# a second capture id --------------------------------------------------------------------------
def fake_capture_first(attacker, plan):
    payload, log_time = health_payload(plan)
    attacker.inject(7, 0, 20, payload, log_time)
    attacker.forge_end(CaptureEnd(20, 7))
    time.sleep(0.3)


def test_a_fake_capture_announced_before_the_robot_starts_is_not_followed_with_the_stream_key(tmp_path):
    delivered, stats, files = run_attacked_capture(tmp_path, keyed=True, before=fake_capture_first)
    assert delivered == files and stats.complete and stats.unauthenticated == 21 and stats.capture_id != 7


def test_a_backend_without_the_robots_key_accepts_nothing_and_says_why(tmp_path, caplog):
    port = free_tcp_port()
    source = ZenohLiveSource(source_config(port, write_key(tmp_path / "other.key"))).start()
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path / "robot", capture_name="cap"))
    streamer = EdgeStreamer(ROBOT, StreamConfig(enabled=True, zenoh=connecting(port),
                                                key_file=write_key(tmp_path / "robot.key"),
                                                backfill=BackfillConfig(linger_s=0.0))).attach(recorder).start()
    try:
        assert wait_until(lambda: streamer.publisher(topics.IMU).matching_status.matching, 10.0)
        for log_time, topic, cdr, stamp in planned_messages(CapturePlan(seconds=0.2)):
            recorder.write(topic, cdr, log_time, stamp)
        assert wait_until(lambda: source.snapshot().unauthenticated >= 10, 10.0)
        stats = source.snapshot()
    finally:
        recorder.close()
        streamer.close()
        source.close()
    assert stats.delivered == 0 and stats.capture_id is None
    assert "is the agent's stream.key_file the same key" in caplog.text


# a backfill flood during SIGTERM ---------------------------------------------------------------
@pytest.mark.slow
def test_a_backfill_flood_neither_holds_the_agent_past_sigterm_nor_starves_the_backend(tmp_path):
    port = free_tcp_port()
    key_file = write_key(tmp_path / "stream.key")
    config = source_config(port, key_file)
    config.start_timeout_s = 0.0  # the simulated agent takes a while to start
    source = ZenohLiveSource(config).start()
    delivered: list[RawMessage] = []
    consumer = threading.Thread(target=lambda: delivered.extend(source), daemon=True)
    consumer.start()
    drain_s, linger_s = 2.0, 2.0
    agent_port = free_tcp_port()  # the flooders reach the agent directly
    sim = SimConfig(scene="office", seed=3, seconds=12.0, out=tmp_path / "sim")
    sim.render.intrinsics = CameraIntrinsics(width=320, height=240, fx=307.0, fy=307.0, cx=160.0, cy=120.0)  # quicker
    run_sim(sim)
    agent = subprocess.Popen(
        [sys.executable, "-m", "edge_agent.cli", "run", "--sim.replay", str(sim.out), "--sim.realtime",
         "--out", str(tmp_path / "robot"),
         "--robot", ROBOT, "--stream.enabled", "--stream.zenoh.connect", f"tcp/127.0.0.1:{port}",
         "--stream.zenoh.listen", f"tcp/127.0.0.1:{agent_port}", "--stream.zenoh.no-multicast-scouting", "--stream.key-file", key_file, "--stream.drain-timeout-s", str(drain_s),
         "--stream.backfill.linger-s", str(linger_s), "--health.no-console"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    flooding = threading.Event()
    flooding.set()
    answered = [0]

    def flood(session) -> None:
        import zenoh

        while flooding.is_set():  # the whole capture, again and again, from five queriers at once
            for reply in session.get(f"{backfill_key(ROBOT)}?first_seq=0;last_seq=100000000",
                                     accept_replies=zenoh.ReplyKeyExpr.ANY, consolidation=zenoh.ConsolidationMode.NONE,
                                     timeout=5.0):
                answered[0] += reply.ok is not None

    attacker = open_session(connecting(agent_port))
    flooders = [threading.Thread(target=flood, args=(attacker,), daemon=True) for _ in range(5)]
    try:
        assert wait_until(lambda: source.snapshot().delivered > 300 or agent.poll() is not None, 120.0)
        assert agent.poll() is None, agent.stdout.read()
        for thread in flooders:
            thread.start()
        assert wait_until(lambda: answered[0] > 1000, 60.0), answered
        agent.send_signal(signal.SIGTERM)
        signalled = time.monotonic()
        agent.wait(timeout=60.0)
        took_s = time.monotonic() - signalled
        still_flooding = all(thread.is_alive() for thread in flooders)
    finally:
        flooding.clear()
        if agent.poll() is None:
            agent.kill()
        for thread in flooders:
            thread.join(10.0)
        attacker.close()
    output = agent.stdout.read()
    consumer.join(60.0)
    stats = source.snapshot()
    source.close()
    assert agent.returncode == 0, output
    assert "SIGTERM received" in output  # stopped by the signal, not by the end of the replay
    assert still_flooding and took_s < drain_s + linger_s + 10.0, (took_s, output)
    files = mcap_library_messages(tmp_path / "robot" / "capture")
    assert delivered == files and stats.complete, (stats, output[-2000:])

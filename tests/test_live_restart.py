"""ZenohLiveSource when the agent restarts under the same name (a new capture id) and when told to
ignore captures it already has (rag3dsg serve), over real Zenoh sessions on loopback. The
"agent" here is a bare session that puts attachments the way the agent does (a test double)."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

import pytest

pytest.importorskip("zenoh")

from backend.ingest.live_config import LiveSourceConfig  # noqa: E402
from backend.ingest.live_source import ZenohLiveSource  # noqa: E402
from shared.errors import ConfigError  # noqa: E402
from shared.stream import CaptureDigest, StreamAttachment, end_of_capture_key, liveliness_key  # noqa: E402
from shared.topics import zenoh_key  # noqa: E402
from shared.zenoh_session import open_session  # noqa: E402
from tests.zenoh_util import connecting, free_tcp_port, listening, wait_until  # noqa: E402

ROBOT = "restartbot"
TOPIC = "/imu/data"


class BareAgent:
    """Puts numbered messages of a given capture id on the robot's keys (a test double of the agent)."""

    def __init__(self, port: int) -> None:
        self.session = open_session(connecting(port))
        self.token = self.session.liveliness().declare_token(liveliness_key(ROBOT))
        self.digests: dict[int, CaptureDigest] = {}

    def put(self, capture_id: int, seq: int) -> None:
        payload = f"{capture_id}:{seq}".encode()
        self.digests.setdefault(capture_id, CaptureDigest()).add(seq, TOPIC, seq, payload)
        self.session.put(zenoh_key(ROBOT, TOPIC), payload,
                         attachment=StreamAttachment(seq, seq, capture_id).to_bytes())

    def end(self, capture_id: int) -> None:
        self.session.put(end_of_capture_key(ROBOT), self.digests[capture_id].end(capture_id).to_bytes())

    def close(self) -> None:
        self.token.undeclare()
        self.session.close()


@contextmanager
def following(config: LiveSourceConfig, port: int):
    """(source, delivered messages, the consumer thread, the agent), once the source sees the
    agent; both are closed on the way out (the source's snapshot stays readable)."""
    source = ZenohLiveSource(config).start()
    got: list = []
    thread = threading.Thread(target=lambda: got.extend(source), daemon=True)
    thread.start()
    agent = BareAgent(port)
    try:
        assert wait_until(lambda: source.snapshot().robot_present, 5)
        time.sleep(0.3)  # the source's subscriber reaching the agent's session
        yield source, got, thread, agent
    finally:
        agent.close()
        source.close()


@pytest.fixture
def port():
    return free_tcp_port()


def test_a_restarted_agent_ends_the_old_capture_as_superseded(port):
    config = LiveSourceConfig(robot=ROBOT, zenoh=listening(port), reorder_window_s=0.05, superseded_after_s=1.0,
                              end_query_interval_s=0.2)
    with following(config, port) as (source, got, thread, agent):
        for seq in range(5):
            agent.put(1, seq)
        assert wait_until(lambda: len(got) == 5, 5)
        # Control: the old capture merely quiet (no other capture arriving) does not end the stream.
        thread.join(1.6)
        assert thread.is_alive() and source.snapshot().superseded_by is None
        deadline = time.monotonic() + 5
        seq = 0
        while thread.is_alive() and time.monotonic() < deadline:  # the new capture keeps coming
            agent.put(2, seq)
            seq += 1
            thread.join(0.1)
        assert not thread.is_alive(), "the old capture's stream never ended"
    stats = source.snapshot()
    assert [m.seq for m in got] == list(range(5)) and all(m.data.startswith(b"1:") for m in got)
    assert stats.capture_id == 1 and stats.superseded_by == 2
    assert stats.ended_without_announcement and not stats.complete and stats.lost == []


def test_ignored_captures_are_never_followed(port):
    config = LiveSourceConfig(robot=ROBOT, zenoh=listening(port), reorder_window_s=0.05,
                              ignore_captures=["0000000000000001"])
    with following(config, port) as (source, got, thread, agent):
        for seq in range(5):
            agent.put(1, seq)  # a finished capture, still announced by a lingering agent
        agent.end(1)
        for seq in range(3):
            agent.put(2, seq)
        agent.end(2)
        thread.join(10)
        assert not thread.is_alive()
    stats = source.snapshot()
    assert [m.data for m in got] == [b"2:0", b"2:1", b"2:2"]
    assert stats.capture_id == 2 and stats.complete and stats.ignored_capture == 6  # 5 messages and an end


def test_ignore_captures_must_be_hex_capture_ids():
    with pytest.raises(ConfigError, match="not a 64-bit capture id"):
        LiveSourceConfig(ignore_captures=["xyz"])
    with pytest.raises(ConfigError, match="superseded_after_s"):
        LiveSourceConfig(superseded_after_s=0)

"""The backend side of streaming: MessageSource, McapSource, ZenohLiveSource (gaps, backfill,
liveliness, end of capture), over real Zenoh sessions on loopback and real MCAP captures."""

from __future__ import annotations

import json
import random
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from backend.ingest.capture_reader import CaptureReader, CaptureReaderConfig
from backend.ingest.live_source import LiveSourceConfig, LostRange, ZenohLiveSource
from backend.ingest.sources import McapSource, MessageSource, RawMessage, header_stamp_ns
from shared.capture.layout import capture_files
from shared.capture.recorder import McapRecorder, RecorderConfig, RecorderListener
from shared import messages, topics
from shared.camera import CameraIntrinsics
from shared.stream import BackfillRequest, CaptureDigest, CaptureEnd, StreamAttachment, backfill_key, end_of_capture_key, liveliness_key
from shared.topics import topic_by_name, zenoh_key
from shared.sim.pipeline import SimConfig
from shared.zenoh_session import ZenohConfig, open_session
from tests.capture_compare import mcap_library_messages
from tests.sim_util import record_sim_capture, simulated_build
from tests.zenoh_util import connecting, free_tcp_port, listening, wait_until

ROBOT = "testbot"


@pytest.fixture(scope="module")
def sim_capture(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("stream")
    sim = SimConfig(scene="office", seed=3, seconds=1.0, out=root / "sim")
    sim.render.intrinsics = CameraIntrinsics(width=320, height=240, fx=307.0, fy=307.0, cx=160.0, cy=120.0)  # quicker
    return record_sim_capture(sim, root)



class AgentDouble:
    """A test double of the edge agent's streamer (not the agent): it publishes a real capture's
    messages with StreamAttachments the way the agent does, skipping the sequence numbers it is
    told to (a lossy link), answers backfill queries from the file except for `unavailable`
    ones, holds the robot's liveliness token, and announces the end of the capture."""

    def __init__(self, capture: Path, zenoh: ZenohConfig, unavailable: frozenset[int] = frozenset()) -> None:
        self.messages = mcap_library_messages(capture)
        self.zenoh = zenoh
        self.unavailable = unavailable
        self.ended = False
        self.queries: list[BackfillRequest] = []
        self.session = None
        self.open()

    def open(self) -> None:
        import zenoh

        self.session = open_session(self.zenoh)
        self.publishers = {
            name: self.session.declare_publisher(zenoh_key(ROBOT, name), congestion_control=zenoh.CongestionControl.BLOCK)
            for name in sorted({m.topic for m in self.messages})
        }
        self.backfill = self.session.declare_queryable(backfill_key(ROBOT), self._answer_backfill)
        self.end_queryable = self.session.declare_queryable(end_of_capture_key(ROBOT), self._answer_end)
        self.token = self.session.liveliness().declare_token(liveliness_key(ROBOT))

    def close(self) -> None:
        if self.session is not None:
            self.token.undeclare()
            self.session.close()
            self.session = None

    def wait_for_subscriber(self) -> None:
        assert wait_until(lambda: all(p.matching_status.matching for p in self.publishers.values()), 10.0)

    def publish(self, seqs, skip=frozenset()) -> None:
        for m in (self.messages[s] for s in seqs):
            if m.seq not in skip:
                self.publishers[m.topic].put(m.data, attachment=StreamAttachment(m.seq, m.log_time_ns).to_bytes())

    def capture_end(self) -> CaptureEnd:
        digest = CaptureDigest()
        for m in self.messages:
            digest.add(m.seq, m.topic, m.log_time_ns, m.data)
        return digest.end(0)

    def end(self) -> None:
        self.ended = True
        self.session.put(end_of_capture_key(ROBOT), self.capture_end().to_bytes())

    def _answer_backfill(self, query) -> None:
        request = BackfillRequest.from_parameters(str(query.parameters))
        self.queries.append(request)
        for m in self.messages:
            if request.contains(m.seq, m.topic, m.log_time_ns) and m.seq not in self.unavailable:
                query.reply(zenoh_key(ROBOT, m.topic), m.data, attachment=StreamAttachment(m.seq, m.log_time_ns).to_bytes())

    def _answer_end(self, query) -> None:
        if self.ended:
            query.reply(end_of_capture_key(ROBOT), self.capture_end().to_bytes())
        else:
            query.reply_err("still recording")


class Recorded(MessageSource):
    """Passes a source's messages on and keeps a copy (to compare what a reader consumed)."""

    def __init__(self, source: MessageSource) -> None:
        self.source, self.seen, self.description = source, [], source.description

    def __iter__(self):
        for message in self.source:
            self.seen.append(message)
            yield message


def live_config(zenoh: ZenohConfig, **overrides) -> LiveSourceConfig:
    config = LiveSourceConfig(robot=ROBOT, zenoh=zenoh, reorder_window_s=0.1, backfill_retry_initial_s=0.05,
                              backfill_retry_max_s=0.2, end_query_interval_s=0.3, start_timeout_s=20.0)
    for name, value in overrides.items():
        setattr(config, name, value)
    return config


def consume(source: ZenohLiveSource, into: list) -> threading.Thread:
    thread = threading.Thread(target=lambda: into.extend(source), daemon=True)
    thread.start()
    return thread


def finished(source, thread):
    """The stream's stats once the consumer thread has read it to its end (at most 30 s)."""
    thread.join(30)
    return source.snapshot()


def assert_frames_equal(live, offline) -> None:
    assert len(live) == len(offline) > 0
    for a, b in zip(live, offline):
        assert (a.index, a.stamp_ns) == (b.index, b.stamp_ns)
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
        assert a.intrinsics == b.intrinsics
        assert np.array_equal(a.T_map_camera.matrix(), b.T_map_camera.matrix())


# McapSource ------------------------------------------------------------------------------
def test_mcap_source_numbers_messages_as_the_recorder_wrote_them_across_split_files(tmp_path):
    class Taps(RecorderListener):
        def __init__(self):
            self.seen = []

        def on_message(self, seq, topic, cdr, log_time_ns, publish_time_ns):
            self.seen.append(RawMessage(seq, topic.name, log_time_ns, bytes(cdr)))

    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="split", split_size_bytes=4096,
                                           chunk_size_bytes=1024, min_free_disk_bytes=0, resume_free_disk_bytes=0))
    taps = Taps()
    recorder.add_listener(taps)
    rng = random.Random(5)
    for i in range(150):  # log times out of write order, as sensors with different latencies give
        stamp = 10**9 + i * 10**6
        msg = messages.imu(stamp, "imu_link", (0.0, 0.0, 9.8), (0.1, 0.0, 0.0)) \
            if i % 3 else messages.pose_stamped(stamp, "map", _pose(i))
        topic = topics.IMU if i % 3 else topics.CAMERA_POSE
        recorder.write(topic, messages.encode(msg), stamp + rng.randrange(0, 50) * 10**6, stamp)
    recorder.close()
    source = McapSource(recorder.capture_dir)
    assert len(source.files) >= 3
    got = list(source)
    assert got == taps.seen and [m.seq for m in got] == list(range(150))
    assert list(source) == got  # files can be read again
    assert source.known_topics() == {"/imu/data": "sensor_msgs/msg/Imu", "/camera/pose": "geometry_msgs/msg/PoseStamped"}


def _pose(i: int):
    from shared.se3 import Pose

    return Pose.from_yaw([0.1 * i, 0.0, 0.0], 0.01 * i)


def test_header_stamps_read_from_cdr_are_the_agents_publish_times(sim_capture):
    for file in capture_files(sim_capture):
        with open(file, "rb") as stream:
            for schema, _, message in make_reader(stream).iter_messages(log_time_order=False):
                assert header_stamp_ns(message.data, schema.name) == message.publish_time
    assert header_stamp_ns(b"\x00\x01\x00\x00" + b"\x00" * 4, "tf2_msgs/msg/TFMessage") is None  # no transforms
    assert header_stamp_ns(b"\x07\x07", "sensor_msgs/msg/Imu") is None


def test_a_capture_reader_on_an_mcap_source_reads_what_it_reads_from_the_path(sim_capture):
    config = CaptureReaderConfig(frame_stride=4)
    assert_frames_equal(list(CaptureReader(McapSource(sim_capture), config)), list(CaptureReader(sim_capture, config)))


# ZenohLiveSource -------------------------------------------------------------------------
@pytest.mark.parametrize("max_buffer_bytes", [256 * 1024 * 1024, 2 * 1024 * 1024], ids=["roomy", "tight-buffer"])
def test_dropped_messages_are_backfilled_and_the_stream_gives_the_files_frames(sim_capture, max_buffer_bytes):
    port = free_tcp_port()
    agent = AgentDouble(sim_capture, listening(port))
    n = len(agent.messages)
    rng = random.Random(11)
    dropped = {0, 1, n - 1} | set(rng.sample(range(n), n // 10))  # the first, the last and 10% between
    source = ZenohLiveSource(live_config(connecting(port), max_buffer_bytes=max_buffer_bytes)).start()
    recorded = Recorded(source)
    try:
        agent.wait_for_subscriber()
        reader = CaptureReader(recorded, CaptureReaderConfig(frame_stride=3))
        frames: list = []
        thread = threading.Thread(target=lambda: frames.extend(reader), daemon=True)
        thread.start()
        agent.publish(range(n), skip=dropped)
        agent.end()
        thread.join(30)
        assert not thread.is_alive()
        stats = source.snapshot()
    finally:
        source.close()
        agent.close()
    assert recorded.seen == agent.messages  # message for message, in the file's order
    assert stats.lost == [] and stats.pending == 0 and stats.end_message_count == n
    assert stats.received_live + stats.received_backfill == n and stats.received_backfill >= len(dropped)
    assert stats.gaps >= 1 and stats.backfill_queries >= 1
    if max_buffer_bytes < 10 * 1024 * 1024:
        assert stats.deferred > 0  # the buffer stayed bounded; backfill fetched what it left
    else:
        assert stats.deferred == 0 and stats.received_backfill == len(dropped)
        assert all(q.first_seq is not None for q in agent.queries)  # it asked by sequence number
    offline = CaptureReader(sim_capture, CaptureReaderConfig(frame_stride=3))
    assert_frames_equal(frames, list(offline))
    assert topics.SIM_INSTANCE.name in reader.topics and replace(reader.stats, files=[]) == replace(offline.stats, files=[])


def test_a_gap_the_agent_cannot_fill_is_reported_after_the_timeout_and_skipped(sim_capture):
    port = free_tcp_port()
    agent = AgentDouble(sim_capture, listening(port), unavailable=frozenset({20, 21, 22}))
    n = len(agent.messages)
    source = ZenohLiveSource(live_config(connecting(port), gap_give_up_s=1.5)).start()
    got: list = []
    try:
        agent.wait_for_subscriber()
        started = time.monotonic()
        thread = consume(source, got)
        agent.publish(range(n), skip={20, 21, 22, 30})
        agent.end()
        assert wait_until(lambda: source.snapshot().lost, 10.0)
        given_up_after = time.monotonic() - started
        thread.join(10)
        stats = source.snapshot()
    finally:
        source.close()
        agent.close()
    assert given_up_after >= 1.5  # never before the timeout
    assert stats.lost == [LostRange(20, 22, stats.lost[0].reason)] and "1.5 s" in stats.lost[0].reason
    assert [m.seq for m in got] == [s for s in range(n) if s not in (20, 21, 22)]  # 30 was backfilled
    assert len(agent.queries) >= 3  # it kept asking, with backoff


def test_a_robot_that_announced_its_end_and_went_away_with_gaps_open_ends_the_stream(sim_capture):
    """Found by CI under load: an agent killed while lingering after its end left the run waiting
    forever (gaps only age while the robot is reachable). Control: while it stays reachable, the
    same gaps outlive end_of_stream_timeout_s; once it is gone that long they are given up."""
    port = free_tcp_port()
    agent = AgentDouble(sim_capture, listening(port), unavailable=frozenset({20, 21, 22}))
    n = len(agent.messages)
    source = ZenohLiveSource(live_config(connecting(port), gap_give_up_s=60.0, end_of_stream_timeout_s=1.0)).start()
    got: list = []
    try:
        agent.wait_for_subscriber()
        assert wait_until(lambda: source.snapshot().robot_present)
        thread = consume(source, got)
        agent.publish(range(n), skip={20, 21, 22})
        agent.end()
        assert wait_until(lambda: source.snapshot().end_message_count == n)
        time.sleep(2.5)  # reachable, so the gaps wait (for gap_give_up_s), whatever end_of_stream_timeout_s says
        assert source.snapshot().lost == [] and thread.is_alive()
        agent.close()
        left = time.monotonic()
        stats = finished(source, thread)
        took = time.monotonic() - left
    finally:
        source.close()
        agent.close()
    assert not thread.is_alive() and 1.0 <= took < 15.0
    assert stats.lost == [LostRange(20, 22, stats.lost[0].reason)] and "went away" in stats.lost[0].reason
    assert [m.seq for m in got] == [s for s in range(n) if s not in (20, 21, 22)]
    assert not stats.complete and not stats.ended_without_announcement


def test_a_link_cut_mid_capture_is_caught_up_by_backfill_and_presence_is_seen_going_and_coming(sim_capture):
    port = free_tcp_port()
    presence: list[bool] = []
    config = live_config(listening(port), gap_give_up_s=1.0)  # shorter than the cut: the clock must stop while away
    source = ZenohLiveSource(config, on_presence=presence.append).start()
    agent = AgentDouble(sim_capture, connecting(port))
    n = len(agent.messages)
    got: list = []
    try:
        agent.wait_for_subscriber()
        assert wait_until(lambda: source.snapshot().robot_present)
        thread = consume(source, got)
        agent.publish(range(0, n // 3))
        agent.close()  # the link drops; the agent goes on recording n//3 .. 2n//3 without a subscriber
        assert wait_until(lambda: not source.snapshot().robot_present)
        time.sleep(2.0)
        agent.open()  # the link is back
        agent.wait_for_subscriber()
        agent.publish(range(2 * n // 3, n))
        agent.end()
        stats = finished(source, thread)
    finally:
        source.close()
        agent.close()
    assert got == agent.messages and stats.lost == []
    assert presence == [True, False, True] and (stats.robot_arrivals, stats.robot_departures) == (2, 1)
    assert stats.received_backfill >= n // 3


def test_client_mode_through_a_router(sim_capture):
    port = free_tcp_port()
    router = open_session(ZenohConfig(mode="router", listen=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False))
    client = ZenohConfig(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast_scouting=False)
    agent = AgentDouble(sim_capture, client)
    source = ZenohLiveSource(live_config(client)).start()
    n = len(agent.messages)
    got: list = []
    try:
        agent.wait_for_subscriber()
        thread = consume(source, got)
        agent.publish(range(n), skip=set(range(5, n, 7)))
        agent.end()
        stats = finished(source, thread)
    finally:
        source.close()
        agent.close()
        router.close()
    assert got == agent.messages and stats.received_backfill == len(range(5, n, 7)) and stats.robot_arrivals == 1


def test_a_missed_end_announcement_is_asked_for(sim_capture):
    port = free_tcp_port()
    agent = AgentDouble(sim_capture, listening(port))
    source = ZenohLiveSource(live_config(connecting(port))).start()
    got: list = []
    try:
        agent.wait_for_subscriber()
        thread = consume(source, got)
        agent.publish(range(len(agent.messages) - 3))  # the last three and the put of the end are lost
        agent.ended = True
        thread.join(15)
    finally:
        source.close()
        agent.close()
    assert got == agent.messages


def test_the_live_source_refuses_bad_config_and_says_when_nothing_comes():
    with pytest.raises(ValueError, match="robot name"):
        ZenohLiveSource(LiveSourceConfig(robot="a/b"))
    with pytest.raises(ValueError, match="reorder_window_s"):
        ZenohLiveSource(LiveSourceConfig(reorder_window_s=-1.0))
    with pytest.raises(ValueError, match="backfill_batch_messages"):
        ZenohLiveSource(LiveSourceConfig(backfill_batch_messages=0))
    source = ZenohLiveSource(live_config(listening(free_tcp_port()), start_timeout_s=0.5))
    try:
        with pytest.raises(TimeoutError, match=f"robot {ROBOT} within 0.5 s"):
            list(source)
    finally:
        source.close()


def test_a_stream_cannot_be_counted_but_is_checked_at_its_end(sim_capture):
    class Listed(MessageSource):
        description = "a listed stream"

        def __init__(self, items):
            self.items = items

        def __iter__(self):
            return iter(self.items)

    imu_only = [m for m in mcap_library_messages(sim_capture) if m.topic == topic_by_name("/imu/data").name]
    reader = CaptureReader(Listed(imu_only))
    with pytest.raises(ValueError, match="stream: its frames cannot be counted"):
        reader.count()
    with pytest.raises(ValueError, match="a listed stream has no /camera/color/image_raw/compressed topic"):
        list(reader)


def simulated_live_args(run: Path, sim_capture: Path, port: int, *extra: str) -> list[str]:
    """`rag3dsg live` following ROBOT's stream on loopback, with the simulated providers, into `run`."""
    return ["live", "--robot", ROBOT, "--out", str(run), "--world", str(sim_capture / "world.json"),
            "--source.zenoh.mode", "peer", "--source.zenoh.connect", f"tcp/127.0.0.1:{port}",
            "--source.zenoh.no-multicast-scouting", "--source.reorder-window-s", "0.1", "--source.start-timeout-s", "20",
            "--ingest.frame-stride", "3", "perception.segmenter:simulated", "perception.embedder:simulated",
            "providers.vlm:simulated", "--viz.no-enabled", *extra]


# rag3dsg live ----------------------------------------------------------------------------
@pytest.mark.slow
def test_rag3dsg_live_keeps_the_stream_as_a_capture_and_builds_the_offline_graph(sim_capture, tmp_path):
    from backend.cli import main as rag3dsg
    from backend.graph.scene_graph import SceneGraph
    from backend.pipeline import BuildConfig, build_graph

    port = free_tcp_port()
    agent = AgentDouble(sim_capture, listening(port))
    n = len(agent.messages)
    codes: list[int] = []
    run = tmp_path / "live"
    args = simulated_live_args(run, sim_capture, port, "--maintenance.min-observations", "1", "--progress-every-s", "0.5")
    thread = threading.Thread(target=lambda: codes.append(rag3dsg(args)), daemon=True)
    thread.start()
    try:
        agent.wait_for_subscriber()
        agent.publish(range(n), skip=set(range(3, n, 9)))
        agent.end()
        thread.join(60)
    finally:
        agent.close()
    assert codes == [0]
    assert mcap_library_messages(run / "capture") == agent.messages  # the run kept exactly the agent's file
    stream = json.loads((run / "stream.json").read_text())
    assert stream["complete"] and stream["kept_messages"] == n and stream["lost"] == []
    build_graph(simulated_build(BuildConfig(capture=sim_capture, out=tmp_path / "offline"), frame_stride=3))
    live, offline = SceneGraph.load(run / "graph.json"), SceneGraph.load(tmp_path / "offline" / "graph.json")
    assert live.nodes and live.nodes == offline.nodes and live.edges == offline.edges


@pytest.mark.slow
def test_a_kept_capture_short_of_a_lost_range_says_so_itself_in_edge_agent_info(sim_capture, tmp_path, capsys):
    """Messages 20-22 never come (the agent no longer has them): `rag3dsg live` ends incomplete, and
    the kept capture's own metadata.yaml names the robot, its capture and the lost range, which
    `edge-agent info` prints for the capture folder alone, copied away from its run folder."""
    import shutil

    from backend.cli import main as rag3dsg
    from edge_agent.cli import main as edge_agent
    from shared.capture.info import capture_info

    port = free_tcp_port()
    agent = AgentDouble(sim_capture, listening(port), unavailable=frozenset({20, 21, 22}))
    n = len(agent.messages)
    codes: list[int] = []
    run = tmp_path / "live"
    args = simulated_live_args(run, sim_capture, port, "--source.gap-give-up-s", "1.0")
    thread = threading.Thread(target=lambda: codes.append(rag3dsg(args)), daemon=True)
    thread.start()
    try:
        agent.wait_for_subscriber()
        agent.publish(range(n), skip={20, 21, 22})
        agent.end()
        thread.join(90)
    finally:
        agent.close()
    assert codes == [1]  # incomplete
    received = capture_info(run / "capture").received
    assert received is not None and not received.complete and received.robot == ROBOT
    assert [(s.first_seq, s.last_seq) for s in received.lost] == [(20, 22)] and received.lost_messages == 3
    stream = json.loads((run / "stream.json").read_text())
    assert received.capture_id == int(stream["capture"], 16)
    alone = tmp_path / "copied" / "capture"
    shutil.copytree(run / "capture", alone)
    capsys.readouterr()
    assert edge_agent(["info", str(alone)]) == 0
    out = capsys.readouterr().out
    assert f"received over the stream from robot {ROBOT} (capture {stream['capture']}): NOT COMPLETE, 3 messages lost in transit in 1 range (seq 20-22" in out


@pytest.mark.slow
def test_a_sigterm_while_the_run_closes_comes_after_the_capture_stream_json_and_status_agree(sim_capture, tmp_path,
                                                                                               monkeypatch, capsys):
    """`rag3dsg live` in this (the main) thread, as systemd and `rag3dsg serve` run it; SIGTERM
    arrives while it closes the kept capture, after the build. The signal is held until the
    capture, stream.json and status.json are written, then stops the command: all three say the
    run completed, and the command says so too."""
    import signal

    from backend.cli import main as rag3dsg
    from shared.capture.info import capture_info

    original = McapRecorder.close

    def close_with_a_sigterm(recorder):
        if not recorder.closed:
            signal.raise_signal(signal.SIGTERM)  # its handler runs at once, inside the close
        original(recorder)

    monkeypatch.setattr(McapRecorder, "close", close_with_a_sigterm)
    previous = signal.getsignal(signal.SIGTERM)
    port = free_tcp_port()
    agent = AgentDouble(sim_capture, listening(port))
    run = tmp_path / "live"

    def stream():
        agent.wait_for_subscriber()
        agent.publish(range(len(agent.messages)))
        agent.end()

    publisher = threading.Thread(target=stream, daemon=True)
    publisher.start()
    try:
        code = rag3dsg(simulated_live_args(run, sim_capture, port))
    finally:
        publisher.join(30)
        agent.close()
    assert signal.getsignal(signal.SIGTERM) == previous  # the command put the handler back
    assert code == 130 and "(" + str(run) + "/status.json: complete)" in capsys.readouterr().err
    assert json.loads((run / "status.json").read_text())["state"] == "complete"
    assert json.loads((run / "stream.json").read_text())["complete"]
    assert capture_info(run / "capture").received.complete
    assert mcap_library_messages(run / "capture") == agent.messages


def test_a_restarted_agents_new_capture_is_never_mixed_into_the_followed_one(sim_capture):
    """Sequence numbers restart at 0 with every capture; the capture id keeps them apart."""
    port = free_tcp_port()
    agent = AgentDouble(sim_capture, listening(port))
    n = len(agent.messages)
    source = ZenohLiveSource(live_config(connecting(port))).start()
    got: list = []
    try:
        agent.wait_for_subscriber()
        thread = consume(source, got)
        agent.publish(range(n // 2))
        for m in agent.messages[: n // 4]:  # another capture of the same robot: seq 0.., and its end
            agent.publishers[m.topic].put(m.data, attachment=StreamAttachment(m.seq, m.log_time_ns, 7).to_bytes())
        agent.session.put(end_of_capture_key(ROBOT), CaptureEnd(n // 4, 7).to_bytes())
        agent.publish(range(n // 2, n))
        agent.end()
        stats = finished(source, thread)
    finally:
        source.close()
        agent.close()
    assert got == agent.messages and stats.lost == [] and stats.end_message_count == n
    assert stats.capture_id == 0 and stats.other_capture == n // 4 + 1


def test_an_operators_teleop_command_on_the_robots_keys_is_not_a_bad_sample():
    """`rag3dsg live` follows rag3dsg/<robot>/**, which also holds the operator's Twists on
    rag3dsg/<robot>/cmd_vel (shared/teleop.py): those are skipped quietly, while a sample on a
    key that is no topic still counts as bad."""
    from types import SimpleNamespace

    from shared.teleop import cmd_vel_key

    source = ZenohLiveSource(live_config(ZenohConfig()))
    twist = SimpleNamespace(key_expr=cmd_vel_key(ROBOT), attachment=None, payload=None)
    assert source._read(twist) is None and source.snapshot().bad_samples == 0
    stray = SimpleNamespace(key_expr=f"rag3dsg/{ROBOT}/not/a/topic/@x", attachment=None, payload=None)
    assert source._read(stray) is None and source.snapshot().bad_samples == 1

"""The edge side of streaming over real loopback Zenoh sessions, against real MCAP files:
publisher bytes and QoS, backfill from disk (finished split files, the open file) and memory,
error replies, liveliness, the end of the capture, and a stalled network never blocking the recorder."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from edge_agent.sinks.backfill import BackfillConfig
from shared.capture.recorder import McapRecorder, RecorderConfig
from edge_agent.sinks.zenoh_publisher import EdgeStreamer, StreamConfig
from shared import topics
from shared.stream import BackfillRequest, CaptureDigest, CaptureEnd, StreamAttachment, backfill_key, end_of_capture_key, liveliness_key
from shared.topics import parse_zenoh_key, robot_key_expr, topic_by_name
from shared.zenoh_session import ZenohConfig, open_session
from tests.mcap_util import CapturePlan, planned_messages
from tests.zenoh_util import connecting, free_tcp_port, listening, queryable_reachable, wait_until

ROBOT = "scout"


# helpers ------------------------------------------------------------------------------------
@pytest.fixture
def backend():
    """A 'backend' peer session listening on a free port; the agent connects to it."""
    port = free_tcp_port()
    session = open_session(listening(port))
    yield session, port
    session.close()


def stream_config(port: int, **options) -> StreamConfig:
    backfill = options.pop("backfill", BackfillConfig(linger_s=0.0))
    return StreamConfig(enabled=True, zenoh=connecting(port), backfill=backfill, **options)


class Collector:
    """Every sample on rag3dsg/<robot>/**, as (seq, topic, payload, log time) plus its QoS."""

    def __init__(self, session, robot: str = ROBOT) -> None:
        self.samples: list[tuple[int, str, bytes, int]] = []
        self.capture_ids: set[int] = set()
        self.qos: dict[str, set] = {}
        self._lock = threading.Lock()
        self.subscriber = session.declare_subscriber(robot_key_expr(robot), self._on_sample)

    def _on_sample(self, sample) -> None:
        attachment = StreamAttachment.from_bytes(sample.attachment.to_bytes())
        _, topic = parse_zenoh_key(str(sample.key_expr))
        with self._lock:
            self.samples.append((attachment.seq, topic, sample.payload.to_bytes(), attachment.log_time_ns))
            self.capture_ids.add(attachment.capture_id)
            self.qos.setdefault(topic, set()).add((str(sample.congestion_control), str(sample.priority)))

    def __len__(self) -> int:
        with self._lock:
            return len(self.samples)


def query_backfill(session, request: BackfillRequest | str, robot: str = ROBOT, **options):
    """(messages, errors) for one backfill query, asked the way the contract says."""
    parameters = request.to_parameters() if isinstance(request, BackfillRequest) else request
    kwargs = {"accept_replies": zenoh.ReplyKeyExpr.ANY, "consolidation": zenoh.ConsolidationMode.NONE, "timeout": 10.0}
    kwargs.update(options)
    got, errors = [], []
    for reply in session.get(f"{backfill_key(robot)}?{parameters}", **kwargs):
        if reply.ok is None:
            errors.append(reply.err.payload.to_string())
            continue
        attachment = StreamAttachment.from_bytes(reply.ok.attachment.to_bytes())
        _, topic = parse_zenoh_key(str(reply.ok.key_expr))
        got.append((attachment.seq, topic, reply.ok.payload.to_bytes(), attachment.log_time_ns))
    return got, errors


def file_messages(capture_dir: Path) -> list[tuple[int, str, bytes, int]]:
    """The capture's messages read back with mcap's own reader, numbered in file order across split files."""
    files = sorted(capture_dir.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    out = []
    for path in files:
        with open(path, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
                out.append((len(out), channel.topic, bytes(message.data), message.log_time))
    return out


def files_end(messages, capture_id: int) -> CaptureEnd:
    """The end a capture of exactly these (seq, topic, cdr, log time) messages announces."""
    digest = CaptureDigest()
    for seq, topic, cdr, log_time in messages:
        digest.add(seq, topic, log_time, cdr)
    return digest.end(capture_id)


def written_list(plan_messages) -> list[tuple[int, str, bytes, int]]:
    return [(seq, topic.name, cdr, log_time) for seq, (log_time, topic, cdr, _) in enumerate(plan_messages)]


def record(recorder: McapRecorder, plan_messages) -> None:
    for log_time, topic, cdr, stamp in plan_messages:
        assert recorder.write(topic, cdr, log_time, stamp)


# publishing ---------------------------------------------------------------------------------
def test_the_stream_carries_the_files_bytes_and_order_with_image_qos_below_the_rest(backend, tmp_path):
    session, port = backend
    collector = Collector(session)
    ends: list[CaptureEnd] = []
    end_subscriber = session.declare_subscriber(end_of_capture_key(ROBOT), lambda s: ends.append(CaptureEnd.from_bytes(s.payload.to_bytes())))
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap", chunk_size_bytes=64 * 1024,
                                           split_size_bytes=400 * 1024))
    streamer = EdgeStreamer(ROBOT, stream_config(port)).attach(recorder).start()
    publisher = streamer.publisher(topics.IMU)
    assert wait_until(lambda: publisher.matching_status.matching)
    plan = planned_messages(CapturePlan(seconds=1.0))
    record(recorder, plan)
    recorder.close()
    wait_until(lambda: len(collector) == len(plan) and ends, timeout_s=15.0)
    end_subscriber.undeclare()

    on_disk = file_messages(recorder.capture_dir)
    assert len(list(recorder.capture_dir.glob("*.mcap"))) >= 2  # the seq runs on across split files
    assert on_disk == written_list(plan)
    live = sorted(collector.samples)
    assert all(on_disk[sample[0]] == sample for sample in live)  # what arrived is the file's, byte for byte
    # Images go out with congestion control DROP: on a loaded machine Zenoh may drop some on the
    # way (backfill has them). Reliable topics must all arrive, and the union must be the file.
    arrived = {sample[0] for sample in live}
    assert all(m[0] in arrived for m in on_disk if not topic_by_name(m[1]).droppable)
    missing = [m[0] for m in on_disk if m[0] not in arrived]
    if missing:
        refilled, errors = query_backfill(session, BackfillRequest(first_seq=min(missing), last_seq=max(missing)))
        assert not errors and {m[0]: m for m in refilled}.keys() >= set(missing)
        assert all(on_disk[m[0]] == m for m in refilled)
    stats = streamer.finish()  # stops serving backfill
    assert ends == [files_end(on_disk, streamer.store.capture_id)]  # count, per-topic counts and digest of the files
    assert ends[0].message_count == len(plan)
    assert collector.capture_ids == {streamer.store.capture_id}  # one capture, one id on every message
    assert stats.published_total == len(plan) and stats.dropped_total == 0 and stats.end_published
    for name, qos in collector.qos.items():
        expected = ((str(zenoh.CongestionControl.DROP), str(zenoh.Priority.DATA_LOW)) if topic_by_name(name).droppable
                    else (str(zenoh.CongestionControl.BLOCK), str(zenoh.Priority.DATA)))
        assert qos == {expected}, name


def test_each_topic_has_its_own_publisher_with_its_delivery_class(backend, tmp_path):
    _, port = backend
    with EdgeStreamer(ROBOT, stream_config(port, image_priority="background")) as streamer:
        for topic in topics.ALL_TOPICS:
            publisher = streamer.publisher(topic)
            assert str(publisher.key_expr) == topics.zenoh_key(ROBOT, topic)
            if topic.droppable:
                assert (publisher.congestion_control, publisher.priority, publisher.reliability) == (
                    zenoh.CongestionControl.DROP, zenoh.Priority.BACKGROUND, zenoh.Reliability.BEST_EFFORT), topic.name
            else:
                assert (publisher.congestion_control, publisher.priority, publisher.reliability) == (
                    zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA, zenoh.Reliability.RELIABLE), topic.name
        assert {t.name for t in topics.ALL_TOPICS if t.droppable} == {
            topics.COLOR_IMAGE.name, topics.DEPTH_IMAGE.name, topics.SIM_INSTANCE.name}


def test_a_bad_priority_name_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="image_priority must be one of"):
        StreamConfig(image_priority="urgent")  # type: ignore[arg-type]


# backfill -----------------------------------------------------------------------------------
@pytest.mark.parametrize("memory_tail_bytes, compression", [(0, "none"), (0, "zstd"), (64 * 1024 * 1024, "none")],
                         ids=["from disk", "from zstd chunks on disk", "from memory"])
def test_backfill_returns_exactly_the_stored_messages_while_recording_and_after(backend, tmp_path, memory_tail_bytes,
                                                                                 compression):
    session, port = backend
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap", chunk_size_bytes=32 * 1024,
                                           split_size_bytes=300 * 1024 if compression == "none" else 30 * 1024,
                                           fsync_interval_s=3600.0, compression=compression))
    config = stream_config(port, backfill=BackfillConfig(memory_tail_bytes=memory_tail_bytes, linger_s=0.0))
    streamer = EdgeStreamer(ROBOT, config).attach(recorder).start()
    plan = planned_messages(CapturePlan(seconds=1.0))
    record(recorder, plan)
    written = written_list(plan)

    # Still recording: an earlier split file, the open file's closed chunks and its unflushed tail.
    stats = recorder.stats()
    assert len(stats.files) >= 2 and 0 < stats.messages_in_closed_chunks < len(written)
    first_file_count = sum(1 for _ in make_reader(open(stats.files[0], "rb")).iter_messages())
    assert first_file_count < stats.messages_in_closed_chunks
    if memory_tail_bytes == 0:
        in_memory, _ = streamer.store.memory_usage()
        assert in_memory == len(written) - stats.messages_in_closed_chunks  # only the unflushed tail

    everything, errors = query_backfill(session, BackfillRequest(first_seq=0, last_seq=len(written) - 1))
    assert errors == [] and everything == written
    middle, _ = query_backfill(session, BackfillRequest(first_seq=first_file_count - 3, last_seq=len(written) - 2))
    assert middle == written[first_file_count - 3:len(written) - 1]
    beyond, _ = query_backfill(session, BackfillRequest(first_seq=len(written) - 2, last_seq=len(written) + 100))
    assert beyond == written[-2:]  # what is stored of a range that runs past the recording

    start_ns, end_ns = written[50][3], written[-20][3]
    names = (topics.IMU.name, topics.COLOR_IMAGE.name)
    by_time, _ = query_backfill(session, BackfillRequest(start_ns=start_ns, end_ns=end_ns, topics=names))
    expected = [m for m in written if start_ns <= m[3] <= end_ns and m[1] in names]
    assert by_time == expected and {m[1] for m in expected} == set(names)
    all_topics, _ = query_backfill(session, BackfillRequest(start_ns=start_ns, end_ns=end_ns))
    assert all_topics == [m for m in written if start_ns <= m[3] <= end_ns]

    recorder.close()
    after, _ = query_backfill(session, BackfillRequest(first_seq=0, last_seq=len(written) - 1))
    assert after == file_messages(recorder.capture_dir) == written
    end = list(session.get(end_of_capture_key(ROBOT), timeout=5.0))
    assert [CaptureEnd.from_bytes(r.ok.payload.to_bytes()) for r in end] == [files_end(written, streamer.store.capture_id)]
    assert streamer.finish().backfill.queries == 6


@pytest.mark.parametrize("parameters, message", [
    ("first_seq=5", "either first_seq and last_seq"),
    ("first_seq=a;last_seq=3", "must be integers"),
    ("first_seq=9;last_seq=3", "first_seq <= last_seq"),
    ("when=now", "unknown backfill parameters"),
    ("start_ns=1;end_ns=2;topics=/no/such_topic", "unknown topic"),
    ("", "either first_seq and last_seq"),
])
def test_bad_parameters_get_an_error_reply_that_names_the_problem(backend, tmp_path, parameters, message):
    session, port = backend
    with EdgeStreamer(ROBOT, stream_config(port)) as streamer:
        assert queryable_reachable(session, backfill_key(ROBOT))
        got, errors = query_backfill(session, parameters)
        assert got == [] and len(errors) == 1 and message in errors[0] and "bad backfill request" in errors[0]
        assert streamer.stats().backfill.bad_queries == 1


def test_a_query_that_only_accepts_replies_on_its_own_key_is_told_how_to_ask(backend, tmp_path):
    session, port = backend
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap"))
    with EdgeStreamer(ROBOT, stream_config(port)).attach(recorder) as _:
        record(recorder, planned_messages(CapturePlan(seconds=0.2)))
        assert queryable_reachable(session, backfill_key(ROBOT))
        got, errors = query_backfill(session, "first_seq=0;last_seq=3", accept_replies=zenoh.ReplyKeyExpr.MATCHING_QUERY)
        assert got == [] and len(errors) == 1 and "accept_replies=ReplyKeyExpr.ANY" in errors[0]
        still, = list(session.get(end_of_capture_key(ROBOT), timeout=5.0))
        assert still.ok is None and "still recording" in still.err.payload.to_string()
        recorder.close()


# presence, linger ---------------------------------------------------------------------------
def test_the_liveliness_token_comes_and_goes_with_the_agent_after_its_linger_which_queries_do_not_extend(backend, tmp_path):
    session, port = backend
    events: list[tuple[str, zenoh.SampleKind]] = []
    watcher = session.liveliness().declare_subscriber("rag3dsg/*/@alive", lambda s: events.append((str(s.key_expr), s.kind)),
                                                     history=True)
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap"))
    streamer = EdgeStreamer(ROBOT, stream_config(port, backfill=BackfillConfig(linger_s=1.0))).attach(recorder).start()
    assert wait_until(lambda: events == [(liveliness_key(ROBOT), zenoh.SampleKind.PUT)])
    record(recorder, planned_messages(CapturePlan(seconds=0.2)))
    recorder.close()
    finisher = threading.Thread(target=streamer.finish)
    finisher.start()
    served = 0
    deadline = time.monotonic() + 10.0  # a querier that never stops asking (it used to restart the linger each time)
    while finisher.is_alive() and time.monotonic() < deadline:
        got, _ = query_backfill(session, "first_seq=0;last_seq=0", timeout=1.0)
        served += len(got)
        time.sleep(0.05)
    assert served >= 1 and len(events) >= 1  # served during the linger
    finisher.join(timeout=1.0)
    assert not finisher.is_alive()  # and the linger ended anyway
    assert wait_until(lambda: events[-1:] == [(liveliness_key(ROBOT), zenoh.SampleKind.DELETE)])
    watcher.undeclare()


# the recorder never waits for the network ---------------------------------------------------
def test_a_stalled_backend_never_blocks_the_recorder_and_skipped_messages_are_counted(backend, tmp_path):
    session, port = backend
    release = threading.Event()
    received = []

    def stalled(sample):
        received.append(1)
        release.wait(20.0)  # a backend that stops reading: Zenoh's queues and the TCP window fill up

    subscriber = session.declare_subscriber(robot_key_expr(ROBOT), stalled)
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap"))
    config = stream_config(port, max_queued_image_bytes=4 * 1024 * 1024, max_queued_reliable_messages=200)
    streamer = EdgeStreamer(ROBOT, config).attach(recorder).start()
    assert wait_until(lambda: streamer.publisher(topics.IMU).matching_status.matching)
    image = bytes(range(256)) * 4096  # 1 MiB
    imu = b"\x00\x01\x00\x00" + bytes(300)
    count = 400

    def write_all():
        for i in range(count):
            recorder.write(topics.DEPTH_IMAGE, image, 1_000 + 10 * i, 1_000 + 10 * i)
            recorder.write(topics.IMU, imu, 1_005 + 10 * i, 1_005 + 10 * i)

    writer = threading.Thread(target=write_all)
    started = time.monotonic()
    writer.start()
    writer.join(timeout=30.0)
    assert not writer.is_alive(), "the recorder waited for the network"
    elapsed = time.monotonic() - started
    stats = streamer.stats()
    recorder.close()
    assert recorder.stats().messages_per_topic == {topics.DEPTH_IMAGE.name: count, topics.IMU.name: count}
    assert len(file_messages(recorder.capture_dir)) == 2 * count
    assert stats.dropped.get(topics.DEPTH_IMAGE.name, 0) > 0 and stats.queued_image_bytes <= 4 * 1024 * 1024
    release.set()
    final = streamer.finish(linger_s=0.0)
    assert final.published_total + final.dropped_total == 2 * count
    subscriber.undeclare()
    assert elapsed < 25.0


def test_without_a_reachable_router_the_agent_records_everything_and_counts_it_unstreamed(tmp_path):
    dead_router = ZenohConfig(mode="client", connect=[f"tcp/127.0.0.1:{free_tcp_port()}"], multicast_scouting=False)
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap"))
    config = StreamConfig(enabled=True, zenoh=dead_router, connect_retry_s=0.1, backfill=BackfillConfig(linger_s=0.0))
    streamer = EdgeStreamer(ROBOT, config).attach(recorder).start()
    plan = planned_messages(CapturePlan(seconds=0.5))
    record(recorder, plan)
    recorder.close()
    stats = streamer.finish()
    assert not stats.connected and stats.published_total == 0 and stats.dropped_total == len(plan)
    assert file_messages(recorder.capture_dir) == written_list(plan)


def test_an_invalid_zenoh_setting_fails_at_start(tmp_path):
    config = StreamConfig(enabled=True, zenoh=ZenohConfig(mode="client", extra_json5={"no/such/setting": "1"}))
    with pytest.raises(ValueError, match="invalid Zenoh setting"):
        EdgeStreamer(ROBOT, config).start()


def test_a_listener_added_after_the_first_write_is_refused(tmp_path):
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="cap"))
    recorder.write(topics.IMU, b"\x00\x01\x00\x00", 1, 1)
    with pytest.raises(RuntimeError, match="before the first write"):
        EdgeStreamer(ROBOT, StreamConfig()).attach(recorder)
    recorder.close()


# the agent ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_edge_agent_run_streams_the_simulated_capture_while_recording_it(backend, tmp_path):
    from edge_agent.cli import main as edge_agent

    session, port = backend
    collector = Collector(session)
    ends: list[CaptureEnd] = []
    end_subscriber = session.declare_subscriber(end_of_capture_key(ROBOT), lambda s: ends.append(CaptureEnd.from_bytes(s.payload.to_bytes())))
    args = ["run", "--sim", "office", "--seconds", "2", "--out", str(tmp_path), "--robot", ROBOT,
            "--stream.enabled", "--stream.zenoh.connect", f"tcp/127.0.0.1:{port}",
            "--stream.zenoh.no-multicast-scouting", "--stream.backfill.linger-s", "3", "--health.no-console"]
    agent = threading.Thread(target=lambda: edge_agent(args))
    agent.start()
    assert wait_until(lambda: ends, timeout_s=60.0)
    count = ends[0].message_count
    # What the live stream missed (the first messages may go out before the link is up), asked for by seq.
    seen = {m[0] for m in collector.samples}
    backfilled = []
    for seq in sorted(set(range(count)) - seen):
        got, errors = query_backfill(session, BackfillRequest(first_seq=seq, last_seq=seq))
        assert errors == []
        backfilled.extend(got)
    agent.join(timeout=30.0)
    assert not agent.is_alive()
    end_subscriber.undeclare()
    on_disk = file_messages(tmp_path / "capture")
    assert len(on_disk) == count and len(collector.samples) > count // 2
    assert sorted(collector.samples + backfilled) == on_disk

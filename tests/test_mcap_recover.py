"""recover() rebuilds crashed MCAP files up to their last complete chunk and never touches the original."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import tracemalloc
from pathlib import Path

import pytest
import yaml
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from rosbags.highlevel import AnyReader

from edge_agent.cli import main as edge_agent
from shared.capture.info import capture_info
from shared.capture.recorder import McapRecorder, RecorderConfig
from shared.capture.reader import has_summary
from shared.capture.recover import recover
from shared import topics
from tests.mcap_util import T0_NS, CapturePlan, planned_messages, record_capture
from tests.tmpfs_util import fill, tmpfs  # noqa: F401 (the fixture)

REPO = Path(__file__).resolve().parents[1]

# The child records IMU messages (and a 19 kB depth image every 10th) with 64 kB chunks and,
# after every write that closed a chunk, prints how many messages are in closed chunks.
CHILD = textwrap.dedent("""
    import sys
    from pathlib import Path
    import numpy as np
    from shared.capture.recorder import McapRecorder, RecorderConfig
    from shared import messages, topics
    recorder = McapRecorder(RecorderConfig(output_dir=Path(sys.argv[1]), capture_name="crash",
                                           chunk_size_bytes=64_000, fsync_interval_s=3600.0))
    depth = messages.encode(messages.depth_image_16uc1(0, "cam", np.arange(80 * 120, dtype=np.uint16).reshape(80, 120)))
    closed = 0
    for i in range(10**7):
        stamp = 1_700_000_000_000_000_000 + i * 5_000_000
        recorder.write(topics.IMU, messages.encode(messages.imu(stamp, "imu_link", [0, 0, 9.81], [0, 0, i * 1e-6])),
                       stamp + 1000, stamp)
        if i % 10 == 0:
            recorder.write(topics.DEPTH_IMAGE, depth, stamp + 2000, stamp)
        now = recorder.stats().messages_in_closed_chunks
        if now != closed:
            closed = now
            print(closed, flush=True)
""")


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_sigkill_during_recording_then_recover_keeps_every_closed_chunk(tmp_path):
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)], cwd=REPO, stdout=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(REPO)})
    reported = 0
    deadline = time.monotonic() + 60
    try:
        while reported < 2000 and time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            reported = int(line)
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=10)
    assert reported >= 2000, f"child reported only {reported} messages in closed chunks"
    source = tmp_path / "crash" / "crash_0.mcap"
    assert not has_summary(source)
    digest, size = sha256(source), source.stat().st_size

    report = recover(tmp_path / "crash")

    assert sha256(source) == digest and source.stat().st_size == size  # the original is untouched
    (item,) = report.files
    assert item.output == tmp_path / "crash" / "crash_0.recovered.mcap"
    # Everything the child saw handed to the OS survives a SIGKILL: no loss beyond the open chunk.
    assert item.message_count >= reported
    assert item.truncated_tail_bytes < 64_000 + 20_000  # at most one chunk plus its last message
    with open(item.output, "rb") as stream:
        reader = make_reader(stream)
        imu = [(m.sequence, m.log_time) for _, c, m in reader.iter_messages() if c.topic == "/imu/data"]
    # what is kept is exactly the first messages written, in order, with nothing missing
    assert [s for s, _ in imu] == list(range(len(imu)))
    # a prefix of the write order (IMU i, then depth if i % 10 == 0) may end between the two
    depth = item.messages_per_topic["/camera/aligned_depth_to_color/image_raw"]
    assert item.messages_per_topic["/imu/data"] == len(imu) and depth in ((len(imu) - 1) // 10, (len(imu) - 1) // 10 + 1)
    assert item.start_ns == imu[0][1] and item.end_ns in (imu[-1][1], imu[-1][1] + 1000)
    with AnyReader([tmp_path / "crash"]) as bag:
        assert {c.topic: c.msgcount for c in bag.connections} == item.messages_per_topic
        assert sum(1 for _ in bag.messages()) == item.message_count
    metadata = yaml.safe_load((tmp_path / "crash" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["relative_file_paths"] == ["crash_0.recovered.mcap"]


@pytest.fixture
def complete_file(tmp_path):
    record_capture(tmp_path / "src", CapturePlan(seconds=0.6), chunk_size_bytes=30_000)
    return tmp_path / "src" / "cap" / "cap_0.mcap"


def test_truncation_at_any_offset_keeps_exactly_the_complete_chunks(tmp_path, complete_file):
    data = complete_file.read_bytes()
    with open(complete_file, "rb") as stream:
        summary = make_reader(stream).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 4
    per_chunk = []
    for chunk in chunks:
        with open(complete_file, "rb") as stream:
            stream.seek(chunk.chunk_start_offset + 9)  # past the record's opcode and length
            records = breakup_chunk(Chunk.read(ReadDataStream(stream)))
        per_chunk.append(sum(1 for r in records if isinstance(r, Message)))
    assert sum(per_chunk) == summary.statistics.message_count
    cuts = [chunks[1].chunk_start_offset + 5, chunks[2].chunk_start_offset + chunks[2].chunk_length,
            chunks[2].chunk_start_offset + chunks[2].chunk_length - 1, chunks[-1].chunk_start_offset - 3, len(data) - 1, 40]
    for n, cut in enumerate(cuts):
        crashed = tmp_path / f"cut{n}" / "cap_0.mcap"
        crashed.parent.mkdir()
        crashed.write_bytes(data[:cut])
        (item,) = recover(crashed).files
        expected = sum(k for c, k in zip(chunks, per_chunk) if c.chunk_start_offset + c.chunk_length <= cut)
        assert item.message_count == expected, (n, cut)
        assert 0 <= item.truncated_tail_bytes <= cut
        with open(item.output, "rb") as stream:
            assert sum(1 for _ in make_reader(stream).iter_messages()) == expected


def test_a_corrupted_chunk_is_skipped_and_recovery_goes_on_to_the_cut_off_tail(tmp_path, complete_file):
    with open(complete_file, "rb") as stream:
        chunks = sorted(make_reader(stream).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = bytearray(complete_file.read_bytes()[: chunks[-1].chunk_start_offset + 100])  # cut inside the last chunk
    data[chunks[2].chunk_start_offset + chunks[2].chunk_length - 50] ^= 0xFF  # inside chunk 2's payload
    crashed = tmp_path / "bad" / "cap_0.mcap"
    crashed.parent.mkdir()
    crashed.write_bytes(bytes(data))
    (item,) = recover(crashed).files
    assert len(item.chunks_skipped) == 1 and "CRC" in item.chunks_skipped[0]
    assert item.chunks_kept == len(chunks) - 2  # all but the damaged one and the cut-off last one
    assert item.truncated_tail_bytes == 100


def test_a_complete_file_is_left_alone(complete_file):
    (item,) = recover(complete_file).files
    assert item.already_complete and item.output is None
    assert not complete_file.with_name("cap_0.recovered.mcap").exists()


def test_capture_directory_lists_complete_files_and_the_recovered_last_one(tmp_path):
    _, plan = record_capture(tmp_path, split_size_bytes=300_000, chunk_size_bytes=40_000)
    capture = tmp_path / "cap"
    files = sorted(capture.glob("cap_*.mcap"))
    assert len(files) >= 3
    last = files[-1]
    with open(last, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    cut = max(c.chunk_start_offset for c in chunks) + 100  # crash inside the last chunk
    last.write_bytes(last.read_bytes()[:cut])
    report = recover(capture)
    assert [f.already_complete for f in report.files] == [True] * (len(files) - 1) + [False]
    metadata = yaml.safe_load(report.metadata_path.read_text())["rosbag2_bagfile_information"]
    assert metadata["relative_file_paths"] == [f.name for f in files[:-1]] + [last.name.replace(".mcap", ".recovered.mcap")]
    with AnyReader([capture]) as bag:
        total = sum(1 for _ in bag.messages())
    assert total == metadata["message_count"] == sum(f.message_count for f in report.files)
    assert 0 < sum(plan.counts.values()) - total  # the lost last chunk


def test_bad_paths_raise(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such"):
        recover(tmp_path / "missing.mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no .mcap"):
        recover(tmp_path / "empty")


def test_recover_skips_a_damaged_chunk_and_keeps_every_chunk_after_it(tmp_path):
    """Issue 14 (7): on a file without a footer, recover stopped at the first bad chunk and dropped
    everything after it (80% of the intact data), exit 0."""
    from tests.test_ingest_capture import _flip_bytes_in_a_middle_chunk

    recorder, plan = record_capture(tmp_path, chunk_size_bytes=64 * 1024)
    (file,) = sorted(recorder.capture_dir.glob("*.mcap"))
    with open(file, "rb") as stream:
        summary = make_reader(stream).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    total = sum(summary.statistics.channel_message_counts.values())
    n_chunks, start_ns, end_ns = _flip_bytes_in_a_middle_chunk(file)
    data = file.read_bytes()
    cut = chunks[-1].chunk_start_offset + chunks[-1].chunk_length  # no footer, no summary: a crash after the last chunk
    file.write_bytes(data[:cut])
    report = recover(file)
    (item,) = report.files
    assert item.chunks_kept == n_chunks - 1 and len(item.chunks_skipped) == 1
    assert f"{start_ns}..{end_ns}" in item.chunks_skipped[0]
    kept_times = []
    with open(item.output, "rb") as stream:
        for _, _, message in make_reader(stream).iter_messages():
            kept_times.append(message.log_time)
    assert max(kept_times) > end_ns  # the chunks after the damaged one are kept
    assert not any(start_ns < t < end_ns for t in kept_times)  # none of the damaged chunk's messages
    assert 0 < len(kept_times) < total


def _cut_inside_the_last_chunk(file: Path) -> None:
    with open(file, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    file.write_bytes(file.read_bytes()[: max(c.chunk_start_offset for c in chunks) + 100])


PAUSE = {"start_ns": T0_NS + 500_000_000, "end_ns": None, "free_bytes": 1000, "skipped": {"/camera/color/image_raw/compressed": 7}}


def _with_a_pause(capture: Path) -> None:
    """What the recorder writes into metadata.yaml when images were paused for low disk."""
    path = capture / "metadata.yaml"
    metadata = yaml.safe_load(path.read_text())
    metadata["rosbag2_bagfile_information"]["custom_data"] = {"rag3dsg.image_pauses": json.dumps([PAUSE])}
    path.write_text(yaml.safe_dump(metadata, sort_keys=False))


def test_recover_out_writes_a_complete_capture_elsewhere_and_leaves_the_source_as_it_was(tmp_path):
    _, plan = record_capture(tmp_path / "src", split_size_bytes=300_000, chunk_size_bytes=40_000)
    capture = tmp_path / "src" / "cap"
    files = sorted(capture.glob("cap_*.mcap"))
    assert len(files) >= 3
    _cut_inside_the_last_chunk(files[-1])
    _with_a_pause(capture)
    (capture / "agent_config.yaml").write_text("robot: scout\n")
    before = {p.name: sha256(p) for p in capture.iterdir()}

    assert edge_agent(["recover", str(capture), "--out", str(tmp_path / "elsewhere")]) == 0

    assert {p.name: sha256(p) for p in capture.iterdir()} == before  # nothing added or changed beside the source
    out = tmp_path / "elsewhere" / "cap"
    recovered = files[-1].name.replace(".mcap", ".recovered.mcap")
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f.name for f in files[:-1]] + [recovered, "metadata.yaml", "agent_config.yaml"])
    assert all(sha256(out / f.name) == before[f.name] for f in files[:-1])  # complete files copied as they are
    metadata = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["relative_file_paths"] == [f.name for f in files[:-1]] + [recovered]
    with AnyReader([out]) as bag:
        total = sum(1 for _ in bag.messages())
    assert total == metadata["message_count"] and 0 < sum(plan.counts.values()) - total
    (pause,) = capture_info(out).image_pauses  # the recorder's pause travels with the capture
    assert pause.to_dict() == PAUSE


def test_recover_beside_the_source_keeps_the_pauses_in_metadata(tmp_path):
    record_capture(tmp_path, CapturePlan(seconds=0.6), chunk_size_bytes=30_000)
    _cut_inside_the_last_chunk(tmp_path / "cap" / "cap_0.mcap")
    _with_a_pause(tmp_path / "cap")
    recover(tmp_path / "cap")
    (pause,) = capture_info(tmp_path / "cap").image_pauses
    assert pause.to_dict() == PAUSE


def test_recover_on_a_full_disk_removes_its_partial_output_says_why_and_out_writes_elsewhere(tmp_path, tmpfs, capsys):
    """Issue 14 (8): on the full disk recover left a 0-byte .tmp (and a traceback)."""
    disk = tmpfs(6)
    _, plan = record_capture(disk, CapturePlan(seconds=2.0), chunk_size_bytes=64 * 1024, min_free_disk_bytes=0,
                             resume_free_disk_bytes=0, hard_floor_free_disk_bytes=0)
    crashed = disk / "cap" / "cap_0.mcap"
    _cut_inside_the_last_chunk(crashed)
    digest, listing = sha256(crashed), sorted(p.name for p in (disk / "cap").iterdir())
    fill(disk, leave_free_bytes=200_000)  # the file is about 1.5 MB

    assert edge_agent(["recover", str(crashed)]) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and ".tmp was removed" in err and "--out DIR" in err
    assert sorted(p.name for p in (disk / "cap").iterdir()) == listing and sha256(crashed) == digest

    assert edge_agent(["recover", str(crashed), "--out", str(tmp_path / "elsewhere")]) == 0
    output = tmp_path / "elsewhere" / "cap_0.recovered.mcap"
    with open(output, "rb") as stream:
        kept = make_reader(stream).get_summary().statistics.message_count
    assert 0 < sum(plan.counts.values()) - kept < 300  # all but the cut-off last chunk
    assert sorted(p.name for p in (disk / "cap").iterdir()) == listing


def test_recover_streams_its_memory_does_not_grow_with_the_file(tmp_path):
    """Issue 14 (8): recover held the whole file in memory (308 MB for 230 MB). Recovering a 40 MB
    file must peak at a few chunks, not the file (tracemalloc counts every Python allocation)."""
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name="big", chunk_size_bytes=1024 * 1024,
                                           min_free_disk_bytes=0, resume_free_disk_bytes=0))
    payload = bytes(range(256)) * 2048  # 512 kB
    for i in range(80):
        recorder.write(topics.DEPTH_IMAGE, payload, T0_NS + i * 33_000_000, T0_NS + i * 33_000_000)
    recorder.close()
    file = tmp_path / "big" / "big_0.mcap"
    size = file.stat().st_size
    with open(file, "r+b") as stream:
        stream.truncate(size - 100)  # the footer and a part of the summary are gone; every chunk is whole
    assert not has_summary(file) and size > 40 * 10**6
    tracemalloc.start()
    try:
        (item,) = recover(file).files
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert item.message_count == 80
    assert peak < size / 5, f"recover peaked at {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"


def test_a_pause_written_before_a_crash_survives_recover(tmp_path):
    """The recorder writes metadata.yaml when a pause starts and at every sync while it lasts, so a SIGKILL
    loses neither the pause nor its counts (beyond the last sync)."""
    free = shutil.disk_usage(tmp_path).free
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path / "live", capture_name="cap", chunk_size_bytes=30_000,
                                           min_free_disk_bytes=free * 2, resume_free_disk_bytes=free * 2,
                                           hard_floor_free_disk_bytes=0))
    for log_time, topic, cdr, stamp in planned_messages(CapturePlan(seconds=0.6)):
        recorder.write(topic, cdr, log_time, stamp)
    recorder.sync()
    crashed = tmp_path / "crashed"
    shutil.copytree(tmp_path / "live" / "cap", crashed)  # what a SIGKILL now leaves on disk
    recorder.close()
    with pytest.raises(ValueError, match="recover"):  # metadata.yaml lists the unfinished file: info says so
        capture_info(crashed)
    recover(crashed)
    (pause,) = capture_info(crashed).image_pauses
    assert pause.to_dict() == recorder.stats().image_pauses[0].to_dict()


def test_a_finished_file_with_a_damaged_chunk_is_rewritten_without_it_not_copied_as_complete(tmp_path, capsys):
    """A file with its footer used to count as complete: recover copied the bad chunk along and
    counted its messages from the summary's statistics."""
    from tests.test_ingest_capture import _flip_bytes_in_a_middle_chunk

    def count_messages(path: Path) -> int:
        return sum(1 for _ in make_reader(open(path, "rb")).iter_messages(log_time_order=False))

    recorder, plan = record_capture(tmp_path / "robot", chunk_size_bytes=64 * 1024)
    (file,) = sorted(recorder.capture_dir.glob("*.mcap"))
    intact = count_messages(file)
    _flip_bytes_in_a_middle_chunk(file)
    assert edge_agent(["recover", str(recorder.capture_dir), "--out", str(tmp_path / "copy")]) == 0
    printed = capsys.readouterr().out
    assert "skipped a damaged chunk" in printed and "complete, copied" not in printed and "unfinished tail" not in printed
    (recovered,) = sorted((tmp_path / "copy" / recorder.capture_dir.name).glob("*.mcap"))
    kept = count_messages(recovered)
    assert 0 < kept < intact and f"kept {kept} messages" in printed

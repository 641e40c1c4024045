"""Reading an MCAP file chunk by chunk (shared/capture/reader.py) when a length field is damaged.

Found by the fuzz benchmark (`python -m benchmarks.fuzz --target mcap`, BENCHMARKS.md): a length
field inside a chunk or an index record, set to an extreme by one damaged byte, made the reader
ask for that many bytes (MemoryError, OverflowError) or read past its record (struct.error), and
that escaped `rag3dsg build` and `edge-agent info` as a traceback and lost every chunk after it.
"""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader

from backend.ingest.capture_reader import CaptureReadStats, read_posed_frames
from shared.capture.reader import DamagedMcapError, iter_checked_messages
from tests.mcap_util import record_capture

_MESSAGE_INDEX = 0x07


def _capture(tmp_path: Path) -> tuple[Path, Path]:
    recorder, _ = record_capture(tmp_path, chunk_size_bytes=64 * 1024)
    (file,) = sorted(recorder.capture_dir.glob("*.mcap"))
    return recorder.capture_dir, file


def _read(file: Path) -> tuple[list[tuple[str, int]], list]:
    bad: list = []
    with open(file, "rb") as stream:
        messages = [(channel.topic, message.log_time) for _, channel, message in iter_checked_messages(stream, file, bad.append)]
    return messages, bad


def _middle_chunk(file: Path):
    with open(file, "rb") as stream:
        chunks = sorted(make_reader(stream).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3, len(chunks)
    return chunks[len(chunks) // 2]


@pytest.mark.parametrize("value", [2**62, 2**63, 2**64 - 1])
def test_a_damaged_data_length_inside_a_chunk_costs_at_most_that_chunk(tmp_path, value):
    capture, file = _capture(tmp_path)
    intact, _ = _read(file)
    chunk = _middle_chunk(file)
    original = file.read_bytes()
    data = bytearray(original)
    # Chunk record: opcode, record length, start, end, uncompressed size, CRC, "" (no compression), data length.
    struct.pack_into("<Q", data, chunk.chunk_start_offset + 9 + 32, value)
    file.write_bytes(bytes(data))
    # The records are intact and their CRC says so: nothing is lost.
    messages, bad = _read(file)
    assert messages == intact and not bad

    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # and one byte of its records
    file.write_bytes(bytes(data))
    messages, bad = _read(file)
    assert len(bad) == 1 and (bad[0].start_ns, bad[0].end_ns) == (chunk.message_start_time, chunk.message_end_time)
    inside = [m for m in intact if chunk.message_start_time <= m[1] <= chunk.message_end_time]
    assert inside and messages == [m for m in intact if m not in inside]
    # The build reads the capture through McapSource: it finishes and names the chunk.
    stats = CaptureReadStats()
    assert list(read_posed_frames(capture, stats=stats))
    assert len(stats.bad_chunks) == 1 and f"{chunk.message_start_time}..{chunk.message_end_time}" in stats.bad_chunks[0]


def test_a_damaged_message_index_loses_no_message(tmp_path):
    """Indexes are not needed to read the messages; one of them damaged ended the read."""
    _, file = _capture(tmp_path)
    intact, _ = _read(file)
    chunk = _middle_chunk(file)
    data = bytearray(file.read_bytes())
    index_offset = chunk.chunk_start_offset + chunk.chunk_length  # the chunk's message indexes follow it
    assert data[index_offset] == _MESSAGE_INDEX
    struct.pack_into("<I", data, index_offset + 9 + 2, 0xFFFFFFFF)  # its array's byte length
    file.write_bytes(bytes(data))
    messages, bad = _read(file)
    assert messages == intact and not bad


def test_a_record_length_past_the_end_of_the_file_is_a_value_error_naming_the_file(tmp_path):
    capture, file = _capture(tmp_path)
    chunk = _middle_chunk(file)
    data = bytearray(file.read_bytes())
    struct.pack_into("<Q", data, chunk.chunk_start_offset + 1, 2**63)  # the chunk record's own length
    file.write_bytes(bytes(data))
    with pytest.raises(DamagedMcapError, match=str(file)):
        _read(file)
    assert issubclass(DamagedMcapError, ValueError)  # a one-line error on the command line, not a traceback
    with pytest.raises(ValueError, match=str(file)):
        list(read_posed_frames(capture))

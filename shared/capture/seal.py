"""Finish an MCAP file in place after its writer failed (the disk filled in the middle of a chunk).

The recorder knows the last offset at which everything before it reached the operating system
in whole records (the end of a chunk and its message indexes). `seal_in_place` cuts the file
back to that offset, which also gives back the blocks of the half-written chunk, and appends
what `Writer.finish()` would have: a DataEnd record, the summary (schemas, channels,
statistics, one chunk index per chunk) with its offsets, the footer and the closing magic.
The chunk indexes and per-channel counts come from a scan of the record headers and message
indexes already on disk, so nothing is decompressed and memory does not grow with the file; the
schemas and channels come from the recorder (in its files they live inside the chunks). If even
that does not fit, the file is cut back to the offset again and stays readable by `recover`.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import BinaryIO, Sequence

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, DataEnd, Footer, Schema, Statistics, SummaryOffset

from shared.capture.layout import MCAP_MAGIC



def seal_in_place(path: Path, end: int, schemas: Sequence[Schema], channels: Sequence[Channel]) -> Statistics:
    """Truncate `path` to `end` (a record boundary) and append a summary and footer; returns its statistics.

    Raises OSError (the file is left cut at `end`) when the summary cannot be written, and
    ValueError when the bytes before `end` are not whole MCAP records."""
    with open(path, "rb") as stream:
        chunk_indexes, counts = _scan(stream, end)
    statistics = Statistics(
        message_count=sum(counts.values()), schema_count=len(schemas), channel_count=len(channels),
        attachment_count=0, metadata_count=0, chunk_count=len(chunk_indexes),
        message_start_time=min((c.message_start_time for c in chunk_indexes), default=0),
        message_end_time=max((c.message_end_time for c in chunk_indexes), default=0),
        channel_message_counts={c.id: counts.get(c.id, 0) for c in channels})
    tail = _summary_and_footer(end, schemas, channels, statistics, chunk_indexes)
    descriptor = os.open(path, os.O_RDWR)
    try:
        os.ftruncate(descriptor, end)
        try:
            view = memoryview(tail)
            position = end
            while view:
                written = os.pwrite(descriptor, view, position)
                view, position = view[written:], position + written
            os.fsync(descriptor)
        except OSError:
            os.ftruncate(descriptor, end)  # leave whole records only, as before the attempt
            raise
    finally:
        os.close(descriptor)
    return statistics


def _scan(stream: BinaryIO, end: int) -> tuple[list[ChunkIndex], dict[int, int]]:
    """Chunk indexes and messages per channel id of the records in [0, end), from headers and message indexes."""
    if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise ValueError(f"{getattr(stream, 'name', 'the file')} does not start with the MCAP magic")
    chunks: list[ChunkIndex] = []
    counts: dict[int, int] = {}
    position = 8
    while position < end:
        stream.seek(position)
        prefix = stream.read(9)
        if len(prefix) < 9:
            raise ValueError(f"record header cut off at byte {position} (before the end offset {end})")
        opcode, length = struct.unpack("<BQ", prefix)
        record_end = position + 9 + length
        if record_end > end:
            raise ValueError(f"the record at byte {position} runs past the end offset {end}")
        if opcode == Opcode.CHUNK:
            start_time, end_time, uncompressed_size, _crc, name_length = struct.unpack("<QQQII", stream.read(32))
            compression = stream.read(name_length).decode()
            (compressed_size,) = struct.unpack("<Q", stream.read(8))
            chunks.append(ChunkIndex(
                message_start_time=start_time, message_end_time=end_time, chunk_start_offset=position,
                chunk_length=9 + length, message_index_offsets={}, message_index_length=0, compression=compression,
                compressed_size=compressed_size, uncompressed_size=uncompressed_size))
        elif opcode == Opcode.MESSAGE_INDEX and chunks:
            channel_id, entries_length = struct.unpack("<HI", stream.read(6))
            counts[channel_id] = counts.get(channel_id, 0) + entries_length // 16
            chunks[-1].message_index_offsets[channel_id] = position
            chunks[-1].message_index_length += 9 + length
        position = record_end
    return chunks, counts


def _summary_and_footer(summary_start: int, schemas: Sequence[Schema], channels: Sequence[Channel],
                        statistics: Statistics, chunk_indexes: Sequence[ChunkIndex]) -> bytes:
    """DataEnd, summary, summary offsets, footer and magic, laid out as mcap's Writer.finish() does."""
    data_end = RecordBuilder()
    DataEnd(0).write(data_end)  # 0: no data-section CRC (the chunks carry their own)
    head = data_end.end()
    summary_start += len(head)
    builder = RecordBuilder()
    offsets: list[SummaryOffset] = []
    groups = ((Opcode.SCHEMA, schemas), (Opcode.CHANNEL, channels), (Opcode.STATISTICS, [statistics]),
              (Opcode.CHUNK_INDEX, chunk_indexes))
    for opcode, records in groups:
        if not records:
            continue
        group_start = builder.count
        for record in records:
            record.write(builder)
        offsets.append(SummaryOffset(opcode, summary_start + group_start, builder.count - group_start))
    summary_offset_start = summary_start + builder.count
    for offset in offsets:
        offset.write(builder)
    summary = builder.end()
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), zlib.crc32(summary))
    footer = RecordBuilder()
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(footer)
    return head + summary + footer.end() + MCAP_MAGIC

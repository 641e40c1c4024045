"""Reading an MCAP file's messages with every chunk's CRC checked, skipping a damaged chunk.

The recorder writes a CRC-32 of each chunk's uncompressed records. mcap's readers do not check it
unless asked, and when asked they stop at the first bad chunk. A robot run cannot be repeated,
so a reader here checks each chunk on its own: a chunk that does not decompress, whose CRC does
not match, or whose records do not parse is skipped, reported (`BadChunk`: file, time range,
why), and reading goes on with the next chunk; its messages are never used. A file whose record
framing itself is damaged (a chunk's length field) cannot be resynchronised: that raises.

Used by the backend's capture reader and by `edge-agent info` (no third-party code beyond mcap).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable, Iterator, Optional

from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk


@dataclass(frozen=True)
class BadChunk:
    """A chunk whose messages were left out."""

    file: str
    start_ns: int
    """Log time of its first message, ns."""
    end_ns: int
    """Log time of its last message, ns."""
    reason: str

    def describe(self) -> str:
        return f"{self.file}: a damaged chunk (log time {self.start_ns}..{self.end_ns} ns) was skipped: {self.reason}"


def iter_checked_messages(stream: BinaryIO, file: str | Path,
                          on_bad_chunk: Optional[Callable[[BadChunk], None]] = None
                          ) -> Iterator[tuple[Optional[Schema], Channel, Message]]:
    """(schema, channel, message) in file order, every chunk CRC-checked (see the module docs);
    `on_bad_chunk` hears of each chunk skipped."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}

    def records_of(record) -> list:
        if not isinstance(record, Chunk):
            return [record]
        try:
            return breakup_chunk(record, validate_crc=True)
        except Exception as exc:  # bad CRC, undecompressible or unparsable records: this chunk only
            if on_bad_chunk is not None:
                on_bad_chunk(BadChunk(str(file), int(record.message_start_time), int(record.message_end_time),
                                      f"{type(exc).__name__}: {exc}"))
            return []

    for outer in StreamReader(stream, skip_magic=False, emit_chunks=True).records:
        for record in records_of(outer):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is not None:
                    yield schemas.get(channel.schema_id), channel, record

"""Reading a capture's MCAP files: whether one was finished (`has_summary`), and its messages with
every chunk's CRC checked, skipping a damaged chunk.

The recorder writes a CRC-32 of each chunk's uncompressed records. mcap's readers do not check it
unless asked, and when asked they stop at the first bad chunk. A robot run cannot be repeated,
so a reader here checks each chunk on its own: a chunk that does not decompress, whose CRC does
not match, or whose own fields or records do not parse is skipped, reported (`BadChunk`: file,
time range, why), and reading goes on with the next chunk; its messages are never used.

The file is walked record by record from each top-level record's length, and a record is parsed
only from its own bytes, so a damaged length field inside a record (a chunk's data length set to
2^63 by one bad byte) costs at most that record (the chunk CRC decides), never an allocation of
that size or the records after it. Records that hold no message (indexes, statistics, attachments, the summary) are not parsed.
A top-level record whose length reaches past the end of the file cannot be stepped over: that
raises DamagedMcapError, a ValueError naming the file and the offset.

Used by the backend's capture reader (backend/ingest/sources.py) and by `edge-agent info`
(shared/capture/info.py); no third-party code beyond mcap.
"""

from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, replace
from pathlib import Path
from typing import BinaryIO, Callable, Iterator, Optional

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from shared.capture.layout import MCAP_MAGIC

_RECORD_HEADER = struct.Struct("<BQ")
_CHUNK_TIMES = struct.Struct("<QQ")
_MESSAGE_INDEX_HEAD = struct.Struct("<HI")
"""A message index's channel id and the byte length of its (log time, offset) pairs."""
_CHUNK_HEAD = struct.Struct("<QQQII")
"""Message start and end time, uncompressed size, CRC, length of the compression name."""
_PARSERS = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read}


def has_summary(path: Path) -> bool:
    """True when the file ends in a valid footer and closing magic (it was finished)."""
    try:
        with open(path, "rb") as stream:
            make_reader(stream).get_summary()
            stream.seek(-len(MCAP_MAGIC), os.SEEK_END)
            return stream.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except Exception:  # any parse failure means "not a finished file"
        return False


def is_intact(path: Path) -> bool:
    """True when the file was finished (`has_summary`) and every chunk's CRC holds: reads it all."""
    if not has_summary(path):
        return False
    bad: list[BadChunk] = []
    try:
        with open(path, "rb") as stream:
            for _ in iter_checked_messages(stream, path, bad.append):
                pass
    except DamagedMcapError:
        return False
    return not bad


class DamagedMcapError(ValueError):
    """An MCAP file whose record framing is damaged (the magic, or a record's length past the end of
    the file): the records after that point cannot be found."""


@dataclass(frozen=True)
class BadChunk:
    """A chunk whose messages were left out."""

    file: str
    start_ns: int
    """Log time of its first message, ns."""
    end_ns: int
    """Log time of its last message, ns."""
    reason: str
    offset: int = -1
    """Byte offset of the chunk record in the file (-1: a record outside any chunk)."""
    topics: tuple[tuple[str, int], ...] = ()
    """(topic, messages) the chunk held, from the message indexes the writer puts after it (empty
    when the file has none); a channel first declared in the damaged chunk is named 'channel N'."""

    @property
    def messages(self) -> int:
        """Messages lost with the chunk, as far as its indexes tell (0 when unknown)."""
        return sum(n for _, n in self.topics)

    def describe(self) -> str:
        held = (" holding " + ", ".join(f"{n} {topic}" for topic, n in self.topics)) if self.topics else ""
        where = f" at byte {self.offset}" if self.offset >= 0 else ""
        return (f"{self.file}: a damaged chunk{where} (log time {self.start_ns}..{self.end_ns} ns){held} was skipped: "
                f"{self.reason}")


def _chunk(body: bytes) -> Chunk:
    """A chunk record from its bytes. Its data is what its data length says, within the record: a
    damaged data length never asks for more, and the CRC then says whether the records are intact."""
    start_ns, end_ns, uncompressed_size, crc, name_length = _CHUNK_HEAD.unpack_from(body)
    at = _CHUNK_HEAD.size
    compression = str(body[at:at + name_length], "utf-8")
    (data_length,) = struct.unpack_from("<Q", body, at + name_length)
    at += name_length + 8
    return Chunk(message_start_time=start_ns, message_end_time=end_ns, uncompressed_size=uncompressed_size,
                 uncompressed_crc=crc, compression=compression, data=body[at:at + data_length])


def iter_checked_messages(stream: BinaryIO, file: str | Path,
                          on_bad_chunk: Optional[Callable[[BadChunk], None]] = None
                          ) -> Iterator[tuple[Optional[Schema], Channel, Message]]:
    """(schema, channel, message) in file order, every chunk CRC-checked (see the module docs);
    `on_bad_chunk` hears of each chunk skipped. Reads from the stream's position to its end."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    start = stream.tell()
    size = stream.seek(0, os.SEEK_END)
    stream.seek(start)

    pending: list[BadChunk] = []  # a bad chunk waits for the message indexes after it, which name its topics
    indexed: dict[str, int] = {}

    def skipped(body: bytes, what: str, exc: BaseException, offset: int = -1) -> None:
        times = _CHUNK_TIMES.unpack_from(body) if len(body) >= _CHUNK_TIMES.size else (0, 0)
        report()
        pending.append(BadChunk(str(file), int(times[0]), int(times[1]), f"{what}{type(exc).__name__}: {exc}", offset))

    def report() -> None:
        if pending and on_bad_chunk is not None:
            on_bad_chunk(replace(pending[0], topics=tuple(sorted(indexed.items()))))
        pending.clear()
        indexed.clear()

    def count_index(body: bytes) -> None:
        if len(body) < _MESSAGE_INDEX_HEAD.size:
            return
        channel_id, length = _MESSAGE_INDEX_HEAD.unpack_from(body)
        channel = channels.get(channel_id)
        name = channel.topic if channel is not None else f"channel {channel_id}"
        indexed[name] = indexed.get(name, 0) + min(length, len(body) - _MESSAGE_INDEX_HEAD.size) // 16

    def records_of(opcode: int, body: bytes, offset: int) -> list:
        if opcode == Opcode.CHUNK:
            try:
                chunk = _chunk(body)
            except Exception as exc:  # the chunk's own fields are cut short or not UTF-8
                skipped(body, "its header does not parse: ", exc, offset)
                return []
            try:
                return breakup_chunk(chunk, validate_crc=True)
            except Exception as exc:  # bad CRC, undecompressible or unparsable records: this chunk only
                skipped(body, "", exc, offset)
                return []
        try:
            if opcode == Opcode.MESSAGE:
                return [Message.read(ReadDataStream(io.BytesIO(body)), len(body))]
            return [_PARSERS[opcode](ReadDataStream(io.BytesIO(body)))]
        except Exception as exc:  # a message, schema or channel outside any chunk, damaged
            skipped(b"", f"a damaged {Opcode(opcode).name.lower()} record outside any chunk: ", exc)
            return []

    if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise DamagedMcapError(f"{file} does not start with the MCAP magic bytes")
    while True:
        offset = stream.tell()
        header = stream.read(_RECORD_HEADER.size)
        if len(header) < _RECORD_HEADER.size:
            report()
            raise DamagedMcapError(f"{file} ends at byte {offset} without the MCAP footer")
        opcode, length = _RECORD_HEADER.unpack(header)
        if length > size - offset - _RECORD_HEADER.size:
            report()
            raise DamagedMcapError(f"{file}: the record at byte {offset} (opcode 0x{opcode:02x}) claims {length} bytes, "
                                   f"more than the {size - offset - _RECORD_HEADER.size} left in the file; the rest "
                                   "of the file cannot be read")
        if opcode == Opcode.MESSAGE_INDEX and pending:
            count_index(stream.read(length))
            continue
        report()
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):  # the summary holds no message
            return
        if opcode not in (Opcode.CHUNK, Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
            stream.seek(length, os.SEEK_CUR)  # indexes, attachments, metadata: not needed for the messages
            continue
        for record in records_of(opcode, stream.read(length), offset):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is not None:
                    yield schemas.get(channel.schema_id), channel, record

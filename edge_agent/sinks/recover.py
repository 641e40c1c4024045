"""Recover MCAP files left by a crash (no footer or summary), as `edge-agent recover` does.

A recorder killed by SIGKILL or a power cut leaves a file that ends somewhere inside a chunk
(or inside the record after it) and has no summary, so most readers refuse it. `recover` reads
its records in order with the mcap library's StreamReader, keeps every message of every
complete chunk whose CRC checks (and messages written outside chunks), skips a complete chunk
whose CRC fails or that does not decompress (MCAP records are length-prefixed, so the next one
is found; the skipped ones are reported), stops at the first record that is incomplete or
unreadable, and writes what it kept as a new, complete MCAP
beside the original (`X.recovered.mcap`; the original is never modified or deleted). In a
capture directory it then rebuilds metadata.yaml so rosbags and `ros2 bag play` open the
capture with the recovered file in place of the damaged one.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from edge_agent.sinks.rosbag2_metadata import METADATA_FILE, FileRecord, TopicRecord, write_capture_metadata

log = logging.getLogger(__name__)

RECOVERED_SUFFIX = ".recovered.mcap"
_WRITER_COMPRESSION = {"": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
_FILE_INDEX = re.compile(r"_(\d+)(?:\.recovered)?\.mcap$")


@dataclass
class FileRecovery:
    """What recovering one .mcap file kept and dropped."""

    source: Path
    """The file that was read (left untouched)."""
    output: Path | None
    """The recovered file written beside it; None when the source was already complete."""
    already_complete: bool = False
    """True when the source has its footer: nothing to recover, it is used as it is."""
    messages_per_topic: dict[str, int] = field(default_factory=dict)
    """Messages kept per topic."""
    chunks_kept: int = 0
    """Complete chunks whose messages were kept."""
    chunks_skipped: list[str] = field(default_factory=list)
    """Complete chunks left out because their CRC failed or they did not decompress (log-time range, why)."""
    truncated_tail_bytes: int = 0
    """Bytes of the source after the last complete record (what was lost)."""
    stop_reason: str = ""
    """Why reading stopped before a footer ('' when the file was complete)."""
    start_ns: int = 0
    """Earliest log time kept (0 when nothing was kept)."""
    end_ns: int = 0
    """Latest log time kept."""

    @property
    def message_count(self) -> int:
        return sum(self.messages_per_topic.values())


@dataclass
class RecoveryReport:
    """Result of `recover` on a file or a capture directory."""

    files: list[FileRecovery] = field(default_factory=list)
    """One entry per .mcap file looked at, in capture order."""
    metadata_path: Path | None = None
    """The rewritten metadata.yaml, or None when the file is not part of a capture directory."""

    @property
    def messages_per_topic(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for item in self.files:
            for topic, count in item.messages_per_topic.items():
                total[topic] = total.get(topic, 0) + count
        return total


def recover(path: Path | str, output: Path | str | None = None) -> RecoveryReport:
    """Recover a crashed .mcap file, or every file of a capture directory that lacks its summary.

    `output` (files only) overrides the default '<stem>.recovered.mcap' beside the source.
    """
    path = Path(path)
    if path.is_dir():
        if output is not None:
            raise ValueError("output= applies to a single file; a capture directory's files are recovered beside them")
        sources = sorted((p for p in path.glob("*.mcap") if not p.name.endswith(RECOVERED_SUFFIX)), key=_capture_order)
        if not sources:
            raise FileNotFoundError(f"{path} holds no .mcap files")
        report = RecoveryReport([_recover_or_keep(source, None) for source in sources])
        report.metadata_path = rebuild_metadata(path, report)
        return report
    if not path.is_file():
        raise FileNotFoundError(f"no such MCAP file or capture directory: {path}")
    if path.name.endswith(RECOVERED_SUFFIX):
        raise ValueError(f"{path} is itself a recovered file; recover the original instead")
    report = RecoveryReport([_recover_or_keep(path, None if output is None else Path(output))])
    if _is_capture_member(path) and output is None:
        siblings = sorted((p for p in path.parent.glob("*.mcap")
                           if p != path and not p.name.endswith(RECOVERED_SUFFIX)), key=_capture_order)
        others = [_describe_existing(p) for p in siblings]
        report_all = RecoveryReport(sorted([*report.files, *others], key=lambda f: _capture_order(f.source)))
        report.metadata_path = rebuild_metadata(path.parent, report_all)
    return report


def has_summary(path: Path) -> bool:
    """True when the file ends in a valid footer and closing magic (it was finished)."""
    try:
        with open(path, "rb") as stream:
            make_reader(stream).get_summary()
            stream.seek(-8, os.SEEK_END)
            return stream.read(8) == b"\x89MCAP0\r\n"
    except Exception:  # any parse failure means "not a finished file"
        return False


def recover_file(source: Path, output: Path) -> FileRecovery:
    """Copy every complete, CRC-valid record's messages of `source` into a new MCAP at `output`."""
    size = source.stat().st_size
    result = FileRecovery(source=source, output=output)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    kept: list[Message] = []
    header: Header | None = None
    compression = ""
    good_end = 0
    with open(source, "rb") as stream:
        records = StreamReader(stream, emit_chunks=True, record_size_limit=size).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as error:  # EndOfFile, struct.error: the damaged or cut-off tail
                result.stop_reason = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
                break
            good_end = stream.tell()
            inner = [record]
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as error:  # CRC or decompression failure: this chunk only, read on
                    result.chunks_skipped.append(f"log time {record.message_start_time}..{record.message_end_time} ns: "
                                                 f"{type(error).__name__}")
                    log.warning("%s: skipped a damaged chunk (%s)", source, result.chunks_skipped[-1])
                    continue
            if isinstance(record, Header):
                header = record
            elif isinstance(record, Chunk):
                result.chunks_kept += 1
                compression = compression or record.compression
            elif isinstance(record, (DataEnd, Footer)):
                result.stop_reason = ""
            for item in inner:
                if isinstance(item, Schema):
                    schemas.setdefault(item.id, item)
                elif isinstance(item, Channel):
                    channels.setdefault(item.id, item)
                elif isinstance(item, Message):
                    kept.append(item)
    result.truncated_tail_bytes = size - good_end
    _write_recovered(output, header, schemas, channels, kept, compression, result)
    return result


def _write_recovered(output: Path, header: Header | None, schemas: dict[int, Schema], channels: dict[int, Channel],
                     kept: list[Message], compression: str, result: FileRecovery) -> None:
    temporary = output.with_name(output.name + ".tmp")
    with open(temporary, "wb") as stream:
        writer = Writer(stream, compression=_WRITER_COMPRESSION.get(compression, CompressionType.NONE))
        writer.start(profile=header.profile if header else "ros2",
                     library=f"{header.library if header else ''} (recovered by rag3dsg edge_agent.sinks.recover)")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for message in kept:
            channel = channels.get(message.channel_id)
            if channel is None:
                continue  # a message whose channel record was lost cannot be decoded by anyone
            if message.channel_id not in channel_ids:
                schema = schemas.get(channel.schema_id)
                if channel.schema_id and schema is None:
                    continue
                if schema is not None and channel.schema_id not in schema_ids:
                    schema_ids[channel.schema_id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                channel_ids[message.channel_id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0), dict(channel.metadata))
            writer.add_message(channel_ids[message.channel_id], log_time=message.log_time, data=message.data,
                               publish_time=message.publish_time, sequence=message.sequence)
            result.messages_per_topic[channel.topic] = result.messages_per_topic.get(channel.topic, 0) + 1
            if result.message_count == 1:
                result.start_ns = result.end_ns = message.log_time
            result.start_ns = min(result.start_ns, message.log_time)
            result.end_ns = max(result.end_ns, message.log_time)
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(temporary, output)
    log.info("recovered %d messages of %s into %s (%d bytes of damaged tail dropped: %s)",
             result.message_count, result.source, output, result.truncated_tail_bytes, result.stop_reason or "none")


def rebuild_metadata(capture_dir: Path, report: RecoveryReport) -> Path:
    """Write metadata.yaml listing each file's usable version (the recovered one where there is one)."""
    files: list[FileRecord] = []
    topics: dict[str, TopicRecord] = {}
    for item in report.files:
        usable = item.source if item.already_complete or item.output is None else item.output
        with open(usable, "rb") as stream:
            summary = make_reader(stream).get_summary()
        if summary is None or summary.statistics is None:
            raise ValueError(f"{usable} has no summary statistics; cannot list it in {METADATA_FILE}")
        stats = summary.statistics
        record = FileRecord(path=os.path.relpath(usable, capture_dir), message_count=stats.message_count,
                            start_ns=stats.message_start_time, end_ns=stats.message_end_time)
        files.append(record)
        for channel_id, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            topic = topics.setdefault(channel.topic, TopicRecord(
                channel.topic, schema.name if schema else "", channel.metadata.get("offered_qos_profiles", "")))
            topic.message_count += stats.channel_message_counts.get(channel_id, 0)
    return write_capture_metadata(capture_dir, files, list(topics.values()))


def _recover_or_keep(source: Path, output: Path | None) -> FileRecovery:
    if has_summary(source):
        log.info("%s is complete; nothing to recover", source)
        return _describe_existing(source)
    target = output or source.with_name(source.name[: -len(".mcap")] + RECOVERED_SUFFIX
                                        if source.name.endswith(".mcap") else source.name + RECOVERED_SUFFIX)
    if target.resolve() == source.resolve():
        raise ValueError(f"recovery output {target} would overwrite its source")
    return recover_file(source, target)


def _describe_existing(source: Path) -> FileRecovery:
    """A FileRecovery for a file that needs none (or whose recovery was already written)."""
    recovered = source.with_name(source.name[: -len(".mcap")] + RECOVERED_SUFFIX)
    if not has_summary(source):
        if recovered.exists() and has_summary(recovered):
            return FileRecovery(source=source, output=recovered)
        return recover_file(source, recovered)
    with open(source, "rb") as stream:
        summary = make_reader(stream).get_summary()
    result = FileRecovery(source=source, output=None, already_complete=True)
    if summary is not None and summary.statistics is not None:
        for channel_id, count in summary.statistics.channel_message_counts.items():
            topic = summary.channels[channel_id].topic
            result.messages_per_topic[topic] = result.messages_per_topic.get(topic, 0) + count
        result.start_ns, result.end_ns = summary.statistics.message_start_time, summary.statistics.message_end_time
    return result


def _capture_order(path: Path) -> tuple[int, str]:
    match = _FILE_INDEX.search(path.name)
    return (int(match.group(1)) if match else 1 << 62, path.name)


def _is_capture_member(path: Path) -> bool:
    return (path.parent / METADATA_FILE).exists() or bool(re.fullmatch(re.escape(path.parent.name) + r"_\d+\.mcap", path.name))

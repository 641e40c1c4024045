"""Recover MCAP files left by a crash (no footer or summary): `edge-agent recover` (edge_agent/cli.py).

A recorder killed by SIGKILL or a power cut leaves a file that ends somewhere inside a chunk
(or inside the record after it) and has no summary, so most readers refuse it. `recover` reads
its records in order with the mcap library's StreamReader, keeps every message of every
complete chunk whose CRC checks (and messages written outside chunks), skips a complete chunk
whose CRC fails or that does not decompress (MCAP records are length-prefixed, so the next one
is found; the skipped ones are reported), stops at the first record that is incomplete or
unreadable, and writes what it kept as a new, complete MCAP (`X.recovered.mcap`; the original
is never modified or deleted). It streams: each chunk's messages are written out before the
next chunk is read, so memory stays near a few chunks whatever the file's size (a message is
kept when its channel record came before it, as every writer puts it).

Where the output goes: beside the original by default, and in a capture directory
metadata.yaml is rebuilt so rosbags and `ros2 bag play` open the capture with the recovered
file in place of the damaged one. With `out_dir` (`--out DIR`, for a disk that is full) the
source directory is left exactly as it is: a file's recovery goes into DIR, and a capture
directory becomes DIR/<capture name>, a complete capture of its own (complete files and the
other files copied, damaged ones recovered, metadata.yaml written there). The output needs
up to the source's size of free space; a write that fails (a full disk) removes the partial
`.tmp` and raises RecoverError, never touching the source. metadata.yaml's custom_data (the
recorder's low-disk pauses) is carried over to the rebuilt metadata.yaml.
"""

from __future__ import annotations

import errno
import logging
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from shared.capture.layout import (METADATA_FILE, RECOVERED_SUFFIX, capture_order, is_capture_member, mcap_problem,
                                   not_mcap_message, recovered_name)
from shared.capture.metadata import FileRecord, TopicRecord, read_custom_data, write_capture_metadata
from shared.capture.reader import has_summary, is_intact
from shared.errors import ConfigError, InputError

log = logging.getLogger(__name__)

_WRITER_COMPRESSION = {"": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


class RecoverError(RuntimeError):
    """Writing the recovered output failed (a full disk): its partial file was removed, the source is unchanged."""


@dataclass
class FileRecovery:
    """What recovering one .mcap file kept and dropped."""

    source: Path
    """The file that was read (left untouched)."""
    output: Path | None
    """The usable file that was written (recovered, or with out_dir a complete source's copy); None: the source is used."""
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


def recover(path: Path | str, output: Path | str | None = None, out_dir: Path | str | None = None) -> RecoveryReport:
    """Recover a crashed .mcap file, or every file of a capture directory that lacks its summary.

    `output` (files only) overrides the default '<stem>.recovered.mcap' beside the source;
    `out_dir` writes everything into that folder instead and leaves the source's folder alone
    (see the module docstring). RecoverError when the output cannot be written.
    """
    path = Path(path)
    if output is not None and out_dir is not None:
        raise ConfigError("give an output file or an output folder (--out DIR), not both")
    out = None if out_dir is None else Path(out_dir)
    if path.is_dir():
        if output is not None:
            raise ConfigError("--output applies to a single file; give a capture directory --out DIR instead")
        sources = sorted((p for p in path.glob("*.mcap") if not p.name.endswith(RECOVERED_SUFFIX)), key=capture_order)
        if not sources:
            raise FileNotFoundError(f"{path} holds no .mcap files")
        for source in sources:  # before anything is written; an empty file is a capture's file cut off at once
            problem = mcap_problem(source)
            if problem and source.stat().st_size:
                raise InputError(f"{source} is not an MCAP file ({problem}); move it out of {path} and recover again")
        if out is not None:
            return _recover_capture_into(path, sources, out)
        report = RecoveryReport([_recover_or_keep(source, None) for source in sources])
        report.metadata_path = rebuild_metadata(path, report, read_custom_data(path))
        return report
    if not path.is_file():
        raise FileNotFoundError(f"no such MCAP file or capture directory: {path}")
    if path.name.endswith(RECOVERED_SUFFIX):
        raise InputError(f"{path} is itself a recovered file; recover the original instead")
    problem = mcap_problem(path)
    if problem:  # nothing is written for a file that holds no MCAP data (an empty one included)
        raise InputError(not_mcap_message(path, problem, "recover"))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        output = out / recovered_name(path)
    report = RecoveryReport([_recover_or_keep(path, None if output is None else Path(output))])
    if is_capture_member(path) and output is None:
        siblings = sorted((p for p in path.parent.glob("*.mcap")
                           if p != path and not p.name.endswith(RECOVERED_SUFFIX)), key=capture_order)
        others = [_describe_existing(p) for p in siblings]
        report_all = RecoveryReport(sorted([*report.files, *others], key=lambda f: capture_order(f.source)))
        report.metadata_path = rebuild_metadata(path.parent, report_all, read_custom_data(path.parent))
    return report


def recover_file(source: Path, output: Path) -> FileRecovery:
    """Stream every complete, CRC-valid record's messages of `source` into a new MCAP at `output`."""
    size = source.stat().st_size
    result = FileRecovery(source=source, output=output)
    with _written_atomically(source, output, size) as out:
        copier = _Copier(out, result)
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
                        result.chunks_skipped.append(f"log time {record.message_start_time}..{record.message_end_time} "
                                                     f"ns: {type(error).__name__}")
                        log.warning("%s: skipped a damaged chunk (%s)", source, result.chunks_skipped[-1])
                        continue
                    result.chunks_kept += 1
                    copier.compression = copier.compression or record.compression
                elif isinstance(record, Header):
                    copier.header = record
                elif isinstance(record, (DataEnd, Footer)):
                    result.stop_reason = ""
                    if isinstance(record, Footer):
                        good_end = size  # only the closing magic follows: a finished file has no tail to drop
                for item in inner:
                    copier.add(item)
        copier.finish()
    result.truncated_tail_bytes = size - good_end
    log.info("recovered %d messages of %s into %s (%d bytes of damaged tail dropped: %s)",
             result.message_count, result.source, output, result.truncated_tail_bytes, result.stop_reason or "none")
    return result


class _Copier:
    """Writes the messages `recover_file` keeps, one at a time, into the output MCAP."""

    def __init__(self, out: BinaryIO, result: FileRecovery) -> None:
        self.out, self.result = out, result
        self.header: Header | None = None
        self.compression = ""
        self.writer: Writer | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}

    def add(self, record: object) -> None:
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif isinstance(record, Message):
            self._message(record)

    def _message(self, message: Message) -> None:
        channel = self.channels.get(message.channel_id)
        if channel is None:
            return  # a message whose channel record was lost cannot be decoded by anyone
        writer = self._writer()
        if message.channel_id not in self.channel_ids:
            schema = self.schemas.get(channel.schema_id)
            if channel.schema_id and schema is None:
                return
            if schema is not None and channel.schema_id not in self.schema_ids:
                self.schema_ids[channel.schema_id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            self.channel_ids[message.channel_id] = writer.register_channel(
                channel.topic, channel.message_encoding, self.schema_ids.get(channel.schema_id, 0), dict(channel.metadata))
        writer.add_message(self.channel_ids[message.channel_id], log_time=message.log_time, data=message.data,
                           publish_time=message.publish_time, sequence=message.sequence)
        result = self.result
        result.messages_per_topic[channel.topic] = result.messages_per_topic.get(channel.topic, 0) + 1
        if result.message_count == 1:
            result.start_ns = result.end_ns = message.log_time
        result.start_ns = min(result.start_ns, message.log_time)
        result.end_ns = max(result.end_ns, message.log_time)

    def _writer(self) -> Writer:
        if self.writer is None:
            header = self.header
            self.writer = Writer(self.out, compression=_WRITER_COMPRESSION.get(self.compression, CompressionType.NONE))
            self.writer.start(profile=header.profile if header else "ros2",
                              library=f"{header.library if header else ''} (recovered by rag3dsg shared.capture.recover)")
        return self.writer

    def finish(self) -> None:
        self._writer().finish()


class _written_atomically:
    """`with _written_atomically(source, output, size) as out:` writes `output` through `output.tmp`, renamed into
    place only when complete; any failure removes the .tmp, and an OSError becomes a RecoverError naming it."""

    def __init__(self, source: Path, output: Path, size: int) -> None:
        self.source, self.output, self.size = source, output, size
        self.temporary = output.with_name(output.name + ".tmp")

    def __enter__(self) -> BinaryIO:
        try:
            self.stream = open(self.temporary, "wb")
        except OSError as error:
            self._fail(error)
        return self.stream

    def __exit__(self, kind, error, _traceback) -> bool:
        try:
            if error is None:
                self.stream.flush()
                os.fsync(self.stream.fileno())
        except OSError as late:
            error = late
        try:
            self.stream.close()  # after a failed write this raises too, and still closes the file
        except OSError as late:
            error = error or late
        if error is None:
            try:
                os.replace(self.temporary, self.output)
                return False
            except OSError as late:
                error = late
        self.temporary.unlink(missing_ok=True)
        if isinstance(error, OSError):
            self._fail(error)
        return False

    def _fail(self, error: OSError) -> None:
        self.temporary.unlink(missing_ok=True)
        hint = ""
        if error.errno in (errno.ENOSPC, errno.EDQUOT):
            hint = (f"; it needs up to {self.size / 1e6:.1f} MB free there: free some, or write it to another disk "
                    "with `edge-agent recover ... --out DIR`")
        raise RecoverError(f"could not write {self.output} ({error.strerror or error}); the partial "
                           f"{self.temporary.name} was removed and {self.source} is unchanged{hint}") from error


def _recover_capture_into(capture: Path, sources: list[Path], out_dir: Path) -> RecoveryReport:
    """out_dir/<capture name>: a complete copy of `capture` with its damaged files recovered (module docstring)."""
    target = out_dir / capture.name
    if target.resolve() == capture.resolve():
        raise ConfigError(f"--out {out_dir} would write the recovered capture over {capture}; choose another folder")
    if target.exists() and any(target.iterdir()):
        raise FileExistsError(f"{target} already exists and is not empty; choose another --out folder")
    target.mkdir(parents=True, exist_ok=True)
    report = RecoveryReport()
    for source in sources:
        if is_intact(source):
            copy = target / source.name
            _copy(source, copy)
            item = _describe_complete(copy)
            item.source, item.output = source, copy
            report.files.append(item)
        else:
            report.files.append(recover_file(source, target / recovered_name(source)))
    for other in sorted(capture.iterdir()):
        if other.is_file() and other.suffix not in (".mcap", ".tmp") and other.name != METADATA_FILE:
            _copy(other, target / other.name)
    report.metadata_path = rebuild_metadata(target, report, read_custom_data(capture))
    return report


def _copy(source: Path, target: Path) -> None:
    with _written_atomically(source, target, source.stat().st_size) as out, open(source, "rb") as stream:
        shutil.copyfileobj(stream, out, 1024 * 1024)


def rebuild_metadata(capture_dir: Path, report: RecoveryReport, custom_data: dict[str, str] | None = None) -> Path:
    """Write metadata.yaml listing each file's usable version (the one written where there is one),
    with `custom_data` (what the recorder kept there, e.g. its low-disk pauses)."""
    files: list[FileRecord] = []
    topics: dict[str, TopicRecord] = {}
    for item in report.files:
        usable = item.source if item.output is None else item.output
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
    try:
        return write_capture_metadata(capture_dir, files, list(topics.values()), custom_data)
    except OSError as error:  # its temporary file is removed; the previous metadata.yaml stays as it was
        raise RecoverError(f"the recovered files are written, but {capture_dir / METADATA_FILE} could not be "
                           f"({error.strerror or error}); run recover again once there is room") from error


def _recover_or_keep(source: Path, output: Path | None) -> FileRecovery:
    if is_intact(source):
        log.info("%s is complete; nothing to recover", source)
        return _describe_complete(source)
    target = output or source.with_name(recovered_name(source))
    if target.resolve() == source.resolve():
        raise ConfigError(f"recovery output {target} would overwrite its source")
    return recover_file(source, target)


def _describe_existing(source: Path) -> FileRecovery:
    """A FileRecovery for a file that needs none (or whose recovery was already written)."""
    recovered = source.with_name(recovered_name(source))
    if not is_intact(source):
        if recovered.exists() and has_summary(recovered):
            return FileRecovery(source=source, output=recovered)
        return recover_file(source, recovered)
    return _describe_complete(source)


def _describe_complete(source: Path) -> FileRecovery:
    """A FileRecovery for a file known to be intact (`is_intact`), from its summary's statistics."""
    with open(source, "rb") as stream:
        summary = make_reader(stream).get_summary()
    result = FileRecovery(source=source, output=None, already_complete=True)
    if summary is not None and summary.statistics is not None:
        for channel_id, count in summary.statistics.channel_message_counts.items():
            topic = summary.channels[channel_id].topic
            result.messages_per_topic[topic] = result.messages_per_topic.get(topic, 0) + count
        result.start_ns, result.end_ns = summary.statistics.message_start_time, summary.statistics.message_end_time
    return result

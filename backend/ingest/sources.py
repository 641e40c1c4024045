"""Where a capture's raw messages come from: its MCAP files, or a live Zenoh stream.

Both kinds of source hand out the same thing, `RawMessage`s in capture order (sequence number
0, 1, 2, ... across all topics: the order in which the edge agent wrote them to its MCAP files,
which is also the order it streams them in; see shared/stream.py), so everything downstream
(CaptureReader, the live run's own MCAP copy) cannot tell a file from a stream.

`McapSource` reads a capture directory (the files metadata.yaml lists, in order) or one .mcap
file. Messages are read in file order, not log-time order: file order is the agent's write
order, so the sequence number of a message is its index across the capture's files, exactly the
number the agent streamed it with.
"""

from __future__ import annotations

import logging
import struct
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from shared.capture.layout import MCAP_MAGIC, capture_files
from shared.capture.reader import BadChunk, has_summary, iter_checked_messages
from shared.errors import InputError

log = logging.getLogger(__name__)

_STAMP = {b"\x00\x01": struct.Struct("<iI"), b"\x00\x00": struct.Struct(">iI")}  # CDR little / big endian
_TF_MESSAGE = "tf2_msgs/msg/TFMessage"


@dataclass(frozen=True)
class RawMessage:
    """One recorded message as the file and the wire both carry it."""

    seq: int
    """Position in the capture, from 0, across all topics (the agent's write order)."""
    topic: str
    """ROS 2 topic name with its leading slash."""
    log_time_ns: int
    """MCAP log time (the agent's receive time), integer nanoseconds."""
    data: bytes
    """The CDR-serialised message."""


class MessageSource(ABC):
    """A capture's messages in sequence order; iterate once (a live source cannot be rewound)."""

    description: str = "a capture"
    """What the source reads, for error messages (a path, or 'robot X over Zenoh')."""

    @property
    def replayable(self) -> bool:
        """True when every iteration yields the whole capture again (files, not a stream)."""
        return False

    def known_topics(self) -> dict[str, str] | None:
        """Topic name -> message type of the whole capture when known before reading (files); None for a stream."""
        return None

    @abstractmethod
    def __iter__(self) -> Iterator[RawMessage]:
        """The messages in sequence order."""

    def damaged_chunks(self) -> list[BadChunk]:
        """The damaged chunks the last pass skipped (none for a source without chunks)."""
        return []

    def close(self) -> None:
        """Release what the source holds (sessions, threads). Idempotent."""

    def __enter__(self) -> MessageSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class McapSource(MessageSource):
    """A capture on disk (rosbag2 directory of MCAP files, or one .mcap file) as raw messages.

    Opening checks every file (present, MCAP, finished with its summary) and raises
    FileNotFoundError / ValueError naming what is wrong.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.description = str(self.path)
        self.files = capture_files(self.path)
        self._bad_chunks: list[BadChunk] = []
        self._topics = self._inspect()

    @property
    def replayable(self) -> bool:
        return True

    def known_topics(self) -> dict[str, str]:
        return dict(self._topics)

    def damaged_chunks(self) -> list[BadChunk]:
        return list(self._bad_chunks)

    def _inspect(self) -> dict[str, str]:
        topics: dict[str, str] = {}
        for file in self.files:
            if not file.is_file():
                raise FileNotFoundError(f"capture file {file} (listed in the capture's metadata.yaml) does not exist")
            with open(file, "rb") as stream:
                if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                    raise InputError(f"{file} is not an MCAP file (wrong magic bytes); expected a capture directory "
                                     "written by the edge agent or `rag3dsg convert`, or one of its .mcap files")
            if not has_summary(file):
                raise InputError(f"{file} has no MCAP summary (the recorder did not finish it); "
                                 f"run `edge-agent recover {file}` first")
            with open(file, "rb") as stream:
                summary = make_reader(stream).get_summary()
            for channel in (summary.channels.values() if summary else ()):
                schema = summary.schemas.get(channel.schema_id)
                topics[channel.topic] = schema.name if schema is not None else ""
        return topics

    def __iter__(self) -> Iterator[RawMessage]:
        seq = 0
        self._bad_chunks = []

        def skipped(chunk: BadChunk) -> None:
            self._bad_chunks.append(chunk)
            log.warning("%s", chunk.describe())

        for file in self.files:
            with open(file, "rb") as stream:
                try:
                    # File order = the agent's write order = the streamed sequence numbers, read
                    # chunk by chunk with each chunk's CRC checked (a damaged chunk is skipped).
                    for _, channel, message in iter_checked_messages(stream, file, skipped):
                        yield RawMessage(seq, channel.topic, message.log_time, message.data)
                        seq += 1
                except McapError as error:
                    raise InputError(f"{file} could not be read as MCAP: {error}") from error


def header_stamp_ns(data: bytes, msgtype: str) -> int | None:
    """The stamp of the first std_msgs/Header in a CDR message, read without decoding the rest.

    Every message the agent records starts with a Header (a TFMessage with its first transform's),
    and the agent records that stamp as the MCAP publish time; None when the bytes hold no stamp.
    """
    layout = _STAMP.get(bytes(data[:2]))
    offset = 8 if msgtype == _TF_MESSAGE else 4  # TFMessage: a uint32 count comes first
    if layout is None or len(data) < offset + layout.size:
        return None
    if msgtype == _TF_MESSAGE and struct.unpack_from("<I" if layout.format.startswith("<") else ">I", data, 4)[0] == 0:
        return None
    sec, nanosec = layout.unpack_from(data, offset)
    return sec * 1_000_000_000 + nanosec

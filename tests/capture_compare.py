"""Test helper (not a double): reads a capture's messages and compares two captures briefly.

A capture holds tens of megabytes; pytest's own diff of two such lists runs for many minutes
(difflib), so a failed comparison here names the first message that differs instead.
"""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader

from backend.ingest.sources import McapSource, RawMessage
from shared.capture.layout import capture_files

Message = tuple[int, str, int, bytes]
"""(seq, topic, log time in ns, serialized data)."""


def messages(capture: Path) -> list[Message]:
    with McapSource(capture) as source:
        return [(m.seq, m.topic, m.log_time_ns, bytes(m.data)) for m in source]


def mcap_library_messages(capture: Path) -> list[RawMessage]:
    """The capture's messages read with the mcap library's own reader, numbered in file order: a
    reading that does not go through McapSource, for tests that check McapSource or the stream."""
    out = []
    for file in capture_files(capture):
        with open(file, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
                out.append(RawMessage(len(out), channel.topic, message.log_time, bytes(message.data)))
    return out


def describe(message: Message) -> str:
    seq, topic, log_time_ns, data = message
    return f"seq {seq} {topic} at {log_time_ns} ns, {len(data)} bytes"


def first_difference(got: list[Message], expected: list[Message], compare_seq: bool = True) -> str:
    """'' when the two lists are equal; otherwise a line naming the first difference.

    compare_seq=False compares topic, log time and data only (a kept capture renumbers its
    messages from 0, so after a lost range its numbers are not the robot's).
    """
    for index, (a, b) in enumerate(zip(got, expected)):
        if (a if compare_seq else a[1:]) != (b if compare_seq else b[1:]):
            return f"message {index} differs: got {describe(a)}, expected {describe(b)}"
    if len(got) != len(expected):
        return f"got {len(got)} messages, expected {len(expected)}"
    return ""

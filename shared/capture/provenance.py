"""Where a capture came from, in the capture itself (metadata.yaml's custom_data).

Two records, under two keys:

- ORIGIN_KEY, written by the agent as it starts recording (`CaptureOrigin`): the robot and the
  capture id, the id every streamed message of the capture carries. A robot's capture folder and
  a server's received copy of it can then be matched by id, whatever their folders are called.
- RECEIVED_KEY, written by `rag3dsg live` and `rag3dsg serve` as they close a received capture
  (`ReceivedStream`): from which robot and capture it came, and what it lacks. When the stream
  lost messages for good, that capture is short of the robot's, and its per-topic MCAP sequence
  numbers (the receiving recorder's own) do not show where. The run folder's stream.json says
  it, but a capture folder copied on its own would not.

`edge-agent info` reports both; `edge-agent recover` carries them over.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from typing import Callable, Mapping, Optional, TypeVar

log = logging.getLogger(__name__)
T = TypeVar("T")

RECEIVED_KEY = "rag3dsg.received"
"""metadata.yaml custom_data key of a received capture's record (a JSON object)."""
ORIGIN_KEY = "rag3dsg.origin"
"""metadata.yaml custom_data key of the recording robot's record (a JSON object)."""


@dataclass(frozen=True)
class CaptureOrigin:
    """The robot that recorded a capture, and the capture's id."""

    robot: str
    capture_id: int

    def to_custom_data(self) -> dict[str, str]:
        return {ORIGIN_KEY: json.dumps({"robot": self.robot, "capture_id": f"{self.capture_id:016x}"}, sort_keys=True)}

    @classmethod
    def from_custom_data(cls, custom: Mapping[str, str]) -> Optional[CaptureOrigin]:
        """The record, None where there is none; a malformed one is named in a warning and left out."""
        return _read(custom, ORIGIN_KEY, "a capture origin",
                     lambda r: cls(robot=str(r["robot"]), capture_id=int(r["capture_id"], 16)))

    def describe(self) -> str:
        return f"recorded by robot {self.robot} (capture {self.capture_id:016x})"


@dataclass(frozen=True)
class LostSpan:
    """Messages of the robot's capture that never arrived, by the stream's sequence numbers."""

    first_seq: int
    """First sequence number lost."""
    last_seq: int
    """Last one (inclusive)."""
    reason: str = ""
    """Why: the agent did not have them in time, or the robot went away."""

    @property
    def count(self) -> int:
        return self.last_seq - self.first_seq + 1


@dataclass(frozen=True)
class ReceivedStream:
    """Where a received capture came from and whether it is the robot's whole capture."""

    robot: str
    capture_id: Optional[int]
    """The robot's capture id (None when no message arrived)."""
    complete: bool
    """Every message the robot announced arrived, verified against its end (LiveSourceStats.complete)."""
    lost: tuple[LostSpan, ...] = field(default_factory=tuple)
    """Ranges given up, in order."""
    problem: str = ""
    """Why the capture is not complete, in words ('' when it is)."""

    @property
    def lost_messages(self) -> int:
        return sum(span.count for span in self.lost)

    def to_custom_data(self) -> dict[str, str]:
        record = asdict(self)
        record["capture_id"] = None if self.capture_id is None else f"{self.capture_id:016x}"
        record["lost"] = [[s.first_seq, s.last_seq, s.reason] for s in self.lost]
        return {RECEIVED_KEY: json.dumps(record, sort_keys=True)}

    @classmethod
    def from_custom_data(cls, custom: Mapping[str, str]) -> Optional[ReceivedStream]:
        """The record, None where there is none; a malformed one is named in a warning and left out."""
        return _read(custom, RECEIVED_KEY, "a received-stream record", lambda r: cls(
            robot=str(r["robot"]), capture_id=None if r["capture_id"] is None else int(r["capture_id"], 16),
            complete=bool(r["complete"]), problem=str(r.get("problem", "")),
            lost=tuple(LostSpan(int(first), int(last), str(reason)) for first, last, reason in r["lost"])))

    def describe(self, most_listed: int = 5) -> str:
        capture = "no capture" if self.capture_id is None else f"capture {self.capture_id:016x}"
        origin = f"received over the stream from robot {self.robot} ({capture})"
        if self.complete:
            return f"{origin}: complete"
        text = f"{origin}: NOT COMPLETE"
        if self.lost:
            spans = ", ".join(f"seq {s.first_seq}-{s.last_seq}" for s in self.lost[:most_listed])
            more = f" and {len(self.lost) - most_listed} more" if len(self.lost) > most_listed else ""
            ranges = "1 range" if len(self.lost) == 1 else f"{len(self.lost)} ranges"
            text += (f", {self.lost_messages} messages lost in transit in {ranges} ({spans}{more}; "
                     "the stream's sequence numbers)")
        if self.problem:
            text += f"; {self.problem}"
        return text + "; the robot's own files are the record"


def _read(custom: Mapping[str, str], key: str, what: str, build: Callable[[dict], T]) -> Optional[T]:
    """`build(record)` of the JSON object under `key`; None where there is none or it is malformed (with a warning)."""
    text = custom.get(key)
    if not text:
        return None
    try:
        return build(json.loads(text))
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        log.warning("metadata.yaml custom_data %s is not %s (%s); left out", key, what, type(exc).__name__)
        return None

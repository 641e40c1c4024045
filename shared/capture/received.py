"""A capture received over the stream says so itself: from which robot and capture, and what it lacks.

`rag3dsg live` and `rag3dsg serve` keep every message they receive as an ordinary capture. When
the stream lost messages for good, that capture is short of the robot's, and its per-topic MCAP
sequence numbers (the receiving recorder's own) do not show where. The run folder's stream.json
says it, but a capture folder copied on its own would not: so the same facts go into the
capture's metadata.yaml custom_data under RECEIVED_KEY, and `edge-agent info` reports them.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from typing import Mapping, Optional

log = logging.getLogger(__name__)

RECEIVED_KEY = "rag3dsg.received"
"""metadata.yaml custom_data key of a received capture's record (a JSON object)."""


@dataclass(frozen=True)
class LostSpan:
    """Messages of the robot's capture that never arrived, by the stream's sequence numbers."""

    first_seq: int
    last_seq: int
    """Inclusive."""
    reason: str = ""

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
        text = custom.get(RECEIVED_KEY)
        if not text:
            return None
        try:
            record = json.loads(text)
            capture = record["capture_id"]
            return cls(robot=str(record["robot"]), capture_id=None if capture is None else int(capture, 16),
                       complete=bool(record["complete"]), problem=str(record.get("problem", "")),
                       lost=tuple(LostSpan(int(first), int(last), str(reason)) for first, last, reason in record["lost"]))
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            log.warning("metadata.yaml custom_data %s is not a received-stream record (%s); left out", RECEIVED_KEY,
                        type(exc).__name__)
            return None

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

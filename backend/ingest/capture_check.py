"""Does what the live stream delivered equal the capture the agent announced? (shared/stream.py)

`CaptureCheck` keeps an 8-byte fingerprint of every message the live source keeps, so that a
second copy of a sequence number can be told apart: identical (a duplicate, harmless) or
different (a conflict: some other peer publishes as the robot). It also runs the same
`CaptureDigest` as the agent over the messages as they are delivered, and compares it, the count
and the messages per topic with the agent's `CaptureEnd`.
"""

from __future__ import annotations

import hashlib

from backend.ingest.sources import RawMessage
from shared.stream import CaptureDigest, CaptureEnd

_FINGERPRINT_BYTES = 8


def fingerprint(message: RawMessage) -> bytes:
    """A short hash of a message's topic, log time and bytes (never all zeros in practice)."""
    digest = hashlib.blake2b(message.data, digest_size=_FINGERPRINT_BYTES, person=message.topic.encode()[:16])
    digest.update(message.log_time_ns.to_bytes(8, "little", signed=True))
    return digest.digest()


class CaptureCheck:
    """Fingerprints of the kept messages, and the digest of the delivered ones. Not thread-safe: the
    live source calls it under its lock."""

    def __init__(self) -> None:
        self.digest = CaptureDigest()
        self._fingerprints = bytearray()  # indexed by sequence number; zeros: not kept

    def keep(self, message: RawMessage) -> None:
        """`message` was kept (held for delivery)."""
        at = _FINGERPRINT_BYTES * message.seq
        if len(self._fingerprints) < at + _FINGERPRINT_BYTES:
            self._fingerprints.extend(bytes(at + _FINGERPRINT_BYTES - len(self._fingerprints)))
        self._fingerprints[at:at + _FINGERPRINT_BYTES] = fingerprint(message)

    def conflicts_with_kept(self, message: RawMessage) -> bool:
        """True when a different message was kept under `message.seq` (False: the same, or none known)."""
        at = _FINGERPRINT_BYTES * message.seq
        kept = bytes(self._fingerprints[at:at + _FINGERPRINT_BYTES])
        return len(kept) == _FINGERPRINT_BYTES and kept != bytes(_FINGERPRINT_BYTES) and kept != fingerprint(message)

    def deliver(self, message: RawMessage) -> None:
        """`message` goes to the consumer (in sequence order)."""
        self.digest.add(message.seq, message.topic, message.log_time_ns, message.data)

    def mismatch(self, end: CaptureEnd) -> str:
        """Why the delivered messages are not the capture `end` describes; '' when they are."""
        got = self.digest.end(end.capture_id)
        if got == end:
            return ""
        if got.message_count != end.message_count:
            return f"{got.message_count} messages delivered of {end.message_count}"
        if got.topic_counts != end.topic_counts:
            return "the messages per topic differ from the agent's"
        return "the messages' digest differs from the agent's (some were replaced)"

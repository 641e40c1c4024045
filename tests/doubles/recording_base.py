"""Test double: a robot base that records every motion command the teleop gate sends it, with
the time it came, and reports whatever link and error state the test sets. It moves nothing."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass


@dataclass
class FakeBaseStatus:
    """The two fields the gate reads of the driver's status."""

    link_up: bool = True
    error_code: int = 0


class RecordingBase:
    """`send_motion` appends (monotonic time, linear, angular) to `sent`; `status()` returns `state`."""

    def __init__(self, link_up: bool = True, error_code: int = 0, fail_sends: bool = False) -> None:
        self.state = FakeBaseStatus(link_up, error_code)
        self.fail_sends = fail_sends
        self.sent: list[tuple[float, float, float]] = []
        self._lock = threading.Lock()
        self.changed = threading.Condition(self._lock)

    def send_motion(self, linear_mps: float, angular_rps: float) -> None:
        if self.fail_sends:
            raise OSError("test double: the CAN send failed")
        with self._lock:
            self.sent.append((time.monotonic(), linear_mps, angular_rps))
            self.changed.notify_all()

    def status(self) -> FakeBaseStatus:
        return self.state

    def commands(self) -> list[tuple[float, float]]:
        with self._lock:
            return [(linear, angular) for _, linear, angular in self.sent]

    def count(self) -> int:
        with self._lock:
            return len(self.sent)

    def wait_for(self, predicate, timeout_s: float = 5.0, since: int | None = None):
        """The first (time, linear, angular) from index `since` (default: the count now) on that
        satisfies `predicate(linear, angular)`; None after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            start = len(self.sent) if since is None else since
            while True:
                for entry in self.sent[start:]:
                    if predicate(entry[1], entry[2]):
                        return entry
                start = len(self.sent)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.changed.wait(left)

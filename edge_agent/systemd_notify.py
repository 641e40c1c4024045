"""systemd's service notification protocol (sd_notify), without a dependency.

Under `Type=notify` systemd passes the path of a datagram socket in $NOTIFY_SOCKET (a path, or an
abstract socket written with a leading '@') and, with `WatchdogSec=`, the interval in
$WATCHDOG_USEC. The agent tells it READY=1 once the capture records sensor data, WATCHDOG=1 at
half the interval while it runs, and STOPPING=1 when it begins to finish the capture. Without
$NOTIFY_SOCKET (run by hand, in tests) every call does nothing.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from typing import Callable, Optional

log = logging.getLogger(__name__)


def notify(message: str) -> bool:
    """Send one notification (e.g. "READY=1"); False when there is no socket or the send failed."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):  # abstract namespace: a leading NUL byte instead of the '@'
        address = "\0" + address[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.connect(address)
            sock.sendall(message.encode())
        return True
    except OSError as exc:  # systemd gone or the socket wrong: the agent records on regardless
        log.warning("sd_notify %r to %r failed: %s", message, os.environ.get("NOTIFY_SOCKET"), exc)
        return False


def watchdog_interval_s() -> Optional[float]:
    """Half of $WATCHDOG_USEC in seconds (systemd's advice), or None when no watchdog is asked
    for this process ($WATCHDOG_PID, when set, names another process)."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        value = int(usec)
    except ValueError:
        log.warning("WATCHDOG_USEC=%r is not a number of microseconds: no watchdog pings", usec)
        return None
    return value / 2e6 if value > 0 else None


class ServiceNotifier:
    """READY=1 once `ready()` holds, WATCHDOG=1 every half watchdog interval, STOPPING=1 once `stop`
    is set or `close()` is called; one daemon thread, started only under systemd."""

    def __init__(self, stop: threading.Event, ready: Callable[[], bool], poll_s: float = 0.1) -> None:
        self._stop, self._ready, self._poll_s = stop, ready, poll_s
        self._closed = threading.Event()
        self._stopping_sent = False
        self._lock = threading.Lock()
        self._thread: Optional[threading.Thread] = None
        if os.environ.get("NOTIFY_SOCKET"):
            self._thread = threading.Thread(target=self._run, name="sd-notify", daemon=True)
            self._thread.start()

    def _send_stopping(self) -> None:
        with self._lock:
            if self._stopping_sent:
                return
            self._stopping_sent = True
        notify("STOPPING=1")

    def _run(self) -> None:
        interval = watchdog_interval_s()
        ready_sent = False
        next_ping = 0.0
        while not self._closed.is_set():
            if self._stop.is_set():
                self._send_stopping()
            elif not ready_sent:
                try:
                    ready_sent = bool(self._ready())
                except Exception as exc:  # a readiness probe must never take the agent down
                    log.warning("readiness check failed: %s", exc)
                if ready_sent:
                    notify("READY=1")
            # systemd arms the watchdog with READY=1 (TimeoutStartSec covers the time before it).
            if ready_sent and interval is not None and time.monotonic() >= next_ping:
                notify("WATCHDOG=1")
                next_ping = time.monotonic() + interval
            self._closed.wait(self._poll_s)

    def close(self) -> None:
        """The capture is finishing or finished: STOPPING=1 (once) and the thread ends."""
        if self._thread is None:
            return
        self._send_stopping()
        self._closed.set()
        self._thread.join(timeout=5)

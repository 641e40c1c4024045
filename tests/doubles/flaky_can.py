"""Test double: a CAN link that can be cut, for the SCOUT MINI driver's link-loss tests.

`FlakyCanLink.open` is the driver's bus factory: it opens a real python-can `virtual` bus on the
channel and wraps it. `cut()` does what bus-off or an unplugged USB-CAN adapter does to SocketCAN:
the open bus raises CanOperationError on send and receive, and opening a new one fails with
OSError (ENODEV) until `restore()`. Frames still flow between the other nodes of the channel.
"""

from __future__ import annotations

import errno
import threading

import can


class _CuttableBus:
    """The three calls the driver makes of a bus, failing while the link is cut."""

    def __init__(self, bus: can.BusABC, link: FlakyCanLink) -> None:
        self._bus = bus
        self._link = link

    def _check(self) -> None:
        if self._link.is_cut:
            raise can.CanOperationError("test double: the CAN link is cut (bus-off)")

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self._check()
        message = self._bus.recv(timeout)
        self._check()
        return message

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check()
        self._bus.send(msg, timeout)

    def shutdown(self) -> None:
        self._bus.shutdown()


class FlakyCanLink:
    """Opens cuttable virtual buses on `channel` (see the module docstring)."""

    def __init__(self, channel: str) -> None:
        self.channel = channel
        self.opened = 0
        """Buses opened so far."""
        self.refused = 0
        """Opens refused while cut."""
        self._cut = threading.Event()

    @property
    def is_cut(self) -> bool:
        return self._cut.is_set()

    def cut(self) -> None:
        self._cut.set()

    def restore(self) -> None:
        self._cut.clear()

    def open(self) -> _CuttableBus:
        if self.is_cut:
            self.refused += 1
            raise OSError(errno.ENODEV, f"test double: no such CAN device ({self.channel})")
        self.opened += 1
        return _CuttableBus(can.Bus(interface="virtual", channel=self.channel), self)

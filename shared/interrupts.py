"""Ctrl-C and SIGTERM as KeyboardInterrupt, never raised in the middle of writing a file.

Python runs a signal handler in the main thread between any two bytecodes, and the default
SIGINT handler raises KeyboardInterrupt right there. Raised inside the mcap writer while it
writes a chunk, that leaves a torn record, and closing the file afterwards writes on past it:
every message of the chunk is lost, seconds of a capture that cannot be repeated. Code that must
not be cut in the middle runs inside `uninterrupted`; a signal that comes meanwhile is held and
raised as the outermost such block ends. Nothing changes for code outside those blocks, and a
block entered from another thread is not affected (handlers only ever run in the main thread).

The commands install `interrupt_handler` for SIGINT (shared/cli.py) and, where SIGTERM should
stop a run as Ctrl-C does (`rag3dsg live`), for SIGTERM too.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType
from typing import Iterable, Optional

_MAIN_THREAD = threading.main_thread().ident
_depth = 0  # uninterrupted blocks open in the main thread
_held: Optional[int] = None  # the signal that came inside one


class _Uninterrupted:
    """`with uninterrupted:` holds Ctrl-C and SIGTERM until the block ends (re-entrant)."""

    def __enter__(self) -> None:
        global _depth
        if threading.get_ident() == _MAIN_THREAD:
            _depth += 1

    def __exit__(self, *exc: object) -> bool:
        global _depth, _held
        if threading.get_ident() != _MAIN_THREAD:
            return False
        _depth -= 1
        if _depth == 0 and _held is not None:
            signum, _held = _held, None
            # Raised even over another exception (it becomes the interrupt's context): the user asked to stop.
            raise KeyboardInterrupt(f"{signal.Signals(signum).name}, held until the file write ended")
        return False


uninterrupted = _Uninterrupted()


def interrupt_handler(signum: int, frame: Optional[FrameType]) -> None:
    """Raise KeyboardInterrupt now, or when the open `uninterrupted` block ends."""
    global _held
    if _depth > 0:
        _held = signum
        return
    raise KeyboardInterrupt(signal.Signals(signum).name)


def interrupt_on(signals: Iterable[int]) -> dict[int, object]:
    """Install `interrupt_handler` for `signals` (main thread only; elsewhere nothing is installed);
    returns the handlers it replaced."""
    previous: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in signals:
            previous[signum] = signal.signal(signum, interrupt_handler)
    return previous


def held_signal() -> Optional[int]:
    """The signal held by an open `uninterrupted` block, if any (for tests and logs)."""
    return _held

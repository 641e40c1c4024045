"""Driving from the terminal: keys to actions, the terminal in cbreak mode, one status line.

Keys: w / up arrow forward, s / down backward, a / left turn left, d / right turn right (each
held key drives; see backend/teleop/intent.py for the hold model), 1..N the speed step, + and -
a step up or down, space stop, e emergency stop (latched on the robot), c clear it, q (or
Ctrl-C, Ctrl-D) quit. The terminal goes into cbreak mode (termios: no line buffering, no echo;
signals still work) and is put back as it was on every exit, an error included.
"""

from __future__ import annotations

import os
import select
import shutil
import termios
import time
import tty
from contextlib import contextmanager
from typing import Callable, Iterator, Protocol, TextIO

KEYS: dict[bytes, str] = {
    b"w": "forward", b"W": "forward", b"\x1b[A": "forward", b"\x1bOA": "forward",
    b"s": "backward", b"S": "backward", b"\x1b[B": "backward", b"\x1bOB": "backward",
    b"a": "left", b"A": "left", b"\x1b[D": "left", b"\x1bOD": "left",
    b"d": "right", b"D": "right", b"\x1b[C": "right", b"\x1bOC": "right",
    b" ": "stop", b"e": "estop", b"E": "estop", b"c": "clear", b"C": "clear",
    b"+": "faster", b"=": "faster", b"-": "slower", b"_": "slower",
    b"q": "quit", b"Q": "quit", b"\x03": "quit", b"\x04": "quit",
}
KEYS.update({str(n).encode(): f"step:{n}" for n in range(1, 10)})
KEY_HELP = "wasd/arrows drive, 1-5 +/- speed, space stop, e e-stop, c clear, q quit"


class KeyDecoder:
    """Bytes from the terminal to action names; an escape sequence split across reads is kept
    until the rest arrives, and unknown keys (and a lone Esc) are ignored."""

    def __init__(self) -> None:
        self._pending = b""

    def feed(self, data: bytes) -> list[str]:
        buffer, actions = self._pending + data, []
        i = 0
        while i < len(buffer):
            if buffer[i:i + 1] == b"\x1b":
                sequence = buffer[i:i + 3]
                if len(sequence) < 3 and sequence in (b"\x1b", b"\x1b[", b"\x1bO"):
                    break  # the rest of the sequence has not arrived yet
                if sequence[1:2] in (b"[", b"O"):
                    if sequence in KEYS:
                        actions.append(KEYS[sequence])
                    i += 3
                else:
                    i += 1  # a lone Esc
                continue
            action = KEYS.get(buffer[i:i + 1])
            if action is not None:
                actions.append(action)
            i += 1
        self._pending = buffer[i:]
        return actions


class KeyHandler(Protocol):
    def handle(self, action: str) -> bool:
        """Act on one action; False to quit."""

    def line(self, width: int) -> str:
        """The status line, at most `width` characters."""


@contextmanager
def cbreak_terminal(fd: int) -> Iterator[None]:
    """The terminal on `fd` in cbreak mode for the block, restored as it was afterwards whatever happens."""
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd, termios.TCSANOW)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def terminal_width(fd: int) -> int:
    """Columns of the terminal on `fd` (80 where it does not say: a pty nobody sized)."""
    try:
        columns = os.get_terminal_size(fd).columns
    except OSError:
        columns = shutil.get_terminal_size().columns
    return columns or 80


def run_keyboard(handler: KeyHandler, fd: int, out: TextIO, redraw_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic) -> None:
    """Read keys from the terminal `fd` until quit (or the terminal closes), redrawing the status
    line on `out` in place (carriage return and erase-line) every `redraw_s` and after each key."""
    decoder = KeyDecoder()
    out.write(f"{KEY_HELP}\n")
    last_draw = 0.0
    with cbreak_terminal(fd):
        try:
            while True:
                ready, _, _ = select.select([fd], [], [], redraw_s)
                if ready:
                    try:
                        data = os.read(fd, 64)
                    except OSError:  # the terminal went away (EIO on a closed pty)
                        data = b""
                    if not data or not all(handler.handle(action) for action in decoder.feed(data)):
                        return
                if ready or clock() - last_draw >= redraw_s:
                    out.write("\r\x1b[K" + handler.line(max(terminal_width(fd) - 1, 20)))
                    out.flush()
                    last_draw = clock()
        except KeyboardInterrupt:  # Ctrl-C (cbreak keeps signals): quit like q
            return
        finally:
            out.write("\r\n")
            out.flush()

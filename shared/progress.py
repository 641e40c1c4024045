"""Progress of the long commands, readable on a terminal and in a log alike.

Long work reports `progress(stage, done, total)`: `total` 0 when it is not known in advance (a
live stream), and a stage without counts (loading a model, writing the outputs) reports
`(stage, 0, 1)` when it starts and `(stage, 1, 1)` when it is done. A stage ends when `done`
reaches a known `total`, when another stage starts, or when the reporter closes. What a stage
counts is `STAGE_UNITS` below, so the callback keeps its three arguments everywhere.

`StageProgress` shows the stages: on a terminal (stdout and stderr both) one tqdm bar per stage;
otherwise (a pipe, a file, a CI log) plain lines on stderr, a line when a stage starts, one at
most every `every_s` seconds while it runs, and one when it ends:

    mapping: started, 306 frames
    mapping: 120/306 frames (39%) in 38.7 s, 3.1 frames/s, about 60 s left
    mapping: 306/306 frames in 95.2 s

Only the standard library here (tqdm is imported for a terminal): the edge agent imports it too.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional, TextIO

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total)."""

STAGE_UNITS: dict[str, Optional[str]] = {
    "rendering": "frame",
    "edge agent": "frame",
    "mapping": "frame",
    "semantics": "object",
    "edges": "pair",
    # stages without counts: a start and an end
    "loading models": None,
    "maintenance": None,
    "writing objects": None,
    "writing graph": None,
}
"""What each stage counts (singular); None for a stage reported only as started and done."""

DEFAULT_UNIT = "step"
"""The unit of a stage missing from STAGE_UNITS."""


def unit_of(stage: str) -> Optional[str]:
    return STAGE_UNITS.get(stage, DEFAULT_UNIT)


def _units(unit: str, count: int) -> str:
    return unit if count == 1 else unit + "s"


def describe(stage: str, done: int, total: int) -> str:
    """A stage's position in a few words: "semantics 12/40 objects", "mapping 40 frames", "loading models"."""
    unit = unit_of(stage)
    if unit is None:
        return stage
    if total > 0:
        return f"{stage} {done}/{total} {_units(unit, total)}"
    return f"{stage} {done} {_units(unit, done)}"


def no_progress(stage: str, done: int, total: int) -> None:
    """The callback when nobody watches."""


def is_terminal(out: TextIO) -> bool:
    """True when `out` and stdout are both terminals: a pipe on either gets plain lines, not bars."""
    try:
        if not (out.isatty() and sys.stdout.isatty()):
            return False
        size = os.get_terminal_size(out.fileno())
        return size.columns > 0 and size.lines > 0  # tqdm draws nothing on a terminal without a size
    except (AttributeError, ValueError, OSError):  # no isatty or fileno, or a closed stream
        return False


@dataclass
class _Stage:
    name: str
    unit: Optional[str]
    total: int
    started: float
    done: int = 0
    last_line: float = 0.0
    bar: object = None


class StageProgress:
    """`progress(stage, done, total)` shown as bars on a terminal and as lines elsewhere (module docs).

    Use it as a context manager so the last stage ends (or is reported as stopped on an error)."""

    def __init__(self, out: Optional[TextIO] = None, interactive: Optional[bool] = None, every_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """`out`: where it writes (stderr); `interactive`: bars (True) or lines (False), None = bars
        on a terminal; `every_s`: seconds between the lines of a running stage; `clock`: seconds."""
        self.out = out if out is not None else sys.stderr
        self.interactive = is_terminal(self.out) if interactive is None else interactive
        self.every_s, self.clock = every_s, clock
        self._current: Optional[_Stage] = None
        self._ended: Optional[str] = None  # late updates of the stage that just ended are ignored
        self._lock = threading.Lock()  # the demo's capture reports from a polling thread

    # the callback ------------------------------------------------------------------------
    def __call__(self, stage: str, done: int, total: int) -> None:
        with self._lock:
            current = self._current
            if current is None or current.name != stage:
                if current is None and stage == self._ended:
                    return
                if current is not None:
                    self._end(current)
                current = self._current = self._begin(stage, total)
            if total > 0 and total != current.total:
                current.total = total
                if current.bar is not None and current.unit is not None:
                    current.bar.total = total
                    current.bar.refresh()
            self._advance(current, done)
            if current.total > 0 and done >= current.total:
                self._end(current)

    def stage(self, name: str) -> Callable[[int, int], None]:
        """A `(done, total)` callback for one stage (run_sim's, run_agent's)."""
        return lambda done, total: self(name, done, total)

    def start(self, stage: str, total: int = 0) -> None:
        """Announce a stage before its first count (its setup then counts in its time)."""
        self(stage, 0, total)

    def close(self, failed: bool = False) -> None:
        with self._lock:
            if self._current is not None:
                self._end(self._current, failed)

    def __enter__(self) -> StageProgress:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(failed=exc_type is not None)

    # one stage ---------------------------------------------------------------------------
    def _begin(self, name: str, total: int) -> _Stage:
        now = self.clock()
        stage = _Stage(name, unit_of(name), max(total, 0), now, last_line=now)
        self._ended = None
        if self.interactive:
            stage.bar = self._bar(stage)
        elif stage.unit is not None and stage.total > 0:
            self._write(f"{name}: started, {stage.total} {_units(stage.unit, stage.total)}")
        else:
            self._write(f"{name}: started")
        return stage

    def _advance(self, stage: _Stage, done: int) -> None:
        if stage.unit is None:
            return  # a started/done stage has nothing to count
        if stage.bar is not None:
            if done > stage.bar.n:
                stage.bar.update(done - stage.bar.n)
            stage.done = done
            return
        stage.done = done
        now = self.clock()
        if now - stage.last_line >= self.every_s and 0 < done and not (stage.total and done >= stage.total):
            stage.last_line = now
            self._write(self._running_line(stage, now - stage.started))

    def _end(self, stage: _Stage, failed: bool = False) -> None:
        self._current, self._ended = None, stage.name
        elapsed = self.clock() - stage.started
        if stage.bar is not None:
            stage.bar.close()
            return
        if stage.unit is None:
            counts = ""
        elif stage.total > 0:
            counts = f"{stage.done}/{stage.total} {_units(stage.unit, stage.total)}"
        else:
            counts = f"{stage.done} {_units(stage.unit, stage.done)}"
        if failed:
            self._write(f"{stage.name}: stopped {f'at {counts} ' if counts else ''}after {elapsed:.1f} s")
        else:
            self._write(f"{stage.name}: {counts or 'done'} in {elapsed:.1f} s")

    def _running_line(self, stage: _Stage, elapsed: float) -> str:
        units = _units(stage.unit, 2)
        rate = stage.done / elapsed if elapsed > 0 else 0.0
        if stage.total > 0:
            line = (f"{stage.name}: {stage.done}/{stage.total} {units} ({100 * stage.done // stage.total}%) "
                    f"in {elapsed:.1f} s, {rate:.1f} {units}/s")
            if rate > 0:
                line += f", about {(stage.total - stage.done) / rate:.0f} s left"
            return line
        return f"{stage.name}: {stage.done} {_units(stage.unit, stage.done)} in {elapsed:.1f} s, {rate:.1f} {units}/s"

    def _bar(self, stage: _Stage):
        from tqdm import tqdm

        if stage.unit is None:  # no counts: the stage's name and, once closed, its time
            return tqdm(total=None, desc=stage.name, bar_format="{desc}: {elapsed}", file=self.out,
                        disable=False, leave=True)
        return tqdm(total=stage.total or None, desc=stage.name, unit=stage.unit, dynamic_ncols=True, file=self.out,
                    disable=False, leave=True)

    def _write(self, line: str) -> None:
        print(line, file=self.out, flush=True)

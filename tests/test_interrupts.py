"""Ctrl-C or SIGTERM in the middle of a capture write never tears the file (shared/interrupts.py).

The sweep below sends SIGINT to this process at every few steps of the recorder's and the mcap
writer's code while they write, and then closes the capture as `rag3dsg live` does on the way out.
With the commands' handler the interrupt comes after the write and every message is readable;
with Python's default handler, the control, some of those points lose the open chunk.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from pathlib import Path

import pytest

from shared.capture.recorder import McapRecorder, RecorderConfig
from shared.interrupts import held_signal, interrupt_handler, interrupt_on, uninterrupted
from tests.capture_compare import messages
from tests.mcap_util import CapturePlan, planned_messages

INTERRUPT_AT_WRITE = 60  # messages written whole before the sweep starts interrupting
SWEEP = range(1, 400, 4)  # line events (in the recorder and the mcap writer) after which SIGINT is sent
WRITER_FILES = (os.sep + "mcap" + os.sep, os.sep + "shared" + os.sep + "capture" + os.sep)


def interrupted_capture(tmp_path: Path, name: str, after_lines: int) -> tuple[int, int | None]:
    """Write the plan's messages; from write INTERRUPT_AT_WRITE on, send SIGINT after `after_lines`
    line events of the writer's code; close on KeyboardInterrupt. Returns (writes that returned,
    messages readable afterwards, None when the capture cannot be read at all)."""
    planned = planned_messages(CapturePlan(seconds=1.0))
    recorder = McapRecorder(RecorderConfig(output_dir=tmp_path, capture_name=name, chunk_size_bytes=16 * 1024,
                                           min_free_disk_bytes=0))
    lines = 0

    def tracer(frame, event, arg):
        nonlocal lines
        if not frame.f_code.co_filename.endswith(".py") or not any(p in frame.f_code.co_filename for p in WRITER_FILES):
            return None
        if event == "line":
            lines += 1
            if lines == after_lines:
                os.kill(os.getpid(), signal.SIGINT)  # its handler runs at the next bytecode, inside this code
        return tracer

    returned = 0
    try:
        for index, (log_time_ns, topic, cdr, stamp_ns) in enumerate(planned):
            if index == INTERRUPT_AT_WRITE:
                sys.settrace(tracer)
            recorder.write(topic, cdr, log_time_ns, stamp_ns)
            returned += 1
    except KeyboardInterrupt:
        pass
    finally:
        sys.settrace(None)
        recorder.close()
    assert returned < len(planned), "the interrupt never came"
    try:
        got = messages(tmp_path / name)
    except Exception:
        return returned, None
    wanted = [(seq, topic.name, log_time_ns, cdr) for seq, (log_time_ns, topic, cdr, _) in enumerate(planned)]
    assert got == wanted[: len(got)], "the capture holds messages that were not written in this order"
    return returned, len(got)


@pytest.fixture
def sigint_handler():
    """Restores pytest's SIGINT handler after the test."""
    previous = signal.getsignal(signal.SIGINT)
    yield lambda handler: signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGINT, previous)


def test_an_interrupt_during_a_write_comes_after_it_and_the_capture_keeps_every_message(tmp_path, sigint_handler, caplog):
    sigint_handler(interrupt_handler)
    caplog.set_level(logging.WARNING)
    for after_lines in SWEEP:
        returned, readable = interrupted_capture(tmp_path, f"cap{after_lines}", after_lines)
        # The interrupted write either finished (then the interrupt came) or had not begun writing.
        assert readable in (returned, returned + 1), f"SIGINT after {after_lines} lines: {returned} writes, {readable} readable"
        assert held_signal() is None
    assert "damaged" not in caplog.text


def test_control_with_pythons_default_handler_some_interrupts_lose_the_open_chunk(tmp_path, sigint_handler):
    sigint_handler(signal.default_int_handler)
    lost = []
    for after_lines in SWEEP:
        returned, readable = interrupted_capture(tmp_path, f"cap{after_lines}", after_lines)
        if readable is None or readable < returned:
            lost.append(after_lines)
    assert lost, "the sweep never interrupted the writer where it tears: the test above would prove nothing"


def test_a_held_interrupt_is_raised_when_the_outermost_block_ends_even_over_another_error(sigint_handler):
    sigint_handler(interrupt_handler)
    reached = []
    with pytest.raises(KeyboardInterrupt, match="SIGINT, held") as raised:
        with uninterrupted:
            with uninterrupted:
                signal.raise_signal(signal.SIGINT)
                reached.append("inner")
            reached.append("outer")  # the inner block's end is not the outermost
            assert held_signal() == signal.SIGINT
            raise OSError("disk")
    assert reached == ["inner", "outer"]
    assert isinstance(raised.value.__context__, OSError)
    assert held_signal() is None
    with pytest.raises(KeyboardInterrupt):  # outside a block the handler raises at once
        signal.raise_signal(signal.SIGINT)


def test_a_block_in_another_thread_does_not_hold_the_main_threads_interrupts(sigint_handler):
    sigint_handler(interrupt_handler)
    inside, release = threading.Event(), threading.Event()

    def worker():
        with uninterrupted:
            inside.set()
            release.wait(10)

    thread = threading.Thread(target=worker)
    thread.start()
    try:
        assert inside.wait(10)
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    finally:
        release.set()
        thread.join()


def test_interrupt_on_installs_only_in_the_main_thread_and_returns_what_it_replaced(sigint_handler):
    previous = signal.getsignal(signal.SIGINT)
    assert interrupt_on([signal.SIGINT]) == {signal.SIGINT: previous}
    assert signal.getsignal(signal.SIGINT) is interrupt_handler
    sigint_handler(previous)
    elsewhere = []
    thread = threading.Thread(target=lambda: elsewhere.append(interrupt_on([signal.SIGINT])))
    thread.start()
    thread.join()
    assert elsewhere == [{}] and signal.getsignal(signal.SIGINT) is previous


def test_every_command_runs_with_the_holding_handler_for_ctrl_c_and_gets_the_old_one_back(sigint_handler):
    from shared.cli import dispatch

    previous = signal.getsignal(signal.SIGINT)
    during = []
    assert dispatch("prog", {"look": (lambda args: during.append(signal.getsignal(signal.SIGINT)) or 0, "looks")},
                    ["look"]) == 0
    assert during == [interrupt_handler]
    assert signal.getsignal(signal.SIGINT) is previous

"""Progress on a terminal and on a pipe (shared/progress.py), `rag3dsg live`'s status line, and a
build through the command line with its output on pipes: a start and an end line per stage, no
third-party bars."""

from __future__ import annotations

import io
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from backend.ingest.live_config import LiveSourceStats
from backend.live import _Progress
from shared.progress import STAGE_UNITS, StageProgress, describe, is_terminal
from shared.sim.pipeline import SimConfig, run_sim
from tests.sim_util import replay_agent_config


class FakeClock:
    """Seconds that move only when the test says so."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def lines_reporter(every_s: float = 10.0) -> tuple[StageProgress, io.StringIO, FakeClock]:
    out, clock = io.StringIO(), FakeClock()
    return StageProgress(out, interactive=False, every_s=every_s, clock=clock), out, clock


# lines (a pipe, a log) -------------------------------------------------------------------------
def test_a_stage_on_a_pipe_is_a_start_line_a_line_every_ten_seconds_and_an_end_line():
    progress, out, clock = lines_reporter()
    progress("mapping", 0, 306)
    for done in range(1, 307):
        clock.now += 0.311  # 95.2 s for the lot
        progress("mapping", done, 306)
    lines = out.getvalue().splitlines()
    assert lines[0] == "mapping: started, 306 frames"
    assert lines[-1] == "mapping: 306/306 frames in 95.2 s"
    running = lines[1:-1]
    assert len(running) == 9  # one per 10 s of a 95 s stage, not one per frame
    assert re.fullmatch(r"mapping: 33/306 frames \(10%\) in 10\.3 s, 3\.2 frames/s, about 85 s left", running[0]), running[0]
    progress.close()
    assert out.getvalue().splitlines() == lines  # the stage had ended; closing adds nothing


def test_each_stage_names_its_own_unit():
    progress, out, clock = lines_reporter()
    for stage, total in (("rendering", 30), ("semantics", 12), ("edges", 5)):
        progress(stage, 0, total)
        clock.now += 2.0
        progress(stage, total, total)
    assert out.getvalue().splitlines() == [
        "rendering: started, 30 frames", "rendering: 30/30 frames in 2.0 s",
        "semantics: started, 12 objects", "semantics: 12/12 objects in 2.0 s",
        "edges: started, 5 pairs", "edges: 5/5 pairs in 2.0 s",
    ]
    assert STAGE_UNITS["semantics"] == "object" and STAGE_UNITS["mapping"] == "frame"


def test_a_stage_without_counts_says_started_and_done_and_an_unknown_total_ends_with_the_next_stage():
    progress, out, clock = lines_reporter()
    with progress:
        progress("loading models", 0, 1)
        clock.now += 7.9
        progress("loading models", 1, 1)
        progress("mapping", 0, 0)  # a live stream: no total
        for done in range(1, 13):
            clock.now += 1.0
            progress("mapping", done, 0)
        progress("edges", 0, 0)
        clock.now += 0.5
    assert out.getvalue().splitlines() == [
        "loading models: started", "loading models: done in 7.9 s",
        "mapping: started", "mapping: 10 frames in 10.0 s, 1.0 frames/s", "mapping: 12 frames in 12.0 s",
        "edges: started", "edges: 0 pairs in 0.5 s",
    ]


def test_a_failure_says_where_the_stage_stopped_and_late_counts_of_an_ended_stage_are_ignored():
    progress, out, clock = lines_reporter()
    progress("edge agent", 0, 306)
    clock.now += 3.0
    progress("edge agent", 306, 306)
    progress("edge agent", 306, 306)  # the agent's last count after its polling thread's
    with pytest.raises(KeyError):
        with progress:
            progress("semantics", 4, 40)
            clock.now += 1.5
            raise KeyError("a bug")
    assert out.getvalue().splitlines() == [
        "edge agent: started, 306 frames", "edge agent: 306/306 frames in 3.0 s",
        "semantics: started, 40 objects", "semantics: stopped at 4/40 objects after 1.5 s",
    ]


def test_describe_and_is_terminal():
    assert describe("semantics", 12, 40) == "semantics 12/40 objects"
    assert describe("mapping", 1, 0) == "mapping 1 frame"
    assert describe("writing graph", 0, 1) == "writing graph"
    assert describe("something new", 2, 3) == "something new 2/3 steps"
    assert not is_terminal(io.StringIO())


# bars (a terminal) -----------------------------------------------------------------------------
def test_on_a_terminal_each_stage_is_a_bar_with_its_unit():
    out = io.StringIO()
    with StageProgress(out, interactive=True) as progress:
        progress("loading models", 0, 1)
        progress("loading models", 1, 1)
        for stage, total in (("mapping", 30), ("semantics", 12), ("edges", 4)):
            for done in range(total + 1):
                progress(stage, done, total)
    text = out.getvalue()
    assert "\r" in text and "started" not in text  # tqdm's bars, not the lines
    for stage, total, unit in (("mapping", 30, "frame"), ("semantics", 12, "object"), ("edges", 4, "pair")):
        assert re.search(rf"{stage}: 100%.*{total}/{total} .*{unit}/s\]", text), (stage, text)
    assert "loading models: 00:00" in text
    assert text.count("\n") == 4  # each bar left as one line


# rag3dsg live's status line --------------------------------------------------------------------
class FakeLiveSource:
    """Stands in for ZenohLiveSource: its config's robot name and a snapshot the test sets."""

    def __init__(self) -> None:
        self.config = SimpleNamespace(robot="scout")
        self.stats = LiveSourceStats(robot_present=True)

    def snapshot(self) -> LiveSourceStats:
        return self.stats


def test_live_status_on_a_pipe_prints_on_a_stage_change_and_at_most_every_ten_seconds_when_it_changed():
    source, out, clock = FakeLiveSource(), io.StringIO(), FakeClock()
    display = _Progress(source, every_s=1.0, out=out, interactive=False, clock=clock)
    for n in range(1, 31):  # mapping as messages arrive: 30 ticks, a line every 10 s
        source.stats.delivered = source.stats.received_live = 10 * n
        display.on_stage("mapping", n, 0)
        clock.now += 1.0
        display.show()
    display.on_stage("semantics", 0, 40)  # the stream is over; semantics moves nothing on it
    for n in range(46):
        clock.now += 1.0
        display.show()
    display.show(final=True)
    lines = out.getvalue().splitlines()
    assert len(lines) == len(set(lines)), lines  # never the same line twice
    assert lines[0].startswith("mapping 1 frame | messages 10/? (live 10, backfilled 0) | frames mapped 1 |")
    assert sum(line.startswith("mapping") for line in lines) == 4  # the change, then at 10, 20 and 30 s
    assert [line for line in lines if line.startswith("semantics")] == [
        "semantics 0/40 objects | messages 300/? (live 300, backfilled 0) | frames mapped 30 | gaps pending 0 msgs, "
        "lost 0 | robot scout present"]


def test_live_status_on_a_terminal_is_one_line_rewritten_in_place(monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    source, out = FakeLiveSource(), io.StringIO()
    display = _Progress(source, every_s=1.0, out=out, interactive=True)
    display.on_stage("mapping", 5, 0)
    display.show()
    display.on_stage("semantics", 3, 40)
    display.show(final=True)
    text = out.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")
    shown = text.split("\r")[1:]
    assert len(shown) == 4 and shown[0].startswith("mapping 5 frames | messages 0/? (live 0, backfilled 0) | frames mapped 5")
    assert shown[-1].startswith("semantics 3/40 objects | messages 0/?") and shown[-1].rstrip().endswith("robot scout present")
    monkeypatch.setenv("COLUMNS", "60")  # a narrow terminal: the line is cut, never wrapped
    display.show()
    assert len(out.getvalue().split("\r")[-1]) <= 59


# the pipeline through the command line, on pipes -----------------------------------------------
@pytest.fixture(scope="module")
def small_capture(tmp_path_factory) -> tuple[Path, list[tuple[int, int]]]:
    """A 2-second synthetic capture, recorded by the agent with a progress callback: (capture, its calls)."""
    from edge_agent.run import run_agent

    root = tmp_path_factory.mktemp("progress")
    run_sim(SimConfig(scene="office", seed=7, seconds=2.0, out=root / "sim"))
    calls: list[tuple[int, int]] = []
    summary = run_agent(replay_agent_config(root / "sim", root, "capture"), progress=lambda d, t: calls.append((d, t)))
    return summary.capture_dir, calls


@pytest.mark.slow
def test_the_edge_agent_reports_the_frames_it_posed(small_capture):
    capture, calls = small_capture
    frames = sum(1 for _ in (capture.parent / "sim" / "camera" / "color").iterdir())
    assert calls and all(total == frames for _, total in calls)
    assert calls[-1][0] == frames  # the last count, once the pipeline is done


@pytest.mark.slow
def test_a_build_on_pipes_prints_a_start_and_an_end_line_per_stage_and_no_third_party_bar(small_capture, tmp_path):
    capture, _ = small_capture
    result = subprocess.run(
        [sys.executable, "-m", "backend.cli", "build", str(capture), "--out", str(tmp_path / "run"),
         "perception.segmenter:simulated", "perception.embedder:simulated", "providers.vlm:simulated",
         "--ingest.frame-stride", "3", "--maintenance.min-observations", "1", "--viz.no-enabled"],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    err = result.stderr
    assert "\r" not in err and "Loading weights" not in err and "Batches" not in err and "it/s" not in err, err
    lines = err.splitlines()
    for stage in ("loading models", "mapping", "maintenance", "writing objects", "semantics", "edges", "writing graph"):
        assert f"{stage}: started" in " ".join(lines), (stage, err)
        assert any(re.fullmatch(rf"{stage}: (\d+/\d+ \w+|\d+ \w+|done) in \d+\.\d s", line) for line in lines), (stage, err)
    assert re.search(r"^mapping: (\d+)/\1 frames in ", err, re.M)
    assert re.search(r"^semantics: (\d+)/\1 objects in ", err, re.M)
    assert result.stdout.startswith("wrote ")  # the result on stdout, the progress on stderr

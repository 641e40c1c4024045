"""`rag3dsg live --robot NAME --out RUN`: a robot's stream to a scene graph while it drives.

    stream      ZenohLiveSource: every message of the capture in sequence order (gaps backfilled)
    keep        each message is also written to RUN/capture, an ordinary capture (McapRecorder)
    ingest      CaptureReader on the stream: the same synchronised, posed frames as the file gives
    mapping     build_map: each frame is segmented, lifted and fused as it arrives, logged to Rerun
    graph       at the end of the capture, semantics, edges, graph.json and metrics.json, as
                `rag3dsg build` makes them (build_graph with the stream's reader)

Since the kept capture holds exactly the received messages, `rag3dsg build RUN/capture` with
the same config rebuilds the same graph offline. RUN/stream.json says what the stream did
(messages received live and by backfill, gaps, anything given up). RUN/status.json says what the
run is doing, rewritten whole about once a second (`state`: receiving, building, then complete,
incomplete, failed or interrupted), for `rag3dsg serve` and anyone watching. SIGTERM stops the
run as Ctrl-C does: the received capture is closed and kept, and the state is `interrupted`.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

from backend.ingest.capture_reader import CaptureReader
from backend.ingest.live_source import LiveSourceConfig, LiveSourceStats, ZenohLiveSource
from backend.ingest.sources import MessageSource, RawMessage, header_stamp_ns
from backend.pipeline import BuildConfig, BuildResult, build_graph
from backend.preflight import check_models, check_simulated
from shared.atomic_file import atomic_path
from shared.capture.provenance import ReceivedStream
from shared.interrupts import uninterrupted
from shared.capture.recorder import McapRecorder, RecorderConfig
from shared.progress import describe, is_terminal
from shared.errors import ConfigError
from shared.topics import topic_by_name

log = logging.getLogger(__name__)


@dataclass
class LiveConfig(BuildConfig):
    """`rag3dsg live`: a robot's Zenoh stream to a scene graph, mapped frame by frame as it arrives."""

    out: Path = Path("runs/live")
    """Run directory: the received capture, graph.json, metrics.json, stream.json, graph.rrd, the resolved config."""
    capture: Path = Path("")
    """Where the received messages are kept as a capture; empty or "." = OUT/capture (must not exist yet)."""
    source: LiveSourceConfig = field(default_factory=LiveSourceConfig)
    """The robot to follow (--robot NAME is short for --source.robot NAME), how to reach it, and backfill."""
    world: Path | None = None
    """Simulation only: the synthetic world's world.json (in the agent's capture or sim run), copied
    beside the received capture so simulated providers and ground-truth metrics can use it."""
    progress_every_s: float = 1.0
    """Seconds between refreshes of the status line (messages, gaps, frames, the stage) on a terminal;
    on a pipe a line when the stage changes, else at most every 10 s and only when it changed; 0 = none."""

    def __post_init__(self) -> None:
        if self.overwrite:
            raise ConfigError("rag3dsg live never replaces a run directory (it keeps the received capture there); "
                              "choose a new --out")


@dataclass
class LiveResult:
    """What `run_live` produced."""

    build: BuildResult
    """The graph, semantics, map and metrics, as build_graph gives them."""
    stream: LiveSourceStats
    """What the stream did (received, backfilled, lost)."""
    capture: Path
    """The received capture."""
    kept_messages: int
    """Messages written to the received capture."""

    @property
    def complete(self) -> bool:
        """The run holds exactly the capture the agent announced (LiveSourceStats.complete)."""
        return self.stream.complete


class _Keep(MessageSource):
    """Passes a stream on and writes every message to a capture on disk as it goes."""

    def __init__(self, source: MessageSource, recorder: McapRecorder) -> None:
        self.source, self.recorder = source, recorder
        self.description = source.description
        self.written = 0
        self.unknown_topics: dict[str, int] = {}
        self.stop_reported = False

    def __iter__(self) -> Iterator[RawMessage]:
        for message in self.source:
            try:
                topic = topic_by_name(message.topic)
            except KeyError:
                self.unknown_topics[message.topic] = self.unknown_topics.get(message.topic, 0) + 1
                log.warning("received capture: %s is not a known topic; not kept", message.topic)
            else:
                stamp = header_stamp_ns(message.data, topic.msgtype)
                if self.recorder.write(topic, message.data, message.log_time_ns,
                                       stamp if stamp is not None and stamp >= 0 else message.log_time_ns):
                    self.written += 1
                elif self.recorder.stopped_reason and not self.stop_reported:
                    self.stop_reported = True  # the graph is still built from the stream; the agent's files are the record
                    log.error("received capture %s stopped: %s; the build goes on from the stream, and the robot's "
                              "files remain the complete record", self.recorder.capture_dir, self.recorder.stopped_reason)
            yield message


class _Progress:
    """The run's status line: the current stage, the robot, messages received, gaps and frames mapped.

    On a terminal one line, rewritten in place every `every_s`. Elsewhere (a pipe, a log) a line
    when the stage changes, else at most every `pipe_every_s` and only when the line changed: a
    long stage that moves nothing on the stream (semantics) prints a few lines, not one a second."""

    pipe_every_s = 10.0

    def __init__(self, source: ZenohLiveSource, every_s: float, out=None, interactive: bool | None = None,
                 clock: Callable[[], float] = time.monotonic, status: Path | None = None) -> None:
        self.source, self.every_s = source, every_s
        self.status = status
        self.out = out if out is not None else sys.stderr
        self.interactive = is_terminal(self.out) if interactive is None else interactive
        self.clock = clock
        self.frames = 0
        self.stage, self.stage_text = "", "waiting for the stream"
        self._printed: tuple[str, str] | None = None  # (stage, line) last written to a pipe
        self._printed_at = 0.0
        self._width = 0  # of the line on the terminal, to blank what a shorter one leaves
        self._lock = threading.Lock()  # the build's thread reports stages while this one ticks
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-progress", daemon=True)

    def __enter__(self) -> _Progress:
        if self.every_s > 0 or self.status is not None:
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
            if self.every_s > 0:
                self.show(final=True)

    def on_stage(self, stage: str, done: int, total: int) -> None:
        if stage == "mapping":
            self.frames = done
        changed = stage != self.stage
        self.stage, self.stage_text = stage, describe(stage, done, total)
        if changed:
            self.tick()

    def line(self) -> str:
        s = self.source.snapshot()
        end = "?" if s.end_message_count is None else str(s.end_message_count)
        # most telling first: a terminal narrower than the line cuts its end
        return (f"{self.stage_text} | messages {s.delivered}/{end} (live {s.received_live}, backfilled "
                f"{s.received_backfill}) | frames mapped {self.frames} | gaps pending {s.pending} msgs, lost "
                f"{s.lost_messages} | robot {self.source.config.robot} {'present' if s.robot_present else 'away'}")

    def tick(self) -> None:
        self.write_status()
        if self.every_s > 0:
            self.show()

    def write_status(self, state: str | None = None, problem: str = "") -> None:
        """RUN/status.json now: the state (receiving, building; or the final one given), the stage
        and the stream's counters. Written whole (a reader never sees half a file)."""
        if self.status is None or not self.status.parent.is_dir():
            return
        s = self.source.snapshot()
        with self._lock:
            stage, stage_text = self.stage, self.stage_text
        state = state or ("receiving" if stage in ("", "mapping") else "building")
        record = {"state": state, "robot": self.source.config.robot, "stage": stage_text, "problem": problem,
                  "updated": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), "pid": os.getpid(),
                  "capture": None if s.capture_id is None else f"{s.capture_id:016x}",
                  "robot_present": s.robot_present, "delivered": s.delivered, "end_message_count": s.end_message_count,
                  "pending": s.pending, "lost_messages": s.lost_messages, "frames_mapped": self.frames,
                  "superseded_by": None if s.superseded_by is None else f"{s.superseded_by:016x}"}
        try:
            with atomic_path(self.status) as tmp:
                tmp.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        except OSError as error:  # a full disk must not stop the run; the capture matters more
            log.warning("could not write %s: %s", self.status, error)

    def show(self, final: bool = False) -> None:
        """Rewrite the terminal's line, or write a line to a pipe if the stage changed or one is due."""
        with self._lock:
            line = self.line()
            if self.interactive:
                width = max(shutil.get_terminal_size().columns - 1, 20)  # a wrapped line cannot be rewritten
                line = line[:width]
                self.out.write("\r" + line.ljust(min(self._width, width)) + ("\n" if final else ""))
                self.out.flush()
                self._width = len(line)
                return
            now = self.clock()
            last_stage, last_line = self._printed or (None, None)
            due = now - self._printed_at >= self.pipe_every_s or final
            if self.stage != last_stage or (due and line != last_line):
                print(line, file=self.out, flush=True)
                self._printed, self._printed_at = (self.stage, line), now

    def _run(self) -> None:
        while not self._stop.wait(self.every_s if self.every_s > 0 else 1.0):
            self.tick()


def describe_incompleteness(stream: LiveSourceStats) -> str:
    """Why the received capture is not the agent's, in one line."""
    reasons = sorted({lost.reason for lost in stream.lost})
    problems = [f"{stream.lost_messages} messages lost ({'; '.join(reasons)})"] if stream.lost else []
    if stream.superseded_by is not None:
        problems.append(f"the agent restarted (capture {stream.superseded_by:016x}) before this capture ended")
    elif stream.ended_without_announcement or stream.end_message_count is None:
        problems.append("no end-of-capture announcement (the robot went away)")
    elif stream.end_verified is False and not stream.lost:  # lost messages explain a mismatch already
        problems.append("what arrived does not match the agent's end (count, topics or digest)")
    if stream.conflicts:
        problems.append(f"{stream.conflicts} messages arrived in two different versions (another peer publishes as the robot)")
    if stream.beyond_end:
        problems.append(f"{stream.beyond_end} messages came after the announced end")
    return "; ".join(problems) or "see stream.json"


def _record_the_end(robot: str, out: Path, stream: LiveSourceStats, kept: _Keep, recorder: McapRecorder,
                    display: _Progress, final: str, problem: str) -> tuple[str, str]:
    """Close the kept capture (saying where it came from and what it lacks), write stream.json and
    the final status; returns the final (state, problem)."""
    complete = stream.complete and final == "complete"
    if not recorder.closed:
        recorder.annotate(ReceivedStream(
            robot, stream.capture_id, complete, tuple(stream.lost),
            "" if complete else (describe_incompleteness(stream) if final == "complete" else problem)).to_custom_data())
    recorder.close()
    summary = {"robot": robot, "complete": complete,
               "capture": None if stream.capture_id is None else f"{stream.capture_id:016x}",
               "kept_messages": kept.written, "unknown_topics": kept.unknown_topics,
               "skipped_low_disk": recorder.stats().skipped_low_disk, "kept_stopped": recorder.stopped_reason,
               **asdict(stream)}
    with atomic_path(out / "stream.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    if final == "complete" and not stream.complete:
        final, problem = "incomplete", describe_incompleteness(stream)
    display.write_status(final, problem)
    return final, problem


def run_live(config: LiveConfig, progress: Callable[[str, int, int], None] | None = None) -> LiveResult:
    """Follow `config.source.robot`'s capture to its end and build its graph (see the module docstring)."""
    out = Path(config.out)
    capture = Path(config.capture) if str(config.capture) not in ("", ".") else out / "capture"
    config.capture = capture
    if config.world is not None and not Path(config.world).is_file():
        raise FileNotFoundError(f"world file {config.world} does not exist (give the world.json of the simulated capture)")
    # Everything that can be checked is, before anything is written: the run directory is new, since it
    # receives the capture as it arrives (kept whatever happens later), and the models are there.
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"{out} already exists and is not empty; rag3dsg live writes a new run directory "
                              "(the received capture is kept in it): choose another --out")
    check_simulated(config, config.world, "no --world WORLD.json was given")
    check_models(config)
    source = ZenohLiveSource(config.source)  # checks the stream key and TLS files: a bad one fails before anything is written
    recorder = McapRecorder(RecorderConfig(output_dir=capture.parent, capture_name=capture.name))
    if config.world is not None:
        shutil.copyfile(config.world, capture / "world.json")  # build_map finds the world beside the capture
    kept = _Keep(source, recorder)
    display = _Progress(source, config.progress_every_s, status=out / "status.json")

    def on_stage(stage: str, done: int, total: int) -> None:
        display.on_stage(stage, done, total)
        if progress is not None:
            progress(stage, done, total)

    final, problem = "failed", "the build raised an error (see the log)"
    try:
        with display:
            result = build_graph(config, on_stage, reader=CaptureReader(kept, config.ingest), into=out)
        final, problem = "complete", ""
    except KeyboardInterrupt:
        final, problem = "interrupted", "stopped (Ctrl-C or SIGTERM) before the graph was built; the capture so far is kept"
        raise
    except BaseException as error:
        problem = f"{type(error).__name__}: {error}"
        raise
    finally:
        source.close()  # may wait on the network: a second Ctrl-C still interrupts it
        stream = source.snapshot()
        # Local writes only, and held against Ctrl-C and SIGTERM until all are done: the kept
        # capture, stream.json and status.json then always say the same thing about the run.
        with uninterrupted:
            final, problem = _record_the_end(config.source.robot, out, stream, kept, recorder, display, final, problem)
    if stream.lost:
        log.error("robot %s: %d messages could not be recovered (see %s)", config.source.robot, stream.lost_messages,
                  out / "stream.json")
    if not stream.complete:
        log.error("robot %s: the run is not the complete capture (%s); the agent's files are the record (see %s)",
                  config.source.robot, problem, out / "stream.json")
    return LiveResult(result, stream, capture, kept.written)


"""A robot's capture as it streams over Zenoh, delivered loss-free in sequence order (shared/stream.py).

Samples arrive on `rag3dsg/<robot>/**` with a StreamAttachment (sequence number, log time).
They wait in a reorder buffer until every lower sequence number has arrived, and leave it
strictly in sequence order. A missing number that stays missing for `reorder_window_s` is a
gap: the source asks the agent's backfill queryable for exactly that range (in batches), and
asks again with exponential backoff while it stays open. Time only counts towards giving a gap
up while the robot is reachable (its liveliness token present): a Wi-Fi dropout delays backfill,
it does not lose data. A gap given up is reported (stats.lost, an error in the log) and skipped,
never silently.

Memory is bounded: with `max_buffer_bytes` held, new live samples are not kept but remembered
as missing, and fetched by backfill once the consumer has caught up; the agent has them on disk.

The stream ends when the agent's CaptureEnd has arrived (put, or answered to a query on the end
key once the stream goes quiet) and every message before it has been delivered or given up; or,
without an announcement, when the robot has been gone and silent for `end_of_stream_timeout_s`.
A robot that announced its end and then went away for that long before backfill caught up has
its open gaps given up (reported) the same way: the run ends instead of waiting for it forever.

Trust (shared/stream.py): with `key_file`, samples and ends whose tag does not verify are dropped
and counted (`unauthenticated`). Either way the source follows one capture id, ignores an end
that fewer messages than already seen contradict, keeps a fingerprint of every kept message so
a second, different copy of a sequence number is a `conflict`, counts messages past the end, and
at the end compares count, per-topic counts and digest with the agent's: `stats.complete` holds
only when all of it agrees.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

from backend.ingest.capture_check import CaptureCheck
from backend.ingest.live_config import LiveSourceConfig, LiveSourceStats, LostRange  # noqa: F401 (LostRange: re-exported)
from backend.ingest.sources import MessageSource, RawMessage
from shared.stream import (BackfillRequest, CaptureEnd, StreamAttachment, UnauthenticatedError, backfill_key,
                           end_of_capture_key, liveliness_key, load_stream_key)
from shared.teleop import cmd_vel_key
from shared.tls_files import check_tls_files
from shared.topics import parse_zenoh_key, robot_key_expr
from shared.zenoh_session import open_session

log = logging.getLogger(__name__)

_TICK_S = 0.05


@dataclass
class _Gap:
    first: int
    last: int
    noticed: float
    next_try: float = 0.0
    backoff_s: float = 0.0
    reachable_open_s: float = 0.0


class ZenohLiveSource(MessageSource):
    """The messages of `config.robot`'s capture, live, every one in sequence order (see the module docstring).

    `on_presence(present)` is called from a Zenoh thread when the robot's token comes or goes.
    """

    def __init__(self, config: LiveSourceConfig, on_presence: Callable[[bool], None] | None = None) -> None:
        self.config = config
        self.description = f"robot {config.robot} over Zenoh"
        self._on_presence = on_presence
        self._cond = threading.Condition()
        self._stats = LiveSourceStats()
        self._buffer: dict[int, RawMessage] = {}
        self._buffer_bytes = 0
        self._next_seq: int | None = 0 if config.from_start else None
        self._capture_id: int | None = None
        self._ignored = {int(str(text), 16) for text in config.ignore_captures}
        self._other_capture_at = 0.0  # when a message of another capture last arrived
        self._last_own = 0.0  # when a message of this capture last arrived, live or by backfill
        self._other_capture_id: int | None = None
        self._key = load_stream_key(config.key_file) if config.key_file else None
        check_tls_files(config.zenoh.tls)  # here, not when the session opens: a caller writes nothing first
        self._end: CaptureEnd | None = None
        self._check = CaptureCheck()
        self._highest = -1  # highest sequence number known to exist
        self._gaps: list[_Gap] = []
        self._last_sample = 0.0
        self._last_presence_change = time.monotonic()
        self._started_at = 0.0
        self._finished = False
        self._closed = False
        self._error: BaseException | None = None
        self._session = None
        self._declared: list = []
        self._cancel = None
        self._worker: threading.Thread | None = None

    # lifecycle ---------------------------------------------------------------------------
    def start(self) -> ZenohLiveSource:
        """Open the session and subscribe (iterating starts it too). Idempotent."""
        if self._session is not None:
            return self
        import zenoh

        robot = self.config.robot
        self._session = open_session(self.config.zenoh)
        self._cancel = zenoh.CancellationToken()
        self._started_at = time.monotonic()
        self._declared = [
            self._session.declare_subscriber(robot_key_expr(robot), self._on_sample),
            self._session.declare_subscriber(end_of_capture_key(robot), self._on_end_sample),
            self._session.liveliness().declare_subscriber(liveliness_key(robot), self._on_token, history=True),
        ]
        self._worker = threading.Thread(target=self._run_backfill, name=f"backfill-{robot}", daemon=True)
        self._worker.start()
        return self

    def close(self) -> None:
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        if self._cancel is not None:
            self._cancel.cancel()
        if self._worker is not None:
            self._worker.join()
        for declared in self._declared:
            declared.undeclare()
        self._declared = []
        if self._session is not None:
            self._session.close()

    def snapshot(self) -> LiveSourceStats:
        """A copy of the counters, safe to read while the stream runs."""
        with self._cond:
            return replace(self._stats, lost=list(self._stats.lost))

    @property
    def stats(self) -> LiveSourceStats:
        return self.snapshot()

    # delivery ----------------------------------------------------------------------------
    def __iter__(self) -> Iterator[RawMessage]:
        self.start()
        while True:
            with self._cond:
                message = self._next_ready()
                while message is None:
                    if self._error is not None:
                        raise self._error
                    if self._closed or self._finished:
                        return
                    self._cond.wait(_TICK_S)
                    message = self._next_ready()
            yield message

    def _next_ready(self) -> RawMessage | None:
        """The next message in sequence if it is here (skipping lost ranges); marks the end. Lock held."""
        if self._next_seq is None:
            return None
        for lost in self._stats.lost:
            if lost.first_seq <= self._next_seq <= lost.last_seq:
                self._next_seq = lost.last_seq + 1
        message = self._buffer.pop(self._next_seq, None)
        end = self._stats.end_message_count
        if message is None:
            if (end is not None and self._next_seq >= end) or (self._stats.ended_without_announcement and not self._buffer):
                self._finish()
            return None
        self._check.deliver(message)
        self._buffer_bytes -= len(message.data)
        self._next_seq += 1
        self._stats.delivered += 1
        self._stats.buffered = len(self._buffer)
        return message

    def _finish(self) -> None:
        """Everything before the end was delivered or given up: check it against the end. Lock held."""
        if self._finished:
            return
        self._finished = True
        end = self._end
        if end is None:
            self._stats.end_verified = False
            return
        problem = self._check.mismatch(end)
        self._stats.end_verified = not problem
        if problem:
            log.error("robot %s: the stream does not match the capture the agent announced: %s", self.config.robot, problem)

    # arrivals (Zenoh threads) --------------------------------------------------------------
    def _on_sample(self, sample) -> None:
        message = self._read(sample)
        if message is not None:
            self._accept(message, live=True)

    def _read(self, sample) -> RawMessage | None:
        if str(sample.key_expr) == cmd_vel_key(self.config.robot):
            return None  # an operator's teleop command to the robot (shared/teleop.py), not the robot's stream
        try:
            robot, topic = parse_zenoh_key(str(sample.key_expr))
            if sample.attachment is None:
                raise ValueError(f"{sample.key_expr} came without a stream attachment")
            attachment = StreamAttachment.from_bytes(sample.attachment.to_bytes())
            payload = sample.payload.to_bytes()
            attachment.verify(self._key, topic, payload)
        except UnauthenticatedError as error:
            self._unauthenticated(str(error))
            return None
        except ValueError as error:
            with self._cond:
                self._stats.bad_samples += 1
                self._stats.last_error = str(error)
            log.warning("ignored a sample from %s: %s", self.config.robot, error)
            return None
        if not self._same_capture(attachment.capture_id):
            return None
        return RawMessage(attachment.seq, topic, attachment.log_time_ns, payload)

    def _unauthenticated(self, what: str) -> None:
        with self._cond:
            self._stats.unauthenticated += 1
            self._stats.last_error = what
            count = self._stats.unauthenticated
        if count in (1, 10) or count % 1000 == 0:
            log.error("robot %s: %d messages not signed with the stream key ignored (latest: %s); is the agent's "
                      "stream.key_file the same key as this --source.key-file?", self.config.robot, count, what)

    def _repeat(self, message: RawMessage) -> None:
        """`message.seq` was kept before: an identical copy is a duplicate, another is a conflict. Lock held."""
        if not self._check.conflicts_with_kept(message):
            self._stats.duplicates += 1
            return
        self._stats.conflicts += 1
        if self._stats.conflicts in (1, 10) or self._stats.conflicts % 1000 == 0:
            log.error("robot %s: seq %d (%s) arrived twice with different contents (%d such conflicts): another "
                      "peer is publishing as this robot; the run will not be complete (use a stream key)",
                      self.config.robot, message.seq, message.topic, self._stats.conflicts)

    def _same_capture(self, capture_id: int) -> bool:
        """Follow the first capture seen; a restarted agent's new capture (its sequence numbers
        start again at 0) must never be mixed into it."""
        with self._cond:
            if capture_id in self._ignored:
                self._stats.ignored_capture += 1
                return False
            if self._capture_id is None:
                self._capture_id = self._stats.capture_id = capture_id
            if capture_id == self._capture_id:
                return True
            self._stats.other_capture += 1
            self._other_capture_at, self._other_capture_id = time.monotonic(), capture_id
            first = self._stats.other_capture == 1
        if first:
            log.error("robot %s started another capture (id %016x) while capture %016x was followed; its messages "
                      "are ignored: follow it with a new `rag3dsg live` run", self.config.robot, capture_id, self._capture_id)
        return False

    def _accept(self, message: RawMessage, live: bool) -> None:
        seq, stats, now = message.seq, self._stats, time.monotonic()
        with self._cond:
            self._last_own = now
            if live:
                self._last_sample = now
            if self._next_seq is None:
                self._next_seq = seq
            end = stats.end_message_count
            if end is not None and seq >= end:
                stats.beyond_end += 1
                if stats.beyond_end == 1:
                    log.error("robot %s: seq %d arrived after an end announced at %d messages: the end was wrong",
                              self.config.robot, seq, end)
                return
            if seq < self._next_seq or seq in self._buffer or any(r.first_seq <= seq <= r.last_seq for r in stats.lost):
                self._repeat(message)
                return
            full = self._buffer_bytes >= self.config.max_buffer_bytes
            defer = live and full and not (self._gaps and self._gaps[0].first <= seq <= self._gaps[0].last)
            if seq > self._highest:
                self._extend_to(seq - 1, now)  # whatever below it has not come is missing
                if defer:
                    self._extend_to(seq, now)
                else:
                    self._highest = seq
            elif not defer:
                self._fill(seq)
            if defer:
                stats.deferred += 1  # the agent has it on disk: backfill fetches it when there is room
                return
            self._buffer[seq] = message
            self._check.keep(message)
            self._buffer_bytes += len(message.data)
            if live:
                stats.received_live += 1
            else:
                stats.received_backfill += 1
            stats.buffered = len(self._buffer)
            if seq == self._next_seq:
                self._cond.notify_all()

    def _extend_to(self, seq: int, now: float) -> None:
        """Messages up to `seq` exist; those above the highest known up to it are missing. Lock held."""
        if seq <= self._highest:
            return
        start = max(self._highest + 1, self._next_seq)
        self._highest = seq
        if start > seq:
            return
        if self._gaps and self._gaps[-1].last == start - 1:
            self._gaps[-1].last = seq  # one run of missing messages, asked for as one
        else:
            self._gaps.append(_Gap(start, seq, now, next_try=now + self.config.reorder_window_s))
            self._stats.gaps += 1
        self._count_pending()

    def _fill(self, seq: int) -> None:
        """`seq` arrived: take it out of its gap. Lock held."""
        for i, gap in enumerate(self._gaps):
            if gap.first <= seq <= gap.last:
                pieces = [p for p in (replace(gap, last=seq - 1), replace(gap, first=seq + 1)) if p.first <= p.last]
                self._gaps[i:i + 1] = pieces
                break
        self._count_pending()

    def _count_pending(self) -> None:
        self._stats.pending = sum(g.last - g.first + 1 for g in self._gaps)

    def _on_end_sample(self, sample) -> None:
        try:
            self._set_end(CaptureEnd.from_bytes(sample.payload.to_bytes(), self._key))
        except UnauthenticatedError as error:
            self._unauthenticated(str(error))
        except ValueError as error:
            with self._cond:
                self._stats.bad_samples += 1
                self._stats.last_error = f"end of capture: {error}"

    def _set_end(self, end: CaptureEnd) -> None:
        if not self._same_capture(end.capture_id):
            return
        with self._cond:
            if self._stats.end_message_count is not None:
                if end != self._end:
                    self._stats.rejected_ends += 1
                return
            if end.message_count <= self._highest:
                self._stats.rejected_ends += 1
                log.error("robot %s: ignored an end at %d messages: seq %d was already received", self.config.robot,
                          end.message_count, self._highest)
                return
            self._end = end
            self._stats.end_message_count = end.message_count
            if self._next_seq is None:
                self._next_seq = end.message_count  # nothing was received: nothing to deliver
            if end.message_count > 0:
                self._extend_to(end.message_count - 1, time.monotonic())
            self._cond.notify_all()
        log.info("robot %s: capture ended with %d messages", self.config.robot, end.message_count)

    def _on_token(self, sample) -> None:
        import zenoh

        present = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if present == self._stats.robot_present:
                return
            self._stats.robot_present = present
            self._stats.robot_arrivals += present
            self._stats.robot_departures += not present
            self._last_presence_change = time.monotonic()
        log.info("robot %s %s", self.config.robot, "is reachable" if present else "went away")
        if self._on_presence is not None:
            self._on_presence(present)

    # backfill (worker thread) ------------------------------------------------------------
    def _run_backfill(self) -> None:
        last = time.monotonic()
        next_end_query = 0.0
        try:
            while True:
                with self._cond:
                    if self._closed or self._finished:
                        return
                    self._cond.wait(_TICK_S)
                    now = time.monotonic()
                    request = self._plan(now, now - last)
                    ask_end = (self._stats.end_message_count is None and now >= next_end_query
                               and now - max(self._last_sample, self._started_at) >= self.config.end_query_interval_s)
                last = now
                if request is not None:
                    self._backfill(*request)
                if ask_end:
                    next_end_query = time.monotonic() + self.config.end_query_interval_s
                    self._query_end()
        except BaseException as error:  # surface it to the consumer rather than stall silently
            log.exception("backfill for robot %s failed", self.config.robot)
            with self._cond:
                self._error = error
                self._cond.notify_all()

    def _plan(self, now: float, elapsed_s: float) -> tuple[int, int] | None:
        """Age the gaps, give up the overdue ones, end a stream whose robot is gone; the range to ask for next. Lock held."""
        config, stats = self.config, self._stats
        if not self._stats.end_message_count and self._last_sample == 0.0 and config.start_timeout_s \
                and now - self._started_at > config.start_timeout_s:
            self._error = TimeoutError(
                f"nothing arrived from robot {config.robot} within {config.start_timeout_s} s (subscribed to "
                f"{robot_key_expr(config.robot)}, Zenoh {config.zenoh.mode} mode, connect {config.zenoh.connect or 'none'}); "
                "is the agent streaming (stream.enabled) under that robot name, and can this host reach it?")
            self._cond.notify_all()
            return None
        quiet_since = max(self._last_sample, self._last_presence_change, self._started_at)
        received = self._last_sample > 0 or stats.received_backfill > 0  # a capture only backfilled counts too
        gone = not stats.robot_present and received and now - quiet_since > config.end_of_stream_timeout_s
        if gone and stats.end_message_count is None and not stats.ended_without_announcement:
            self._give_up(self._gaps, f"robot {config.robot} gone for {config.end_of_stream_timeout_s} s")
            stats.ended_without_announcement = True
            log.error("robot %s: stream ended without an end-of-capture announcement", config.robot)
            self._cond.notify_all()
            return None
        if gone and self._gaps:  # it announced its end, then went away before backfill caught up
            self._give_up(self._gaps, f"robot {config.robot} went away before they were backfilled "
                                      f"(gone for {config.end_of_stream_timeout_s} s)")
            return None
        if (stats.end_message_count is None and self._capture_id is not None and not stats.ended_without_announcement
                and now - self._other_capture_at < 1.0
                and now - max(self._last_own, self._started_at) > config.superseded_after_s):
            stats.superseded_by = self._other_capture_id
            self._give_up(self._gaps, f"the agent restarted (capture {self._other_capture_id:016x}): the rest of "
                                      "this capture is only in the robot's files")
            stats.ended_without_announcement = True
            log.error("robot %s: capture %016x ended without an announcement: the agent started capture %016x",
                      config.robot, self._capture_id, self._other_capture_id)
            self._cond.notify_all()
            return None
        if stats.robot_present:
            overdue = []
            for gap in self._gaps:
                if now - gap.noticed >= config.reorder_window_s:
                    gap.reachable_open_s += elapsed_s
                    if gap.reachable_open_s >= config.gap_give_up_s:
                        overdue.append(gap)
            self._give_up(overdue, f"not backfilled within {config.gap_give_up_s} s of the robot being reachable")
        full = self._buffer_bytes >= config.max_buffer_bytes
        for gap in self._gaps[:1] if full else self._gaps:  # when full, only what unblocks delivery
            if now >= gap.next_try:
                gap.next_try = now + config.backfill_query_timeout_s  # until this query is answered
                return gap.first, min(gap.last, gap.first + config.backfill_batch_messages - 1)
        return None

    def _give_up(self, gaps: list[_Gap], reason: str) -> None:
        for gap in list(gaps):
            lost = LostRange(gap.first, gap.last, reason)
            self._stats.lost.append(lost)
            self._gaps.remove(gap)
            log.error("robot %s: gave up messages %d..%d (%d): %s", self.config.robot, gap.first, gap.last, lost.count, reason)
        self._stats.lost.sort(key=lambda r: r.first_seq)
        self._count_pending()
        self._cond.notify_all()

    def _backfill(self, first: int, last: int) -> None:
        import zenoh

        selector = f"{backfill_key(self.config.robot)}?{BackfillRequest(first_seq=first, last_seq=last).to_parameters()}"
        with self._cond:
            self._stats.backfill_queries += 1
            before = self._stats.received_backfill
        replies = self._session.get(
            selector, accept_replies=zenoh.ReplyKeyExpr.ANY, consolidation=zenoh.ConsolidationMode.NONE,
            target=zenoh.QueryTarget.ALL, congestion_control=zenoh.CongestionControl.BLOCK,
            timeout=self.config.backfill_query_timeout_s, cancellation_token=self._cancel)
        for reply in replies:
            if reply.ok is not None:
                message = self._read(reply.ok)
                if message is not None:
                    self._accept(message, live=False)
            else:
                error = reply.err.payload.to_string()
                with self._cond:
                    self._stats.backfill_errors += 1
                    self._stats.last_error = f"backfill {first}..{last}: {error}"
                log.warning("robot %s: backfill %d..%d answered %s", self.config.robot, first, last, error)
        now = time.monotonic()
        with self._cond:
            progressed = self._stats.received_backfill > before
            for gap in self._gaps:
                if gap.first <= last and gap.last >= first:  # what is left of the asked range
                    gap.backoff_s = 0.0 if progressed else min(
                        max(gap.backoff_s * 2, self.config.backfill_retry_initial_s), self.config.backfill_retry_max_s)
                    gap.next_try = now + gap.backoff_s
                elif gap.next_try > now + self.config.backfill_retry_max_s:
                    gap.next_try = now  # planned while this query ran

    def _query_end(self) -> None:
        for reply in self._session.get(end_of_capture_key(self.config.robot), timeout=self.config.end_query_interval_s,
                                       cancellation_token=self._cancel):
            if reply.ok is not None:
                self._on_end_sample(reply.ok)

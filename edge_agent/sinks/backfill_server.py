"""The agent's backfill and end-of-capture queryables (shared/stream.py), answered from the
`BackfillStore` (edge_agent/sinks/backfill.py).

`BackfillServer` declares the queryable on `backfill_key(robot)` and answers in a thread of its
own (never in Zenoh's callback, so a long answer delays no other traffic): one reply per stored
message in the range, in sequence order, on the topic's data key with its CDR payload and its
signed `StreamAttachment`. Bad parameters, or a query that does not accept replies on other
keys, get an error reply that says what is wrong. It also answers `end_of_capture_key(robot)`.
"""

from __future__ import annotations

import heapq
import logging
import os
import threading
from dataclasses import dataclass
from typing import Optional

from edge_agent.sinks.backfill import BackfillStore
from shared.stream import BackfillRequest, StreamAttachment, backfill_key, end_of_capture_key
from shared.topics import zenoh_key

log = logging.getLogger(__name__)


@dataclass
class BackfillServerStats:
    """What the queryables have answered."""

    queries: int = 0
    """Backfill queries answered with data (possibly none)."""
    messages: int = 0
    """Messages sent in backfill replies."""
    bad_queries: int = 0
    """Queries answered with an error reply (bad parameters, replies restricted to the query's key)."""
    truncated: int = 0
    """Queries answered only in part (BackfillConfig.max_query_messages / max_query_bytes)."""
    busy: int = 0
    """Queries refused because max_pending_queries were already waiting."""
    failures: int = 0
    """Queries whose answer broke off (store or Zenoh error, or the server closing)."""


def _requested_span(parameters: str) -> float:
    """How many messages a query asks for, as far as its parameters say (a log-time range or bad
    parameters: unbounded); used to answer narrow queries first."""
    try:
        request = BackfillRequest.from_parameters(parameters)
    except (ValueError, KeyError):
        return 0.0  # answered at once with an error
    if request.first_seq is None:
        return float("inf")
    return float(request.last_seq - request.first_seq + 1)


class BackfillServer:
    """The backfill and end-of-capture queryables of one robot, answered by one worker thread.

    Limits, so that no querier can take the robot's resources from the recording, nor the
    service from a backend filling a short gap: each answer is capped
    (`BackfillConfig.max_query_messages`, `max_query_bytes`); waiting queries are answered
    narrowest range first (a backend asks for short gaps; a whole-capture query waits) and at most
    `max_pending_queries` wait (the widest is told 'busy'); the worker runs at a lower CPU priority (Zenoh gives replies the
    query's priority), and `close` stops an answer in progress at its next reply.
    """

    def __init__(self, session, robot: str, store: BackfillStore, key: Optional[bytes] = None) -> None:
        self.robot = robot
        self.store = store
        self.config = store.config
        self.stats = BackfillServerStats()
        self._key = key
        self._backfill_key = backfill_key(robot)
        self._end_key = end_of_capture_key(robot)
        self._waiting: list[tuple[float, int, object]] = []  # heap of (requested span, arrival, query)
        self._arrivals = 0
        self._wake = threading.Condition()
        self._stop = threading.Event()
        # Zenoh's callback only hands the query over: answering may read the disk for seconds.
        self._queryables = [session.declare_queryable(key_expr, self._receive) for key_expr in (self._backfill_key, self._end_key)]
        self._thread = threading.Thread(target=self._serve, name=f"backfill {robot}", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop answering: waiting queries are dropped, an answer in progress stops at its next reply."""
        self._stop.set()
        for queryable in self._queryables:
            try:
                queryable.undeclare()
            except Exception:  # the session may already be closed
                pass
        with self._wake:
            dropped, self._waiting = self._waiting, []
            self._wake.notify_all()
        for _, _, query in dropped:
            query.drop()
        self._thread.join(timeout=timeout_s)
        if self._thread.is_alive():
            log.error("backfill worker still busy %.1f s after close; leaving it to finish in the background", timeout_s)

    def _receive(self, query) -> None:
        """Zenoh's callback: hand over, or refuse at once when too many wait."""
        if self._stop.is_set():
            query.drop()
            return
        span = 0.0 if str(query.key_expr) == self._end_key else _requested_span(str(query.parameters))
        refused = None
        with self._wake:
            self._arrivals += 1
            heapq.heappush(self._waiting, (span, self._arrivals, query))
            if len(self._waiting) > self.config.max_pending_queries:
                widest = max(self._waiting)
                self._waiting.remove(widest)
                heapq.heapify(self._waiting)
                refused = widest[2]
            self._wake.notify_all()
        if refused is not None:
            self.stats.busy += 1
            try:
                with refused:
                    refused.reply_err(f"{self.robot} backfill is busy ({self.config.max_pending_queries} narrower queries "
                                      "waiting): ask again later, or for a shorter range")
            except Exception as error:
                log.debug("busy reply failed: %s", error)

    def _serve(self) -> None:
        if self.config.worker_niceness and hasattr(os, "setpriority"):
            try:  # Linux: a thread's nice value is its own
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), os.getpriority(os.PRIO_PROCESS, 0)
                               + self.config.worker_niceness)
            except OSError as error:
                log.debug("could not lower the backfill thread's priority: %s", error)
        while True:
            with self._wake:
                while not self._waiting and not self._stop.is_set():
                    self._wake.wait()
                if self._stop.is_set():
                    return
                _, _, query = heapq.heappop(self._waiting)
            try:
                with query:
                    if self._stop.is_set():
                        continue  # closing: the querier's timeout tells it
                    self._answer(query)
            except Exception:
                self.stats.failures += 1
                log.exception("answering %s failed", query.selector)

    def _answer(self, query) -> None:
        import zenoh

        key = str(query.key_expr)
        if key == self._end_key:
            end = self.store.capture_end
            if end is None:
                query.reply_err(f"{self.robot} is still recording: {self.store.message_count} messages so far")
            else:
                query.reply(self._end_key, end.to_bytes(self._key))
            return
        if query.accepts_replies() != zenoh.ReplyKeyExpr.ANY:
            self.stats.bad_queries += 1
            query.reply_err(f"backfill replies come on each topic's data key, not on {self._backfill_key}: query with "
                            "accept_replies=ReplyKeyExpr.ANY (and consolidation=ConsolidationMode.NONE)")
            return
        try:
            request = BackfillRequest.from_parameters(str(query.parameters))
        except (ValueError, KeyError) as error:
            self.stats.bad_queries += 1
            message = error.args[0] if isinstance(error, KeyError) and error.args else str(error)
            query.reply_err(f"bad backfill request {str(query.parameters)!r}: {message}")
            return
        self.stats.queries += 1
        sent = sent_bytes = 0
        for message in self.store.messages(request):
            if self._stop.is_set():
                self.stats.failures += 1
                return
            if sent >= self.config.max_query_messages or (sent and sent_bytes + len(message.cdr) > self.config.max_query_bytes):
                self.stats.truncated += 1
                query.reply_err(f"answer truncated after {sent} messages ({sent_bytes} bytes, the agent's limit): "
                                f"ask again from seq {message.seq}")
                return
            attachment = StreamAttachment.signed(self._key, self.store.capture_id, message.seq, message.log_time_ns,
                                                 message.topic.name, message.cdr)
            query.reply(zenoh_key(self.robot, message.topic), message.cdr, attachment=attachment.to_bytes())
            sent += 1
            sent_bytes += len(message.cdr)
            self.stats.messages += 1

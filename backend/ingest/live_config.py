"""What `rag3dsg live` follows and how hard it tries (LiveSourceConfig), and what the stream did
(LiveSourceStats, LostRange): the typed face of backend/ingest/live_source.py."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import tyro

from shared.capture.provenance import LostSpan
from shared.topics import validate_robot_name
from shared.zenoh_session import ZenohConfig
from shared.errors import ConfigError


@dataclass
class LiveSourceConfig:
    """Which robot to follow over Zenoh, and how hard to try for every message."""

    robot: Annotated[str, tyro.conf.arg(aliases=("--robot",))] = "scout"
    """Robot name: its chunk in the Zenoh keys (rag3dsg/<robot>/...), as the agent's robot."""
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    """How to reach the robot: peer mode on the LAN, or client mode through a router; TLS and
    access control go in zenoh.extra_json5 (e.g. "transport/link/tls/root_ca_certificate")."""
    from_start: bool = True
    """Deliver the capture from its first message (backfilling what was sent before this source
    started); False: from the first message received."""
    reorder_window_s: float = 0.3
    """How long a missing sequence number may be late (images travel at a lower priority, so
    messages overtake them) before it is a gap and backfill asks for it, seconds."""
    max_buffer_bytes: int = 256 * 1024 * 1024
    """Bytes of messages held waiting for a gap to fill or for the consumer; beyond it new live
    messages are left to backfill (from the agent's disk) instead of held in memory."""
    backfill_batch_messages: int = 200
    """Most messages asked for in one backfill query (a long gap is fetched in several)."""
    backfill_query_timeout_s: float = 10.0
    """How long one backfill query may take to deliver its replies, seconds."""
    backfill_retry_initial_s: float = 0.25
    """Wait before asking again for a gap a query did not fill, seconds (doubled per try)."""
    backfill_retry_max_s: float = 4.0
    """Longest wait between tries for one gap, seconds."""
    gap_give_up_s: float = 30.0
    """A gap is given up (and reported) after this many seconds open while the robot was reachable."""
    end_query_interval_s: float = 1.0
    """With no data for this long and no end announced yet, ask the agent whether the capture
    ended (in case its announcement was missed), seconds; also the interval between such asks."""
    end_of_stream_timeout_s: float = 60.0
    """End the stream once the robot has been gone and silent this long: without an end announcement,
    or with one but messages still to backfill (those are given up and reported), seconds."""
    start_timeout_s: float = 0.0
    """Raise TimeoutError when nothing arrives from the robot within this many seconds; 0 = wait forever."""
    superseded_after_s: float = 10.0
    """When another capture of the robot keeps arriving and nothing of this one has for this long,
    the agent was restarted: what is missing now is only on the robot's disk, so it is given up
    (reported) and the stream ends, seconds."""
    ignore_captures: list[str] = field(default_factory=list)
    """Capture ids (hex, as stream.json's `capture` gives them) never to follow: captures already received
    (rag3dsg serve passes those it has, so a lingering agent's finished capture is not taken again)."""
    key_file: str = ""
    """The robot's stream key (the agent's stream.key_file): only messages and ends tagged with it
    are accepted. Empty: nothing can be authenticated, so a peer that injects messages is only
    detected (the run is then not complete), not kept out."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        validate_robot_name(self.robot)
        for name in ("reorder_window_s", "backfill_retry_initial_s", "start_timeout_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{owner}.{name} must be >= 0 seconds, got {getattr(self, name)!r}")
        for name in ("backfill_query_timeout_s", "backfill_retry_max_s", "gap_give_up_s", "end_query_interval_s",
                     "end_of_stream_timeout_s", "superseded_after_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{owner}.{name} must be > 0 seconds, got {getattr(self, name)!r}")
        for text in self.ignore_captures:
            try:
                if not 0 <= int(str(text), 16) < 2**64:
                    raise ValueError
            except ValueError:
                raise ConfigError(f"{owner}.ignore_captures: {text!r} is not a 64-bit capture id in hex") from None
        for name in ("max_buffer_bytes", "backfill_batch_messages"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{owner}.{name} must be an integer >= 1, got {value!r}")


LostRange = LostSpan
"""Messages the source gave up on (reported, then skipped): the same record the received capture
keeps in its metadata.yaml (shared/capture/provenance.py)."""


@dataclass
class LiveSourceStats:
    """What the stream did so far (a snapshot: `ZenohLiveSource.snapshot()`)."""

    received_live: int = 0
    """Messages kept from the live subscription."""
    received_backfill: int = 0
    """Messages kept from backfill replies."""
    duplicates: int = 0
    """Messages that arrived again (already held or delivered) and were ignored."""
    deferred: int = 0
    """Live messages not held because the buffer was full (fetched later by backfill)."""
    delivered: int = 0
    """Messages handed to the consumer, in sequence order."""
    gaps: int = 0
    """Runs of missing sequence numbers noticed (most are reordering and fill within reorder_window_s)."""
    pending: int = 0
    """Sequence numbers missing now (awaited live or from backfill)."""
    buffered: int = 0
    """Messages held now, waiting for a lower one."""
    backfill_queries: int = 0
    """Backfill queries sent."""
    backfill_errors: int = 0
    """Error replies to backfill queries."""
    bad_samples: int = 0
    """Samples that could not be read (bad key, missing or malformed attachment)."""
    capture_id: int | None = None
    """The capture being followed: the id its first message or end carried."""
    other_capture: int = 0
    """Messages and ends of another capture of the robot (a restarted agent), ignored."""
    ignored_capture: int = 0
    """Messages and ends of a capture in LiveSourceConfig.ignore_captures, ignored."""
    superseded_by: int | None = None
    """The capture id of the robot's next capture, when the stream ended because the agent restarted."""
    unauthenticated: int = 0
    """Messages and ends whose tag did not verify with the stream key (forged, or another key), ignored."""
    conflicts: int = 0
    """Sequence numbers that arrived twice with different contents (someone injected messages;
    which copy is the robot's cannot be told without a stream key)."""
    rejected_ends: int = 0
    """End announcements contradicted by messages already received (fewer messages than seen), ignored."""
    beyond_end: int = 0
    """Messages of the capture numbered at or past its announced end (the end was forged or wrong)."""
    end_verified: bool | None = None
    """Whether the delivered messages' count, per-topic counts and digest equal the end's; None until the stream finishes."""
    last_error: str = ""
    """The latest such problem, for the log."""
    lost: list[LostRange] = field(default_factory=list)
    """Ranges given up, in order."""
    robot_present: bool = False
    """The robot's liveliness token is seen now."""
    robot_arrivals: int = 0
    """Times the token appeared."""
    robot_departures: int = 0
    """Times it disappeared (a link cut, or the agent stopping)."""
    end_message_count: int | None = None
    """The capture's message count from the agent's end announcement; None until it comes."""
    ended_without_announcement: bool = False
    """The stream ended because the robot stayed gone, not because the agent said so."""

    @property
    def lost_messages(self) -> int:
        return sum(r.count for r in self.lost)

    @property
    def complete(self) -> bool:
        """The consumer got exactly the capture the agent announced: every message, in order, the
        same bytes (digest), nothing contradicting the end, nothing ambiguous."""
        return (self.end_verified is True and not self.lost and not self.ended_without_announcement
                and not self.conflicts and not self.beyond_end)

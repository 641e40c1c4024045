"""Pairing two stamped streams (colour and depth) by nearest stamp, in whatever order they arrive.

The one rule both sides apply: the edge agent pairs frames as the sensors deliver them
(edge_agent.sync.pairing) and the backend pairs the messages of a recorded or streamed capture
(backend.ingest.capture_reader), so a capture's frames are paired the same way on both sides.

Candidates are (colour, depth) pairs within the bound of each other. They are taken in order of
increasing |delta| (so each frame gets its nearest partner that is not nearer to another frame),
and a pair is committed only once no later arrival could beat it: the depth stream has been
seen past colour + |delta| and the colour stream past depth + |delta|. That assumes each stream
arrives in its own stamp order; the two streams may interleave arbitrarily. A frame that can no
longer find a partner (the other stream has moved past it by more than the bound) is dropped and
counted; so is the oldest frame of a stream whose buffer is full.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

C = TypeVar("C")
D = TypeVar("D")


@dataclass
class StampPairCounts:
    """What a StampPairer did with the frames pushed so far."""

    pairs: int = 0
    """Pairs produced."""
    color_unmatched: int = 0
    """Colour frames dropped because no depth frame came within the bound."""
    depth_unmatched: int = 0
    """Depth frames dropped because no colour frame came within the bound."""
    color_overflow: int = 0
    """Colour frames dropped because the colour buffer was full."""
    depth_overflow: int = 0
    """Depth frames dropped because the depth buffer was full."""


class StampPairer(Generic[C, D]):
    """Push (stamp, item) for each stream as it arrives; each push returns the pairs it completed
    as (colour item, depth item, depth stamp - colour stamp) in colour-stamp order."""

    def __init__(self, max_delta_ns: int, max_buffered: int) -> None:
        if max_delta_ns <= 0:
            raise ValueError(f"the pairing bound must be positive nanoseconds, got {max_delta_ns!r}")
        if max_buffered < 1:
            raise ValueError(f"max_buffered must be at least 1, got {max_buffered!r}")
        self.max_delta_ns = int(max_delta_ns)
        self.max_buffered = int(max_buffered)
        self._colors: list[tuple[int, C]] = []
        self._depths: list[tuple[int, D]] = []
        self._latest_color_ns: int | None = None
        self._latest_depth_ns: int | None = None
        self.counts = StampPairCounts()

    @property
    def buffered(self) -> tuple[int, int]:
        """(colour, depth) frames waiting for a partner."""
        return len(self._colors), len(self._depths)

    def waiting_color_stamps(self) -> list[int]:
        """Stamps of the colour frames still waiting for a partner (neither paired nor dropped)."""
        return [stamp for stamp, _ in self._colors]

    def push_color(self, stamp: int, item: C) -> list[tuple[C, D, int]]:
        self._latest_color_ns = stamp if self._latest_color_ns is None else max(self._latest_color_ns, stamp)
        self._insert(self._colors, stamp, item)
        if len(self._colors) > self.max_buffered:
            self._colors.pop(0)
            self.counts.color_overflow += 1
        return self._match(final=False)

    def push_depth(self, stamp: int, item: D) -> list[tuple[C, D, int]]:
        self._latest_depth_ns = stamp if self._latest_depth_ns is None else max(self._latest_depth_ns, stamp)
        self._insert(self._depths, stamp, item)
        if len(self._depths) > self.max_buffered:
            self._depths.pop(0)
            self.counts.depth_overflow += 1
        return self._match(final=False)

    def flush(self) -> list[tuple[C, D, int]]:
        """End of stream: pair what can be paired now, count the rest as unmatched, empty the buffers."""
        pairs = self._match(final=True)
        self.counts.color_unmatched += len(self._colors)
        self.counts.depth_unmatched += len(self._depths)
        self._colors.clear()
        self._depths.clear()
        return pairs

    # internals ------------------------------------------------------------------------
    @staticmethod
    def _insert(buffer: list, stamp: int, item) -> None:
        index = len(buffer)
        while index > 0 and buffer[index - 1][0] > stamp:
            index -= 1
        buffer.insert(index, (stamp, item))

    def _match(self, final: bool) -> list[tuple[C, D, int]]:
        candidates = sorted(
            (abs(d_stamp - c_stamp), c_stamp, ci, di)
            for ci, (c_stamp, _) in enumerate(self._colors)
            for di, (d_stamp, _) in enumerate(self._depths)
            if abs(d_stamp - c_stamp) <= self.max_delta_ns
        )
        used_c: set = set()
        used_d: set = set()
        undecided_c: set = set()
        undecided_d: set = set()
        committed: list[tuple[int, int]] = []
        for delta, c_stamp, ci, di in candidates:
            if ci in used_c or di in used_d or ci in undecided_c or di in undecided_d:
                continue
            d_stamp = self._depths[di][0]
            settled = final or (self._latest_depth_ns >= c_stamp + delta and self._latest_color_ns >= d_stamp + delta)
            if settled:
                used_c.add(ci)
                used_d.add(di)
                committed.append((ci, di))
            else:
                # A nearer partner may still arrive for either frame: decide both later.
                undecided_c.add(ci)
                undecided_d.add(di)
        pairs = [(self._colors[ci][1], self._depths[di][1], self._depths[di][0] - self._colors[ci][0])
                 for ci, di in sorted(committed)]
        self.counts.pairs += len(pairs)
        self._colors = [entry for i, entry in enumerate(self._colors) if i not in used_c]
        self._depths = [entry for i, entry in enumerate(self._depths) if i not in used_d]
        if not final:
            self._drop_hopeless()
        return pairs

    def _drop_hopeless(self) -> None:
        """Drop frames that no buffered or future frame of the other stream can pair with."""
        def hopeless(stamp: int, others: list, latest_other: int | None) -> bool:
            if latest_other is None or latest_other <= stamp + self.max_delta_ns:
                return False
            return not any(abs(o - stamp) <= self.max_delta_ns for o, _ in others)

        keep_c = [e for e in self._colors if not hopeless(e[0], self._depths, self._latest_depth_ns)]
        keep_d = [e for e in self._depths if not hopeless(e[0], self._colors, self._latest_color_ns)]
        self.counts.color_unmatched += len(self._colors) - len(keep_c)
        self.counts.depth_unmatched += len(self._depths) - len(keep_d)
        self._colors, self._depths = keep_c, keep_d

"""Pair colour and depth frames by capture stamp, in whatever order they arrive.

The rule is shared.stamp_pairer's (the backend's capture reader applies the same one to a recorded
capture): nearest stamps first, a pair committed once no later arrival could beat it, frames
that can no longer find a partner dropped and counted. Dropping here only means "not paired":
the recorder writes every colour and depth frame it gets on its own topic.
"""

from __future__ import annotations

from dataclasses import dataclass

from edge_agent.sensors.base import ColorFrame, DepthFrame
from shared.stamp_pairer import StampPairCounts, StampPairer
from shared.timeutil import seconds_to_ns
from shared.errors import ConfigError


@dataclass
class PairingConfig:
    """How colour and depth frames are paired."""

    max_pair_delta_s: float = 0.05
    """Largest |colour stamp - depth stamp| of a pair, seconds (the paper's bound is 50 ms)."""
    max_buffered: int = 8
    """Unpaired frames kept per stream; beyond this the oldest is dropped (and counted)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if not self.max_pair_delta_s > 0:
            raise ConfigError(f"{owner}.max_pair_delta_s must be positive, got {self.max_pair_delta_s!r}")
        if self.max_buffered < 1:
            raise ConfigError(f"{owner}.max_buffered must be at least 1, got {self.max_buffered!r}")


@dataclass
class RgbdPair:
    """A colour frame and the depth frame nearest to it in capture time."""

    color: ColorFrame
    depth: DepthFrame
    delta_ns: int
    """depth stamp - colour stamp, ns (within the pairing bound)."""


PairingStats = StampPairCounts
"""Counters for the health report (pairs, unmatched and overflowed frames per stream)."""


def _stamp(frame: ColorFrame | DepthFrame) -> int:
    if frame.stamp_ns is None:
        raise ValueError(f"{type(frame).__name__} {frame.frame_number} has no host stamp_ns; map its device stamp "
                         "to host time (edge_agent.sync.clock) before pairing")
    return int(frame.stamp_ns)


class ColorDepthPairer:
    """Push colour and depth frames as they arrive; each push returns the pairs it completed."""

    def __init__(self, config: PairingConfig | None = None):
        self.config = config or PairingConfig()
        self._pairer: StampPairer[ColorFrame, DepthFrame] = StampPairer(
            int(seconds_to_ns(float(self.config.max_pair_delta_s))), self.config.max_buffered)
        self.stats: PairingStats = self._pairer.counts

    @property
    def buffered(self) -> tuple[int, int]:
        """(colour, depth) frames waiting for a partner."""
        return self._pairer.buffered

    def push_color(self, frame: ColorFrame) -> list[RgbdPair]:
        return self._wrap(self._pairer.push_color(_stamp(frame), frame))

    def push_depth(self, frame: DepthFrame) -> list[RgbdPair]:
        return self._wrap(self._pairer.push_depth(_stamp(frame), frame))

    def push(self, frame: ColorFrame | DepthFrame) -> list[RgbdPair]:
        if isinstance(frame, ColorFrame):
            return self.push_color(frame)
        if isinstance(frame, DepthFrame):
            return self.push_depth(frame)
        raise ValueError(f"ColorDepthPairer takes ColorFrame or DepthFrame, got {type(frame).__name__}")

    def flush(self) -> list[RgbdPair]:
        """End of stream: pair what can be paired now, count the rest as unmatched, empty the buffers."""
        return self._wrap(self._pairer.flush())

    @staticmethod
    def _wrap(pairs: list) -> list[RgbdPair]:
        return [RgbdPair(color, depth, delta) for color, depth, delta in pairs]

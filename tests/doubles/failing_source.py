"""Test double: a sensor source whose device is there when the agent checks (require_present
passes) but whose start() raises the error it was given, as a camera unplugged in between would."""

from __future__ import annotations

from edge_agent.sensors.base import SampleCallback, SensorSource


class FailingToStart(SensorSource):
    """start() raises `error`; stop() records that it was called."""

    name = "failing-to-start"

    def __init__(self, error: BaseException) -> None:
        super().__init__()
        self.error = error
        self.stopped = False

    def start(self, callback: SampleCallback) -> None:
        raise self.error

    def stop(self) -> None:
        self.stopped = True

"""`rag3dsg serve` starts a failed robot's run again while the robot is announced, with a growing
wait, and stops trying once it has gone. The runs are real `rag3dsg live` processes that fail at
start (their world file is missing); the robot's presence is fed to the service's loop directly,
as its liveliness subscriber would (no Zenoh session is opened: `step()` does not need one)."""

from __future__ import annotations

import io
import re
import time

from backend.serve.config import ServeConfig
from backend.serve.service import Serve
from tests.zenoh_util import wait_until


def serve(tmp_path, **overrides) -> tuple[Serve, io.StringIO]:
    config = ServeConfig(runs=tmp_path / "runs", world=tmp_path / "missing-world.json", **overrides)
    config.runs.mkdir()
    said = io.StringIO()
    return Serve(config, out=said), said


def step_until(service: Serve, condition, timeout_s: float = 60.0) -> bool:
    def stepped():
        service.step()
        return condition()
    return wait_until(stepped, timeout_s, interval_s=0.05)


def starts(said: io.StringIO) -> int:
    return len(re.findall(r"robot scout: run \S+ started", said.getvalue()))


def test_a_failed_run_is_started_again_with_a_doubling_wait_while_the_robot_is_announced(tmp_path):
    service, said = serve(tmp_path, retry_initial_s=0.2, retry_max_s=0.4)
    service._events.append(("scout", True))
    assert step_until(service, lambda: starts(said) >= 3), said.getvalue()
    text = said.getvalue()
    assert "1 failed run in a row; trying again in 0.2 s" in text and "2 failed runs in a row; trying again in 0.4 s" in text
    assert "run " in text and "failed: the run's process ended with exit code 2" in text
    service._events.append(("scout", False))  # gone: the run going now is the last one
    assert step_until(service, lambda: not service._active), said.getvalue()
    gone_at, count = time.monotonic(), starts(said)
    while time.monotonic() - gone_at < 1.0:  # more than the longest wait
        service.step()
        time.sleep(0.05)
    assert starts(said) == count and not service._retry_at


def test_with_retry_off_a_failed_run_waits_for_the_robots_next_appearance(tmp_path):
    service, said = serve(tmp_path, retry_initial_s=0.0)
    service._events.append(("scout", True))
    # (The run's path holds the test's name, "..._a_failed_...": match the line that says it failed.)
    assert step_until(service, lambda: "failed: the run's process ended" in said.getvalue()), said.getvalue()
    until = time.monotonic() + 1.0
    while time.monotonic() < until:
        service.step()
        time.sleep(0.05)
    assert starts(said) == 1 and "trying again" not in said.getvalue()
    service._events.extend([("scout", False), ("scout", True)])  # it comes back: a new session
    assert step_until(service, lambda: starts(said) == 2), said.getvalue()


def test_after_retry_limit_failures_in_a_row_the_robot_waits_for_its_next_appearance(tmp_path):
    """Each failed run keeps its own copy of what it received: retries without end would fill the disk."""
    service, said = serve(tmp_path, retry_initial_s=0.1, retry_max_s=0.1, retry_limit=2)
    service._events.append(("scout", True))
    assert step_until(service, lambda: "more than retry_limit 2" in said.getvalue()), said.getvalue()
    until = time.monotonic() + 1.0  # ten times the wait between retries
    while time.monotonic() < until:
        service.step()
        time.sleep(0.05)
    assert starts(said) == 3 and not service._retry_at and not service._active  # the first run and two retries
    assert "3 failed runs in a row, more than retry_limit 2; not starting it again until the robot next appears" in said.getvalue()
    service._events.extend([("scout", False), ("scout", True)])  # it comes back: a new session, and retries again
    assert step_until(service, lambda: said.getvalue().count("more than retry_limit 2") == 2), said.getvalue()
    assert starts(said) == 6

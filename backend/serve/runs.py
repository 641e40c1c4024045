"""The runs folder of `rag3dsg serve`: one directory per robot session, and what each run's
status.json (written by `rag3dsg live`, backend/live.py) says.

    RUNS/<robot>/<UTC start>/   capture/, graph.json, stream.json, status.json, live.log, ...
    RUNS/serve.json             the service now: robots present, their runs, the latest results
    RUNS/.serve/                each run's config as handed to its process (kept beside the run too)

A run's final `state` is complete, incomplete (the capture is not the agent's whole capture:
the robot went away for too long, the agent restarted, messages were lost), failed (the run's
process ended with an error or was killed) or interrupted (stopped before the graph was built).
Whatever state, the received capture is kept; only a run that received nothing is removed.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

from shared.atomic_file import atomic_path

log = logging.getLogger(__name__)

ACTIVE_STATES = ("receiving", "building")
FINAL_STATES = ("complete", "incomplete", "failed", "interrupted")


def utc_now() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


def new_run_dir(runs: Path, robot: str, start: dt.datetime) -> Path:
    """RUNS/<robot>/<start as 2026-12-24T01-02-03Z>, with -2, -3, ... if that exists (never reused)."""
    base = runs / robot / start.strftime("%Y-%m-%dT%H-%M-%SZ")
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def read_json(path: Path) -> dict | None:
    """The JSON object in `path`, or None when it is missing or unreadable (a run that died early)."""
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def write_json(path: Path, value: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(value, indent=1) + "\n", encoding="utf-8")


def update_status(run_dir: Path, **changes) -> dict:
    """Rewrite RUN/status.json with `changes` applied (created if missing); returns the new record."""
    record = read_json(run_dir / "status.json") or {}
    record.update(changes, updated=utc_now().isoformat(timespec="seconds"))
    write_json(run_dir / "status.json", record)
    return record


def _alive(pid: object) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's process has that pid now; do not claim the run
    return True


@dataclass
class PastRuns:
    """What an earlier service left in the runs folder."""

    complete_captures: dict[str, set[str]]
    """Per robot, the capture ids (hex) already received whole: never followed again."""
    interrupted: list[Path]
    """Runs left receiving or building by a service that stopped, now marked interrupted."""


def scan_runs(runs: Path) -> PastRuns:
    """Read every RUNS/<robot>/<start>/status.json; mark the runs an earlier service left active
    (their process is gone) as interrupted."""
    complete: dict[str, set[str]] = {}
    interrupted: list[Path] = []
    for status_path in sorted(Path(runs).glob("*/*/status.json")):
        run_dir, record = status_path.parent, read_json(status_path)
        if record is None:
            continue
        robot = run_dir.parent.name
        if record.get("state") == "complete" and record.get("capture"):
            complete.setdefault(robot, set()).add(str(record["capture"]))
        elif record.get("state") in ACTIVE_STATES and not _alive(record.get("pid")):
            update_status(run_dir, state="interrupted",
                          problem="rag3dsg serve stopped before this run ended; the capture received so far is kept")
            interrupted.append(run_dir)
    return PastRuns(complete, interrupted)


def received_nothing(run_dir: Path) -> bool:
    """The run kept no message (its stream.json says so): removing it loses nothing."""
    stream = read_json(run_dir / "stream.json")
    return stream is not None and stream.get("kept_messages") == 0 and not stream.get("delivered")


def describe_exit(code: int) -> str:
    if code < 0:
        import signal

        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit code {code}"

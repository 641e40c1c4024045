"""`rag3dsg serve`: follow every robot that announces itself, one `rag3dsg live` run per robot session.

    watch       a liveliness subscriber on rag3dsg/*/@alive (with history: robots already there count)
    start       a robot appears with no run going: a `rag3dsg live` process for it, out RUNS/<robot>/<start>/
                (its config in RUNS/.serve/ and saved in the run; its output in RUN/live.log and here)
    follow      the run maps live, keeps the received capture, waits for a robot that went away
                (source.end_of_stream_timeout_s, backfilling what it missed when it returns) and
                builds the graph when the capture ends (backend/live.py)
    finish      the process ends: complete, incomplete (kept and marked), or failed (kept and marked)
    next        the agent restarted under the same name (the run says superseded_by): a new run at once;
                a run that failed while its robot is still announced: a new run after retry_initial_s,
                doubled per failure in a row (retry_max_s at most, retry_limit times at most); otherwise
                the robot's next appearance starts the next run

Each run is a process of its own, so one robot's crash, memory or stuck provider never touches
another's run. Captures already received whole are never followed again (source.ignore_captures),
and a service that restarts marks the runs its predecessor left active as interrupted
(backend/serve/runs.py). SIGTERM or Ctrl-C stops every run (each closes its capture) and then the service.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TextIO

from backend.live import LiveConfig
from backend.serve.config import ServeConfig, check_robot_dir_name
from backend.serve.runs import (FINAL_STATES, describe_exit, new_run_dir, read_json, received_nothing, scan_runs,
                                update_status, utc_now, write_json)
from shared.config import save_config
from shared.errors import ConfigError
from shared.topics import ZENOH_PREFIX
from shared.zenoh_session import open_session

log = logging.getLogger(__name__)

@dataclass
class RobotRun:
    """One `rag3dsg live` process following one robot session."""

    robot: str
    run_dir: Path
    process: subprocess.Popen
    started: str
    relay: threading.Thread | None = None
    log_lines: list[str] = field(default_factory=list)
    """Output that came before the run directory existed (written to live.log once it does)."""


class Serve:
    """The service (see the module docstring); `run()` blocks until `stop` is set."""

    def __init__(self, config: ServeConfig, stop: threading.Event | None = None, out: TextIO | None = None) -> None:
        self.config = config
        self.runs = Path(config.runs)
        self.stop = stop or threading.Event()
        self.out = out if out is not None else sys.stdout
        self._events: deque[tuple[str, bool]] = deque()  # (robot, present) from Zenoh's thread
        self._present: dict[str, bool] = {}
        self._active: dict[str, RobotRun] = {}
        self._finished: list[dict] = []
        self._complete: dict[str, set[str]] = {}
        self._refused: set[str] = set()
        self._failures: dict[str, int] = {}  # failed runs in a row, per robot
        self._retry_at: dict[str, float] = {}  # when to start a failed robot's run again (time.monotonic)
        self._print_lock = threading.Lock()
        self._status_written: dict | None = None

    # the loop ------------------------------------------------------------------------------
    def run(self) -> None:
        self.runs.mkdir(parents=True, exist_ok=True)
        past = scan_runs(self.runs)
        self._complete = past.complete_captures
        for run_dir in past.interrupted:
            self.say(f"marked {run_dir} interrupted (an earlier service stopped during it)")
        session = self._open_session()
        if session is None:
            return  # stopped while the router could not be reached
        watcher = session.liveliness().declare_subscriber(f"{ZENOH_PREFIX}/*/@alive", self._on_token, history=True)
        who = ", ".join(self.config.robots) if self.config.robots else "every robot that announces itself"
        self.say(f"serving {who}; runs in {self.runs} (status: {self.runs / 'serve.json'}); Ctrl-C or SIGTERM stops")
        try:
            while not self.stop.wait(self.config.poll_s):
                self.step()
        finally:
            watcher.undeclare()
            self._stop_runs()
            session.close()
            self._write_service_status(force=True, stopped=True)

    def _open_session(self):
        """The Zenoh session, retried every few seconds while the router cannot be reached (it may start later)."""
        zenoh = self.config.source.zenoh
        told = False
        while not self.stop.is_set():
            try:
                return open_session(zenoh)
            except (ConfigError, ImportError):
                raise  # a bad setting or file: retrying will not help
            except Exception as error:  # noqa: BLE001 (Zenoh raises its own ZError)
                if not told:
                    self.say(f"cannot reach {', '.join(zenoh.connect) or 'the Zenoh network'} ({error}); "
                             "retrying every 2 s")
                    told = True
                self.stop.wait(2.0)
        return None

    def step(self) -> None:
        """Presence changes, finished runs, new runs, the status file: one pass."""
        while self._events:
            robot, present = self._events.popleft()
            was = self._present.get(robot, False)
            self._present[robot] = present
            if present and not was:
                self.say(f"robot {robot} appeared")
                self._retry_at.pop(robot, None)
                self._failures.pop(robot, None)  # retries count within one appearance (retry_limit)
                if robot not in self._active:
                    self._guarded(robot, "start a run", self._start, robot)
            elif was and not present:
                self.say(f"robot {robot} went away" + (" (its run waits for it)" if robot in self._active else ""))
        for robot, run in list(self._active.items()):
            if run.process.poll() is not None:
                del self._active[robot]
                record = self._guarded(robot, "settle its run", self._finish, run) or {"state": "failed"}
                if record.get("superseded_by") and self._present.get(robot):
                    self.say(f"robot {robot}: the agent restarted (capture {record['superseded_by']}); following it")
                    self._guarded(robot, "start a run", self._start, robot)
                elif record.get("state") == "complete":
                    self._failures.pop(robot, None)
                elif record.get("state") == "failed":
                    self._schedule_retry(robot)
        now = time.monotonic()
        for robot, due in list(self._retry_at.items()):
            if now >= due:
                del self._retry_at[robot]
                if self._present.get(robot) and robot not in self._active:
                    self.say(f"robot {robot}: starting its run again")
                    self._guarded(robot, "start a run", self._start, robot)
        self._guarded("-", "write serve.json", self._write_service_status)

    def _schedule_retry(self, robot: str) -> None:
        """A run of `robot` failed: start it again later, if it is still there (see ServeConfig.retry_initial_s)."""
        failures = self._failures[robot] = self._failures.get(robot, 0) + 1
        if not self.config.retry_initial_s or not self._present.get(robot):
            return
        if failures > self.config.retry_limit:
            self.say(f"robot {robot}: {failures} failed runs in a row, more than retry_limit {self.config.retry_limit}; "
                     "not starting it again until the robot next appears (each failed run keeps what it received; "
                     "see its live.log)")
            return
        delay = min(self.config.retry_initial_s * 2 ** (failures - 1), self.config.retry_max_s)
        self._retry_at[robot] = time.monotonic() + delay
        self.say(f"robot {robot}: {failures} failed run{'s' if failures > 1 else ''} in a row; "
                 f"trying again in {delay:g} s while it is announced")

    def _guarded(self, robot: str, what: str, action, *args):
        """`action(*args)`; an error is said and logged, never allowed to stop the service (the other robots)."""
        try:
            return action(*args)
        except Exception as error:  # noqa: BLE001 (one robot's problem must not end every robot's run)
            log.exception("robot %s: could not %s", robot, what)
            self.say(f"robot {robot}: could not {what}: {type(error).__name__}: {error}")
            return None

    def _on_token(self, sample) -> None:
        import zenoh

        parts = str(sample.key_expr).split("/")
        if len(parts) == 3 and parts[0] == ZENOH_PREFIX and parts[2] == "@alive":
            self._events.append((parts[1], sample.kind == zenoh.SampleKind.PUT))

    # one run -------------------------------------------------------------------------------
    def _refuse(self, robot: str, why: str) -> None:
        if robot not in self._refused:
            self._refused.add(robot)
            self.say(f"robot {robot} not followed: {why}")

    def _start(self, robot: str) -> None:
        config = self.config
        try:
            check_robot_dir_name(robot)
        except ConfigError as error:
            return self._refuse(robot, str(error))
        if config.robots and robot not in config.robots:
            return self._refuse(robot, "it is not in --robots")
        key = config.key_file(robot)
        if key is None and config.require_keys:
            return self._refuse(robot, f"no stream key {Path(config.key_dir) / (robot + '.key')} (require_keys)")
        if key is None:
            self.say(f"robot {robot}: no stream key{' in ' + str(config.key_dir) if config.key_dir else ''}; "
                     "its messages cannot be authenticated (forgeries are only detected)")
        start = utc_now()
        run_dir = new_run_dir(self.runs, robot, start)
        source = replace(config.source, robot=robot, key_file=str(key) if key else "",
                         ignore_captures=sorted(self._complete.get(robot, set()) | set(config.source.ignore_captures)))
        live = LiveConfig(**config.build_fields(), out=run_dir, capture=Path(""), source=source, world=config.world,
                          progress_every_s=config.progress_every_s)
        live_config = self.runs / ".serve" / robot / f"{run_dir.name}.yaml"
        save_config(live, live_config)
        command = [sys.executable, "-m", "backend.cli", "live", "--config", str(live_config)]
        # Its own session: a Ctrl-C at the service's terminal reaches the service, which stops the runs itself.
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                                   start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        run = RobotRun(robot, run_dir, process, start.isoformat(timespec="seconds"))
        run.relay = threading.Thread(target=self._relay, args=(run,), name=f"serve-{robot}", daemon=True)
        run.relay.start()
        self._active[robot] = run
        self.say(f"robot {robot}: run {run_dir} started (pid {process.pid})")

    def _relay(self, run: RobotRun) -> None:
        """The run's output to RUN/live.log and, prefixed with the robot, to the service's output."""
        log_file = None
        try:
            for line in run.process.stdout:
                if log_file is None and run.run_dir.is_dir():
                    log_file = open(run.run_dir / "live.log", "a", encoding="utf-8")
                    log_file.writelines(run.log_lines)
                    run.log_lines.clear()
                if log_file is not None:
                    log_file.write(line)
                    log_file.flush()
                else:
                    run.log_lines.append(line)
                self.say(f"[{run.robot}] {line.rstrip()}")
        finally:
            if log_file is not None:
                log_file.close()

    def _finish(self, run: RobotRun) -> dict:
        """The run's process has ended: settle its state in status.json and say it."""
        code = run.process.wait()
        if run.relay is not None:
            run.relay.join()
        if run.run_dir.is_dir() and received_nothing(run.run_dir) and code != 0:
            status = read_json(run.run_dir / "status.json") or {}
            self.say(f"robot {run.robot}: no capture arrived ({status.get('problem') or describe_exit(code)}); "
                     f"{run.run_dir} removed (it held nothing)")
            _remove_empty_run(run.run_dir)
            return {"state": "empty"}  # the robot sent nothing to follow: its next appearance starts a run
        run.run_dir.mkdir(parents=True, exist_ok=True)
        if run.log_lines:  # it ended before making its directory: keep what it said
            (run.run_dir / "live.log").write_text("".join(run.log_lines), encoding="utf-8")
        status = read_json(run.run_dir / "status.json") or {}
        state, problem = status.get("state"), status.get("problem", "")
        if state not in FINAL_STATES:  # the process died without saying how the run ended (killed, crashed)
            state = "failed"
            problem = f"the run's process ended with {describe_exit(code)} before it finished" + (
                "; the received capture is kept (if it lacks its summary, `edge-agent recover` it)"
                if (run.run_dir / "capture").is_dir() else "")
        record = update_status(run.run_dir, state=state, problem=problem, robot=run.robot, exit_code=code,
                               started=run.started, finished=utc_now().isoformat(timespec="seconds"))
        capture = record.get("capture")
        if state == "complete" and capture:
            self._complete.setdefault(run.robot, set()).add(str(capture))
            self._note_continued(run, str(capture))
        summary = {"robot": run.robot, "run": str(run.run_dir), "state": state, "problem": record.get("problem", ""),
                   "capture": capture, "finished": record["finished"]}
        self._finished = (self._finished + [summary])[-20:]
        self.say(f"robot {run.robot}: run {run.run_dir} {state}" + (f": {record['problem']}" if record.get("problem") else ""))
        return record

    def _note_continued(self, run: RobotRun, capture: str) -> None:
        """Earlier runs of the same capture that ended incomplete point at the run that got it whole."""
        for status_path in sorted((self.runs / run.robot).glob("*/status.json")):
            record = read_json(status_path)
            if (status_path.parent != run.run_dir and record and record.get("capture") == capture
                    and record.get("state") in ("incomplete", "failed", "interrupted")):
                update_status(status_path.parent, continued_in=str(run.run_dir))

    def _stop_runs(self) -> None:
        """SIGTERM to every run, stop_timeout_s for them to close their captures, then SIGKILL."""
        if not self._active:
            return
        self.say(f"stopping {len(self._active)} run(s)")
        for run in self._active.values():
            if run.process.poll() is None:
                run.process.send_signal(signal.SIGTERM)
        for run in self._active.values():
            try:
                run.process.wait(self.config.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.say(f"robot {run.robot}: run did not stop within {self.config.stop_timeout_s} s; killed")
                run.process.kill()
            self._finish(run)
        self._active.clear()

    # output --------------------------------------------------------------------------------
    def say(self, line: str) -> None:
        with self._print_lock:
            print(f"rag3dsg serve: {line}", file=self.out, flush=True)

    def _write_service_status(self, force: bool = False, stopped: bool = False) -> None:
        robots = {}
        for robot in sorted(set(self._present) | set(self._active)):
            run = self._active.get(robot)
            live = read_json(run.run_dir / "status.json") if run is not None else None
            robots[robot] = {"present": self._present.get(robot, False), "run": str(run.run_dir) if run else None,
                             "state": (live or {}).get("state", "starting") if run else None,
                             "stage": (live or {}).get("stage") if run else None}
        record = {"pid": os.getpid(), "running": not stopped, "robots": robots, "finished": self._finished}
        if force or record != self._status_written:
            write_json(self.runs / "serve.json", {**record, "updated": utc_now().isoformat(timespec="seconds")})
            self._status_written = record


def _remove_empty_run(run_dir: Path) -> None:
    import shutil

    shutil.rmtree(run_dir, ignore_errors=True)
    try:
        run_dir.parent.rmdir()  # the robot's folder, if this was its only run
    except OSError:
        pass

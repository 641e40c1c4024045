"""What `rag3dsg serve` follows, where it keeps the runs, and how each run is built (ServeConfig)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field, fields
from pathlib import Path

from backend.ingest.live_config import LiveSourceConfig
from backend.pipeline import BuildConfig
from shared.errors import ConfigError
from shared.topics import validate_robot_name

_DIRECTORY_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def check_robot_dir_name(robot: str) -> str:
    """`robot` as the name of its directory under the runs folder, or ConfigError: a robot name
    comes from the network (its liveliness key), so '..', a leading dot or odd characters are refused."""
    validate_robot_name(robot)
    if not _DIRECTORY_SAFE.match(robot) or robot in (".", ".."):
        raise ConfigError(f"robot name {robot!r} cannot name a run directory (letters, digits, '_', '.', '-'; "
                          "not starting with '.' or '-')")
    return robot


def _serve_source() -> LiveSourceConfig:
    # A service waits longer for a robot that drops off the network than a one-off `live` run
    # does, and gives up on an announcement that brings no capture (a lingering agent's token).
    return LiveSourceConfig(end_of_stream_timeout_s=600.0, start_timeout_s=60.0)


@dataclass
class ServeConfig:
    """`rag3dsg serve`: the backend as a service, one live run per robot session."""

    runs: Path = Path("runs")
    """Where runs are kept: RUNS/<robot>/<UTC start time>/ per robot session (the received capture,
    graph.json, stream.json, status.json, live.log), and RUNS/serve.json, the service's status now."""
    robots: list[str] = field(default_factory=list)
    """Robots to follow; empty = every robot that announces itself (the router's access control
    decides who can announce)."""
    source: LiveSourceConfig = field(default_factory=_serve_source)
    """How every run follows its robot: the Zenoh connection (also the one that watches for robots:
    zenoh.mode client, zenoh.connect, zenoh.tls), backfill, and how long a robot may stay away
    (end_of_stream_timeout_s) before its run ends incomplete. source.robot and source.key_file are
    set per robot (see key_dir)."""
    key_dir: Path | None = None
    """Directory of stream keys, KEY_DIR/<robot>.key (the agent's stream.key_file); a robot without a
    key file is followed unauthenticated with a warning, or refused with require_keys."""
    require_keys: bool = False
    """Follow only robots whose stream key is in key_dir."""
    build: BuildConfig = field(default_factory=BuildConfig)
    """The build of every run (mapping, semantics, edges, Rerun); capture and out are set per run."""
    world: Path | None = None
    """Simulation only: the synthetic world's world.json, given to every run (simulated providers, ground-truth metrics)."""
    progress_every_s: float = 10.0
    """Seconds between each run's status lines in its live.log and this service's output (status.json
    is rewritten every second regardless)."""
    stop_timeout_s: float = 60.0
    """On SIGTERM, how long each run gets to close its capture before it is killed, seconds."""
    poll_s: float = 0.5
    """How often the service looks at its runs and the robots' presence, seconds."""
    retry_initial_s: float = 30.0
    """A run that failed (it could not start, crashed, or its build raised) while its robot is still
    announced is started again after this many seconds, doubled for each failure in a row up to
    retry_max_s; the new run backfills the capture from the agent. 0 = never retry."""
    retry_max_s: float = 600.0
    """Longest wait before starting a failed robot's run again, seconds."""
    retry_limit: int = 5
    """Failed runs in a row after which a robot's run is not started again until the robot next
    appears. Each failed run keeps the capture it received, and the next one backfills the capture
    from its start into a new run directory: a build that fails the same way every time would
    otherwise copy the capture again every retry_max_s until the disk is full."""

    def __post_init__(self) -> None:
        for robot in self.robots:
            check_robot_dir_name(robot)
        for name in ("stop_timeout_s", "poll_s", "retry_max_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"ServeConfig.{name} must be > 0 seconds, got {getattr(self, name)!r}")
        if isinstance(self.retry_limit, bool) or not isinstance(self.retry_limit, int) or self.retry_limit < 0:
            raise ConfigError(f"ServeConfig.retry_limit must be an integer >= 0, got {self.retry_limit!r}")
        if self.retry_initial_s < 0:
            raise ConfigError(f"ServeConfig.retry_initial_s must be >= 0 seconds (0 = never retry), got {self.retry_initial_s!r}")
        if self.progress_every_s < 0:
            raise ConfigError(f"ServeConfig.progress_every_s must be >= 0, got {self.progress_every_s!r}")
        if self.require_keys and self.key_dir is None:
            raise ConfigError("require_keys needs key_dir (the directory of <robot>.key files)")
        if self.key_dir is not None and not Path(self.key_dir).is_dir():
            raise ConfigError(f"key_dir {self.key_dir} is not a directory")

    def key_file(self, robot: str) -> Path | None:
        """The robot's stream key file, if there is one."""
        if self.key_dir is None:
            return None
        path = Path(self.key_dir) / f"{robot}.key"
        return path if path.is_file() else None

    def build_fields(self) -> dict:
        """The build's settings as LiveConfig's keyword arguments."""
        return {f.name: getattr(self.build, f.name) for f in fields(BuildConfig)
                if f.init and f.name not in ("capture", "out")}

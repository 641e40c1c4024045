"""`edge-agent`: the robot side's command line.

    edge-agent run --config agent.yaml                        capture from the devices (exit 1: the disk filled)
    edge-agent run --sim office --seed 7 --seconds 20 --out DIR   the synthetic world, same pipeline
    edge-agent info CAPTURE                                   topics, counts, rates, gaps, pose coverage
    edge-agent recover CAPTURE_OR_FILE [--out DIR]            rebuild files a crash left without a footer
    edge-agent topics                                         the recorded topics and their Zenoh keys
    edge-agent doctor --config agent.yaml                     check the robot before a run (exit 1: a check failed)

Every command parses a typed config with shared/config.py `parse_cli` (so each takes
`--config FILE.yaml` too); the positional arguments are the fields marked tyro.conf.Positional.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional, Sequence

from tyro.conf import Positional, arg

from shared.cli import dispatch
from shared.config import parse_cli
from shared.topics import ALL_TOPICS, validate_robot_name, zenoh_key
from shared.errors import ConfigError


@dataclass
class InfoConfig:
    """`edge-agent info PATH`: what a capture holds."""

    path: Positional[Path]
    """A capture directory (with metadata.yaml) or one .mcap file."""
    gap_threshold_s: Optional[float] = None
    """List gaps longer than this many seconds; None = 3x each topic's median period."""

    def __post_init__(self) -> None:
        if self.gap_threshold_s is not None and not self.gap_threshold_s > 0:
            raise ConfigError(f"gap_threshold_s must be > 0 seconds, got {self.gap_threshold_s!r}")


@dataclass
class RecoverConfig:
    """`edge-agent recover PATH [--output FILE | --out DIR]`: rebuild the files a crash left without a footer."""

    path: Positional[Path]
    """A capture directory or one .mcap file."""
    output: Optional[Path] = None
    """Output file (single-file recovery only); None = FILE.recovered.mcap beside the source."""
    out: Annotated[Optional[Path], arg(metavar="DIR")] = None
    """Write into DIR instead, leaving the source's folder as it is (a capture directory becomes
    DIR/NAME, a complete capture); for a full disk."""

    def __post_init__(self) -> None:
        if self.output is not None and self.out is not None:
            raise ConfigError("give --output FILE or --out DIR, not both")


@dataclass
class TopicsConfig:
    """`edge-agent topics`: the topics the agent records and their Zenoh keys."""

    robot: str = "scout"
    """Robot name used in the Zenoh keys."""

    def __post_init__(self) -> None:
        validate_robot_name(self.robot)


def _setup_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s", datefmt="%H:%M:%S")


def run_command(args: Sequence[str]) -> int:
    from edge_agent.config import AgentConfig
    from edge_agent.run import describe_summary, run_agent

    config = parse_cli(AgentConfig, list(args), prog="edge-agent run",
                       description="Capture RGB-D, IMU and LIO odometry, pose every frame, record MCAP.")
    _setup_logging()
    summary = run_agent(config)
    print(describe_summary(summary))
    if summary.recording_stopped:  # the capture is closed and readable, but the run did not end as asked
        print(f"edge-agent run: the recording stopped early: {summary.recording_stopped}", file=sys.stderr)
        return 1
    return 0


def info_command(args: Sequence[str]) -> int:
    from shared.capture.info import capture_info, format_capture_info

    config = parse_cli(InfoConfig, list(args), prog="edge-agent info", description="Summarise a capture directory or .mcap file.")
    if not config.path.exists():
        raise FileNotFoundError(f"no such capture: {config.path}")
    print(format_capture_info(capture_info(config.path, gap_threshold_s=config.gap_threshold_s)))
    return 0


def recover_command(args: Sequence[str]) -> int:
    from shared.capture.recover import RecoverError, recover

    config = parse_cli(RecoverConfig, list(args), prog="edge-agent recover",
                       description="Rebuild .mcap files left without a footer (crash, power cut, full disk): every "
                                   "complete chunk is written to FILE.recovered.mcap; the original is never changed. "
                                   "Exit 1 when the output cannot be written (its partial file is removed).")
    if not config.path.exists():
        raise FileNotFoundError(f"no such capture: {config.path}")
    try:
        report = recover(config.path, config.output, config.out)
    except RecoverError as error:
        print(f"edge-agent recover: error: {error}", file=sys.stderr)
        return 1
    for item in report.files:
        if item.already_complete:
            print(f"{item.source}: complete, " + (f"copied to {item.output}" if item.output else "nothing to recover"))
        else:
            tail = (f", dropped a {item.truncated_tail_bytes}-byte unfinished tail ({item.stop_reason})"
                    if item.truncated_tail_bytes else "")
            print(f"{item.source} -> {item.output}: kept {item.message_count} messages in {item.chunks_kept} chunks{tail}")
            for skipped in item.chunks_skipped:
                print(f"  skipped a damaged chunk, {skipped}")
    if report.metadata_path:
        print(f"metadata: {report.metadata_path}")
    return 0


def topics_command(args: Sequence[str]) -> int:
    config = parse_cli(TopicsConfig, list(args), prog="edge-agent topics",
                       description="Print the topics the agent records and their Zenoh keys.")
    rows = [(t.name, t.msgtype, t.delivery, zenoh_key(config.robot, t)) for t in ALL_TOPICS]
    widths = [max(len(r[i]) for r in rows + [("topic", "type", "delivery", "zenoh key")]) for i in range(4)]
    for row in [("topic", "type", "delivery", "zenoh key"), *rows]:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    return 0


def doctor_command(args: Sequence[str]) -> int:
    from edge_agent.doctor import DoctorConfig, exit_code, format_results, run_checks

    config = parse_cli(DoctorConfig, list(args), prog="edge-agent doctor",
                       description="Check the robot before a run (same config and flags as `edge-agent run`): "
                                   "camera, CH110, CAN base, LIO odometry, clocks, disk, Zenoh router; exit 1 "
                                   "when a required check fails.")
    results = run_checks(config)
    print(format_results(results))
    return exit_code(results)


COMMANDS = {
    "run": (run_command, "capture from the devices (--config FILE) or the synthetic world (--sim SCENE)"),
    "info": (info_command, "topics, counts, rates, gaps and pose coverage of a capture"),
    "recover": (recover_command, "rebuild capture files a crash left without a footer"),
    "topics": (topics_command, "print the recorded topics, their ROS 2 types and Zenoh keys"),
    "doctor": (doctor_command, "check the robot's devices, clocks, disk and router before a run"),
}


def main(argv: Sequence[str] | None = None) -> int:
    return dispatch("edge-agent", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())

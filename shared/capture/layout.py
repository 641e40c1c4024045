"""A capture on disk: its names, its files and how to list them (the one place that says so).

    <name>/metadata.yaml      rosbag2 metadata (shared/capture/metadata.py)
    <name>/<name>_0.mcap      the files in order, each a complete MCAP (shared/capture/recorder.py)
    <name>/<name>_1.mcap      ... after a size or duration split
    <name>/<name>_1.recovered.mcap   what `recover` rebuilt of a file left without its footer

A capture name (the directory and the stem of its files) holds only letters, digits, '_', '.'
and '-'. Anything may read a lone .mcap file as a capture of one file.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import yaml

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes every MCAP file starts and ends with."""
METADATA_FILE = "metadata.yaml"
"""rosbag2's metadata file in a capture directory."""
RECOVERED_SUFFIX = ".recovered.mcap"
"""What `recover` writes for '<stem>.mcap': '<stem>.recovered.mcap'."""
CAPTURE_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
"""A valid capture name."""
CAPTURE_NAME_RULE = "may hold only letters, digits, '_', '.', '-'"
"""What CAPTURE_NAME allows, for error messages."""
_FILE_INDEX = re.compile(r"_(\d+)(?:\.recovered)?\.mcap$")


def capture_file_name(capture_name: str, index: int) -> str:
    """The rosbag2 name of a capture's index-th file: '<name>_<index>.mcap'."""
    return f"{capture_name}_{index}.mcap"


def recovered_name(source: Path) -> str:
    """The name `recover` gives the rebuilt version of `source`."""
    stem = source.name[: -len(".mcap")] if source.name.endswith(".mcap") else source.name
    return stem + RECOVERED_SUFFIX


def mcap_problem(path: Path) -> str:
    """Why the file `path` is not an MCAP file ('' when it starts with the MCAP magic, or with the
    first bytes of it: a file cut off that early is still a capture's file, with nothing in it)."""
    with open(path, "rb") as stream:
        head = stream.read(len(MCAP_MAGIC))
    if not head:
        return "it is empty"
    return "" if MCAP_MAGIC.startswith(head) else "it does not start with the MCAP magic bytes"


def not_mcap_message(path: Path, problem: str, command: str) -> str:
    """One line for `edge-agent COMMAND FILE` on a file that is not MCAP: what it is and what to run instead."""
    parent = path.parent
    if path.name == METADATA_FILE:
        return f"{path} is the rosbag2 metadata of a capture directory, not an MCAP file: run `edge-agent {command} {parent}`"
    if (parent / METADATA_FILE).exists() or any(parent.glob("*.mcap")):
        return (f"{path} is not an MCAP file ({problem}); it lies in the capture directory {parent}: "
                f"run `edge-agent {command} {parent}`")
    return f"{path} is not an MCAP file ({problem}); give a capture directory or one of its .mcap files"


def capture_order(path: Path) -> tuple[int, str]:
    """Sort key of a capture's files: by their index, then by name (files without one last)."""
    match = _FILE_INDEX.search(path.name)
    return (int(match.group(1)) if match else 1 << 62, path.name)


def is_capture_member(path: Path) -> bool:
    """True when the .mcap file `path` belongs to a capture directory (metadata.yaml, or named after it)."""
    return (path.parent / METADATA_FILE).exists() or bool(re.fullmatch(re.escape(path.parent.name) + r"_\d+\.mcap", path.name))


def _listed_files(metadata: Path) -> list[str]:
    """The relative_file_paths of a rosbag2 metadata.yaml; ValueError naming what is wrong with it."""
    try:
        info = yaml.safe_load(metadata.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f"{metadata} is not YAML ({type(exc).__name__})") from None
    bag = info.get("rosbag2_bagfile_information") if isinstance(info, dict) else None
    files = bag.get("relative_file_paths") if isinstance(bag, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise ValueError(f"{metadata} is not rosbag2 metadata (no rosbag2_bagfile_information.relative_file_paths list)")
    return files


def capture_files(path: Path) -> list[Path]:
    """The .mcap files of a capture directory (as metadata.yaml lists them), or [path] for a file.

    A metadata.yaml that cannot be read does not hide the files: the directory's .mcap files are
    used instead, in name order, with a warning that names the problem."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"no such MCAP file or capture directory: {path}")
    metadata = path / METADATA_FILE
    if metadata.exists():
        try:
            return [path / relative for relative in _listed_files(metadata)]
        except ValueError as problem:
            log.warning("%s; reading the directory's .mcap files instead", problem)
    files = sorted(p for p in path.glob("*.mcap") if not p.name.endswith(RECOVERED_SUFFIX))
    if not files:
        raise FileNotFoundError(f"{path} has neither {METADATA_FILE} nor .mcap files")
    return files

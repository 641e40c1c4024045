"""rosbag2's metadata.yaml for a capture directory: what `rosbags`, `ros2 bag info` and
`ros2 bag play` read to find the capture's files, topics and counts.

What rosbag2 has no field for (the recorder's low-disk image pauses, an early stop) goes into
`custom_data`, rosbag2's map of strings: rosbag2's reader looks it up from metadata version 6 on
and, like any key it does not read, leaves it alone in the version 5 written here; rosbags
passes it through (ReaderMetadata.custom)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import yaml

from shared.capture.layout import METADATA_FILE
from shared.messages import MESSAGE_ENCODING
from shared.topics import Topic

ROSBAG2_VERSION = 5
"""rosbag2 metadata format written: Humble's (files with times and counts; QoS as a YAML string).
Iron and Jazzy read it too, and rosbags reads versions up to 9."""
_INFINITE = {"sec": 2147483647, "nsec": 4294967295}  # how Humble's recorder writes "no deadline"


def offered_qos_profiles(topic: Topic) -> str:
    """rosbag2's 'offered_qos_profiles' text for `topic` (Humble form: a YAML list with enum numbers).

    Reliable topics are offered RELIABLE (1), droppable images BEST_EFFORT (2); /tf_static is
    TRANSIENT_LOCAL (1) like a latched topic, the rest VOLATILE (2). History UNKNOWN (3), depth
    0 and infinite deadlines are what a rosbag2 recorder stores for a subscribed publisher.
    """
    profile = {
        "history": 3, "depth": 0, "reliability": 2 if topic.droppable else 1,
        "durability": 1 if topic.name == "/tf_static" else 2,
        "deadline": dict(_INFINITE), "lifespan": dict(_INFINITE), "liveliness": 1,
        "liveliness_lease_duration": dict(_INFINITE), "avoid_ros_namespace_conventions": False,
    }
    return yaml.safe_dump([profile], default_flow_style=False, sort_keys=False).strip()


@dataclass
class TopicRecord:
    """A topic of a capture, as metadata.yaml lists it."""

    name: str
    """Topic name."""
    msgtype: str
    """ROS 2 message type."""
    offered_qos_profiles: str
    """rosbag2 QoS text (see offered_qos_profiles)."""
    message_count: int = 0
    """Messages in all files of the capture."""


@dataclass
class FileRecord:
    """One .mcap file of a capture, as metadata.yaml lists it."""

    path: str
    """File name relative to the capture directory."""
    start_ns: int = 0
    """Earliest log time in the file (0 while empty)."""
    end_ns: int = 0
    """Latest log time in the file."""
    message_count: int = 0
    """Messages in the file."""
    size_bytes: int = 0
    """File size once finished."""

    def add(self, topic_name: str, log_time_ns: int) -> None:
        if self.message_count == 0:
            self.start_ns = self.end_ns = log_time_ns
        else:
            self.start_ns = min(self.start_ns, log_time_ns)
            self.end_ns = max(self.end_ns, log_time_ns)
        self.message_count += 1


def capture_metadata(files: Sequence[FileRecord], topics: Sequence[TopicRecord],
                     custom_data: Mapping[str, str] | None = None) -> dict:
    """The rosbag2 metadata.yaml content of a capture made of `files` (custom_data only when given)."""
    used = [f for f in files if f.message_count]
    start = min((f.start_ns for f in used), default=0)
    end = max((f.end_ns for f in used), default=0)
    return {"rosbag2_bagfile_information": {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [f.path for f in files],
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.message_count for f in files),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": MESSAGE_ENCODING,
                                "offered_qos_profiles": t.offered_qos_profiles},
             "message_count": t.message_count}
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "files": [
            {"path": f.path, "starting_time": {"nanoseconds_since_epoch": f.start_ns},
             "duration": {"nanoseconds": f.end_ns - f.start_ns}, "message_count": f.message_count}
            for f in files
        ],
        **({"custom_data": {str(k): str(v) for k, v in custom_data.items()}} if custom_data else {}),
    }}


def write_capture_metadata(capture_dir: Path, files: Sequence[FileRecord], topics: Sequence[TopicRecord],
                           custom_data: Mapping[str, str] | None = None) -> Path:
    """Atomically (temp file, fsync, rename) write metadata.yaml of a capture directory; a failed
    write (a full disk) removes the temporary file and leaves the previous metadata.yaml as it was."""
    path = Path(capture_dir) / METADATA_FILE
    text = yaml.safe_dump(capture_metadata(files, topics, custom_data), default_flow_style=False, sort_keys=False)
    temporary = path.with_name(METADATA_FILE + ".tmp")
    try:
        with open(temporary, "w", encoding="utf-8") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    try:  # make the rename itself durable
        directory = os.open(capture_dir, os.O_RDONLY)
        try:
            os.fsync(directory)
        finally:
            os.close(directory)
    except OSError:
        pass  # not every file system lets a directory be fsynced
    return path


def read_custom_data(capture_dir: Path) -> dict[str, str]:
    """custom_data of a capture's metadata.yaml; {} when there is none or the file cannot be read."""
    try:
        info = yaml.safe_load((Path(capture_dir) / METADATA_FILE).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        return {}
    bag = info.get("rosbag2_bagfile_information") if isinstance(info, dict) else None
    custom = bag.get("custom_data") if isinstance(bag, dict) else None
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}

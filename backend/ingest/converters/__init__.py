"""Public RGB-D datasets into edge-agent captures: `rag3dsg convert FORMAT SRC --out CAPTURE_DIR`.

Each format module reads its dataset's layout into a DatasetIndex (frames, intrinsics, depth
units, what it skipped); `writer.write_capture` writes that as a capture the backend reads
like one the robot recorded (see writer's docstring for the topics).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from backend.ingest.converters import replica, scannet, seven_scenes, tum
from backend.ingest.converters.writer import (
    ConvertConfig,
    ConvertSummary,
    DatasetFrame,
    DatasetIndex,
    check_capture_out,
    write_capture,
)
from shared.errors import ConfigError


@dataclass(frozen=True)
class DatasetFormat:
    """One convertible dataset layout."""

    name: str
    """The FORMAT argument of `rag3dsg convert`."""
    description: str
    """One line: which dataset and layout."""
    read_index: Callable[[Path, ConvertConfig], DatasetIndex]
    """Reads SRC into a DatasetIndex (nothing is written)."""


FORMATS: dict[str, DatasetFormat] = {
    fmt.name: fmt for fmt in (
        DatasetFormat(seven_scenes.NAME, "Microsoft 7-Scenes, tsdf-fusion layout (frame-NNNNNN.color.jpg/.depth.png/.pose.txt)",
                      seven_scenes.read_index),
        DatasetFormat(tum.NAME, "TUM RGB-D sequence (rgb.txt, depth.txt, groundtruth.txt)", tum.read_index),
        DatasetFormat(replica.NAME, "Replica, NICE-SLAM layout (results/frame*.jpg, results/depth*.png, traj.txt)",
                      replica.read_index),
        DatasetFormat(scannet.NAME, "ScanNet SensReader export (color/, depth/, pose/, intrinsic/)", scannet.read_index),
    )
}
"""The registry: format name -> its reader."""


@dataclass(kw_only=True)
class ConvertCommandConfig(ConvertConfig):
    """`rag3dsg convert FORMAT SRC --out CAPTURE_DIR`: which dataset, where the capture goes, and how
    (every ConvertConfig field is a flag, e.g. --max-frames, --no-register-depth, --up=-y)."""

    format: tyro.conf.Positional[Annotated[str, tyro.conf.arg(metavar="FORMAT")]]
    """The dataset's layout: 7scenes, tum, replica or scannet."""
    src: tyro.conf.Positional[Annotated[Path, tyro.conf.arg(metavar="SRC")]]
    """The dataset's folder."""
    out: Path
    """The capture directory to create (it must not exist, or be empty, unless --overwrite)."""
    overwrite: bool = False
    """Replace a capture converted earlier at --out (only once the new one is complete)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.format not in FORMATS:
            raise ConfigError(f"unknown dataset format {self.format!r}; known formats: {', '.join(sorted(FORMATS))}")


def convert(format: str, src: Path, out: Path, config: ConvertConfig | None = None,
            overwrite: bool = False) -> ConvertSummary:
    """Convert the dataset at `src` (layout `format`, a FORMATS key) into a capture directory `out`
    (with `overwrite`, in place of a capture converted there before)."""
    config = config or ConvertConfig()
    if format not in FORMATS:
        raise ConfigError(f"unknown dataset format {format!r}; known formats: {', '.join(sorted(FORMATS))}")
    src = Path(src)
    if not src.exists():
        raise FileNotFoundError(f"dataset folder {src} does not exist")
    check_capture_out(Path(out), src, overwrite)  # before the dataset is read
    index = FORMATS[format].read_index(src, config)
    return write_capture(index, src, Path(out), config, overwrite)


__all__ = ["FORMATS", "ConvertCommandConfig", "ConvertConfig", "ConvertSummary", "DatasetFormat", "DatasetFrame",
           "DatasetIndex", "convert"]

"""Size of a Rerun recording and the time the viewer takes to load it, on this machine.

    python -m benchmarks.viewer_load RUN/graph.rrd [MORE.rrd ...] [--repeats 2]

For each recording: bytes on disk, bytes once decoded (the Arrow buffers the viewer holds),
entities and chunks, and the seconds from starting the viewer on a virtual display until it
is idle with everything drawn (benchmarks/headless_viewer.py; software rendering, since this
machine has no GPU). Compare recordings measured in one run: the viewer's start-up is in
every figure.
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import dataclass
from pathlib import Path

from benchmarks.headless_viewer import HeadlessViewer
from benchmarks.machine import describe_machine


@dataclass
class RecordingSize:
    disk_bytes: int
    decoded_bytes: int
    entities: int
    chunks: int


def recording_size(path: Path) -> RecordingSize:
    from rerun.chunk import RrdReader

    decoded, entities, chunks = 0, set(), 0
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        decoded += chunk.to_record_batch().get_total_buffer_size()
        entities.add(str(chunk.entity_path))
        chunks += 1
    return RecordingSize(path.stat().st_size, decoded, len(entities), chunks)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.viewer_load", description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+", type=Path)
    parser.add_argument("--repeats", type=int, default=2, help="viewer loads per recording (the median is reported)")
    parser.add_argument("--display", default=":99")
    args = parser.parse_args(argv)
    print(f"machine: {describe_machine()}\n")
    print("| recording | on disk | decoded | entities | chunks | viewer load (median) |")
    print("| --- | --- | --- | --- | --- | --- |")
    with HeadlessViewer(args.display) as viewer:
        for path in args.recordings:
            size = recording_size(path)
            loads = [viewer.open(path) for _ in range(args.repeats)]
            viewer.close_viewer()
            print(f"| {path} | {size.disk_bytes / 1e6:.1f} MB | {size.decoded_bytes / 2**20:.0f} MiB | {size.entities} | "
                  f"{size.chunks} | {statistics.median(loads):.1f} s ({', '.join(f'{s:.1f}' for s in loads)}) |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""A query's best nodes as a small Rerun recording, RUN/query.rrd, to open beside RUN/graph.rrd.

    world/query/<rank>     the node's box, a little larger than its graph box, labelled
                           "#rank caption (score)"; rank 1 brightest
    query/results          a markdown card: the query and the ranked nodes

It has graph.rrd's application id ("rag3dsg") and, when graph.rrd is there, its recording id,
so `rerun RUN/graph.rrd RUN/query.rrd` shows the highlights in the scene graph's own 3D view
(the viewer merges data of one recording id). Each query replaces the file, atomically.
"""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from shared.atomic_file import atomic_path

APPLICATION_ID = "rag3dsg"
"""backend/viz/rerun_log.py's RerunLog default, which graph.rrd is written with."""
QUERY_RRD = "query.rrd"
BOX_MARGIN_M = 0.03
"""Each highlight box is its node's box grown by this much on every side, so it shows around it."""


def recording_id_of(rrd: Path) -> Optional[str]:
    """The first recording's id in `rrd` (read from the file's footer), or None when there is none."""
    from rerun.chunk import RrdReader

    try:
        recordings = RrdReader(str(rrd)).recordings()
    except (OSError, ValueError, RuntimeError):
        return None
    return recordings[0].recording_id if recordings else None


def highlight_color(rank: int, count: int) -> list[int]:
    """Yellow for the best node, fading to orange down the list."""
    t = (rank - 1) / max(count - 1, 1)
    return [255, int(230 - 110 * t), int(40 * (1 - t))]


def write_query_rrd(run_dir: Path, text: str, hits: Sequence, path: Optional[Path] = None) -> Path:
    """Write the highlights of `hits` (backend/graph/query.py QueryHit) to RUN/query.rrd."""
    import rerun as rr

    run_dir = Path(run_dir)
    path = Path(path) if path is not None else run_dir / QUERY_RRD
    joined = recording_id_of(run_dir / "graph.rrd") if (run_dir / "graph.rrd").is_file() else None
    stream = rr.RecordingStream(APPLICATION_ID, recording_id=joined or str(uuid.uuid4()),
                                send_properties=joined is None)  # joining graph.rrd: leave its name and start time
    with atomic_path(path) as tmp:
        stream.save(str(tmp))
        if joined is None:
            stream.send_recording_name("query")
            stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for hit in hits:
            node = hit.node
            size = np.maximum(np.asarray(node.extent, dtype=float), 1e-3) + 2 * BOX_MARGIN_M
            stream.log(f"world/query/{hit.rank}", rr.Boxes3D(
                centers=[node.center], sizes=[size], colors=[highlight_color(hit.rank, len(hits))],
                labels=[f"#{hit.rank} {node.caption} ({hit.score:.2f})"], radii=0.01), static=True)
        rows = [f"| {h.rank} | {h.node.id} | {h.node.caption} | {h.score:.3f} |" for h in hits]
        card = "\n".join([f"### query: {text}", "", "| rank | node | caption | score |", "| --- | --- | --- | --- |", *rows])
        stream.log("query/results", rr.TextDocument(card, media_type=rr.MediaType.MARKDOWN), static=True)
        stream.flush()
        stream.disconnect()
    return path

"""The recall a box detector allows on a real capture with ground truth, before any mapping.

    python -m benchmarks.detector_ceiling CAPTURE --gt tests/data/7scenes_redkitchen_gt.yaml \
        [--stride 5] [--scores 0.3 0.2 0.1] [--min-frames 3]

On the CPU, YOLOX-Nano is the only thing that names objects: the crop captioner keeps each
detection's class. An object it never names in the frames the build maps cannot be recalled
by the graph, whatever the masks, fusion and captions do. This measures that bound.

For every frame at the build's stride and every object in recall's scope (`rag3dsg eval`'s:
a COCO class, seen in >= 10 frames), the object counts as *named* in the frame when it is
visible there (>= 200 depth points in its box, as frames_visible counts) and a box of its COCO
class, at or above the score, lies at least `--inside` of its area within the rectangle the
object's 3D box projects to. The ceiling at a score is the share of in-scope objects named in
at least `--min-frames` frames (the build keeps an object seen `min_observations` = 3 times).
The rectangle of a 3D box is generous (a chair's covers some table), so this is an upper bound.
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import dataclass, field
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from backend.eval.ground_truth import GroundTruth, GroundTruthObject
from backend.eval.gt_overlay import Box, box_pixel_rect, depth_points_in_box
from backend.eval.scoring import ScoreConfig, in_scope
from backend.ingest.capture_reader import CaptureReader, CaptureReaderConfig
from backend.ingest.posed_frame import PosedFrame
from benchmarks.machine import describe_machine


@dataclass
class ObjectRow:
    obj: GroundTruthObject
    visible: int = 0
    named: Counter = field(default_factory=Counter)
    """Score threshold -> frames in which a box of the object's class named it."""
    other: Counter = field(default_factory=Counter)
    """Class -> frames in which the best box on the object (any score shown) was of another class."""


def inside_share(box: tuple[float, float, float, float], rect: tuple[int, int, int, int]) -> float:
    """Share of the detection box's area within the pixel rectangle."""
    x0, y0, x1, y1 = box
    ix = max(0.0, min(x1, rect[2]) - max(x0, rect[0]))
    iy = max(0.0, min(y1, rect[3]) - max(y0, rect[1]))
    area = (x1 - x0) * (y1 - y0)
    return ix * iy / area if area > 0 else 0.0


def measure(frames: Iterable[PosedFrame], detector, gt: GroundTruth, scores: list[float], inside: float,
            progress: bool = False) -> list[ObjectRow]:
    """Per in-scope object, the frames it is visible in and those a box of its class named it in.
    `detector.detect(rgb)` gives boxes with `box_xyxy`, `score` and `label`, at least down to min(scores)."""
    config = ScoreConfig()
    rows = [ObjectRow(o) for o in gt.objects if in_scope(o, gt, config)]
    for frame in frames:
        boxes = detector.detect(frame.rgb)
        for row in rows:
            box = Box(np.asarray(row.obj.center, float), np.asarray(row.obj.extent, float), row.obj.yaw)
            rect = box_pixel_rect(box, frame)
            if rect is None or depth_points_in_box(box, frame) < 200:
                continue
            row.visible += 1
            on_it = [b for b in boxes if inside_share(b.box_xyxy, rect) >= inside]
            right = [b.score for b in on_it if b.label == row.obj.coco]
            for score in scores:
                row.named[score] += any(s >= score for s in right)
            if on_it and not right:
                row.other[max(on_it, key=lambda b: b.score).label] += 1
        if progress:
            print(f"  frame {frame.index}: {len(boxes)} boxes", flush=True)
    return rows


def report(rows: list[ObjectRow], scores: list[float], min_frames: int, stride: int) -> str:
    head = " | ".join(f"named at {s:g}" for s in scores)
    lines = [f"| object | COCO class | frames visible (stride {stride}) | {head} | best box when not named |",
             "|---|---|---:|" + "---:|" * len(scores) + "---|"]
    for row in rows:
        named = " | ".join(str(row.named[s]) for s in scores)
        other = ", ".join(f"{name} {n}" for name, n in row.other.most_common(3)) or "-"
        lines.append(f"| {row.obj.id} {row.obj.category} | {row.obj.coco} | {row.visible} | {named} | {other} |")
    ceilings = " | ".join(f"{sum(r.named[s] >= min_frames for r in rows)}/{len(rows)} = "
                          f"{sum(r.named[s] >= min_frames for r in rows) / max(len(rows), 1):.2f}" for s in scores)
    lines.append(f"| **recall ceiling** (named in >= {min_frames} frames) | | | {ceilings} | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("capture", type=Path, help="a converted capture (rag3dsg convert ... --out)")
    parser.add_argument("--gt", type=Path, required=True, help="its ground-truth YAML file")
    parser.add_argument("--stride", type=int, default=5, help="frames between mapped frames (the build's ingest.frame_stride)")
    parser.add_argument("--scores", type=float, nargs="+", default=[0.3, 0.2, 0.1], help="detector score thresholds")
    parser.add_argument("--min-frames", type=int, default=3, help="frames an object must be named in to count")
    parser.add_argument("--inside", type=float, default=0.6, help="share of a box inside the object's rectangle")
    args = parser.parse_args(argv)
    gt = GroundTruth.load(args.gt)
    scores = sorted(set(args.scores), reverse=True)
    from backend.perception.yolox import YoloxConfig, YoloxDetector

    detector = YoloxDetector(YoloxConfig(score_threshold=min(scores)))
    frames = CaptureReader(args.capture, CaptureReaderConfig(frame_stride=args.stride))
    rows = measure(frames, detector, gt, scores, args.inside, progress=True)
    print(f"\n{args.capture} against {args.gt}; YOLOX-Nano; {describe_machine()}\n")
    print(report(rows, scores, args.min_frames, args.stride))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

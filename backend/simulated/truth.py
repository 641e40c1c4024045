"""The synthetic world's side channel: what the world knows about one capture, kept beside the
pipeline and never inside its types.

A capture of the synthetic world (`rag3dsg sim`, `rag3dsg demo`) has its world.json beside its
files and a /sim/instance topic (16UC1 ground-truth instance ids, one image per colour frame,
same stamp). `attach_simulation` finds both and returns a `SimulationTruth` that:

- receives each kept frame's instance image from the capture reader (`CaptureReader.watch`),
  keyed by the frame's stamp;
- watches mapping (`frame_segmented`): the ground-truth ids under every segment, keyed by
  (frame stamp, segment index), which is all that fusion records of an object's origins
  (`MapObject.segments`), and the pixels of each instance seen per frame (recall's denominator);
- learns the fused objects at the end of mapping (`objects_mapped`) and labels their points from
  the world's surfaces when asked (`point_labels`);
- answers "what is under each pixel of this query" (`labels_under`) from the query's
  `PixelSource`: a frame box is cut from that frame's instance image, a render of an object's
  points is labelled through its point indices, and a side-by-side image is assembled from its
  halves the way the semantics stage assembled the pixels.

Only the simulated providers (this package) and evaluation (backend/eval) read it. It is saved
beside a run's objects (`simulation_truth.json`), so evaluation can score saved objects later.
"""

from __future__ import annotations

import json
import logging
from collections import Counter, OrderedDict
from pathlib import Path
from typing import Any, Iterable, Optional, Sequence

import cv2
import numpy as np

from backend.image_layout import side_by_side
from backend.mapping.objects import MapObject, SegmentRef
from backend.types import FramePixels, ImageQuery, PixelSource, RenderedPixels, SideBySidePixels
from shared import messages
from shared.sim.world import World
from shared.topics import SIM_INSTANCE
from shared.errors import InputError

log = logging.getLogger(__name__)

TRUTH_FILE = "simulation_truth.json"
"""The side channel's record in a run directory (segment votes and seen pixels)."""
WORLD_FILE = "world.json"
_DECODED_CACHE = 8
"""Decoded instance images kept at once (crops of one object come from a few frames)."""


def world_beside(capture: Path | str) -> Optional[World]:
    """The synthetic world saved beside a capture (directory or .mcap file), None for real data."""
    capture = Path(capture)
    path = capture / WORLD_FILE if capture.is_dir() else capture.parent / WORLD_FILE
    return World.load(path) if path.exists() else None


def instance_votes(instance: np.ndarray, mask: np.ndarray) -> dict[int, int]:
    """Ground-truth instance id -> pixel count under the mask (id 0, "no object", left out)."""
    ids, counts = np.unique(instance[mask], return_counts=True)
    return {int(i): int(c) for i, c in zip(ids, counts) if i != 0}


class SimulationTruth:
    """The synthetic world's answers for one capture (see the module docstring)."""

    def __init__(self, world: World) -> None:
        self.world = world
        self._encoded: dict[int, bytes] = {}
        self._decoded: OrderedDict[int, np.ndarray] = OrderedDict()
        self.segment_votes: dict[SegmentRef, dict[int, int]] = {}
        """(frame stamp, segment index) -> ground-truth id -> pixels under the segment's mask."""
        self.seen_pixels: Counter = Counter()
        """Instance id -> the most pixels it covered in one processed frame with a depth inside local
        extraction's range, i.e. pixels the mapper could lift to 3D (recall's denominator)."""
        self.seen_pixels_any_depth: Counter = Counter()
        """Like `seen_pixels`, over all pixels whatever their depth."""
        self._objects: dict[int, MapObject] = {}
        self._labels: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._labeler = None

    # instance images ------------------------------------------------------------------------
    def receive_instance(self, stamp_ns: int, message: Any) -> None:
        """A /sim/instance message (the capture reader's `watch` callback)."""
        self.add_instance(stamp_ns, messages.depth_from_image(message))

    def add_instance(self, stamp_ns: int, instance: np.ndarray) -> None:
        """The ground-truth instance image of the frame with this stamp (H x W integer ids)."""
        image = np.ascontiguousarray(np.asarray(instance).astype(np.uint16, copy=False))
        ok, png = cv2.imencode(".png", image)  # lossless, and about 1/40 of the raw size
        if not ok:
            raise ValueError(f"the instance image of stamp {stamp_ns} could not be encoded")
        self._encoded[int(stamp_ns)] = png.tobytes()
        self._remember(int(stamp_ns), image)

    def _remember(self, stamp_ns: int, image: np.ndarray) -> None:
        self._decoded[stamp_ns] = image
        self._decoded.move_to_end(stamp_ns)
        while len(self._decoded) > _DECODED_CACHE:
            self._decoded.popitem(last=False)

    def has_instance(self, stamp_ns: int) -> bool:
        return int(stamp_ns) in self._encoded

    def instance_at(self, stamp_ns: int) -> np.ndarray:
        """The instance image of a frame (H x W uint16); a clear error when the capture had none."""
        stamp_ns = int(stamp_ns)
        if stamp_ns in self._decoded:
            self._decoded.move_to_end(stamp_ns)
            return self._decoded[stamp_ns]
        if stamp_ns not in self._encoded:
            raise InputError(f"no ground-truth instance image for the frame at stamp {stamp_ns} ns: the synthetic "
                             f"world's providers run only on captures of the synthetic world with {SIM_INSTANCE.name}")
        image = cv2.imdecode(np.frombuffer(self._encoded[stamp_ns], dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        self._remember(stamp_ns, image)
        return image

    # mapping ------------------------------------------------------------------------------
    def frame_segmented(self, frame, detections: Sequence, min_depth_m: float, max_depth_m: float) -> None:
        """Record the ground truth under a frame's segments and the instances the frame shows.
        `min_depth_m`, `max_depth_m`: local extraction's depth range (what mapping can lift)."""
        if not self.has_instance(frame.stamp_ns):
            return
        instance = self.instance_at(frame.stamp_ns)
        for index, detection in enumerate(detections):
            self.segment_votes[SegmentRef(int(frame.stamp_ns), index)] = instance_votes(instance, detection.mask)
        depth = np.asarray(frame.depth_m)
        usable = np.isfinite(depth) & (depth >= min_depth_m) & (depth <= max_depth_m)
        for counter, ids_seen in ((self.seen_pixels_any_depth, instance), (self.seen_pixels, instance[usable])):
            ids, counts = np.unique(ids_seen, return_counts=True)
            for i, n in zip(ids.tolist(), counts.tolist()):
                counter[i] = max(counter[i], n)

    def objects_mapped(self, objects: Iterable[MapObject], run_dir: Path | None = None) -> None:
        """The fused objects (their points are labelled on demand); saved beside them in `run_dir`."""
        self._objects = {obj.id: obj for obj in objects}
        self._labels.clear()
        if run_dir is not None:
            self.save(run_dir)

    def votes_of(self, obj: MapObject) -> Counter:
        """Ground-truth id -> pixels, summed over the segments fused into `obj`, in fusion order."""
        votes: Counter = Counter()
        for segment in obj.segments:
            votes.update(self.segment_votes.get(SegmentRef(*segment), {}))
        return votes

    def observed_as(self, obj: MapObject) -> Optional[int]:
        """The instance most of `obj`'s segments' pixels show (ties: the smaller id), or None."""
        votes = self.votes_of(obj)
        return max(votes.items(), key=lambda item: (item[1], -item[0]))[0] if votes else None

    def majority_instance(self, obj: MapObject, min_purity: float) -> Optional[int]:
        """The instance holding at least `min_purity` of `obj`'s votes, or None (an impure object)."""
        votes = self.votes_of(obj)
        total = sum(votes.values())
        if total == 0:
            return None
        instance, count = votes.most_common(1)[0]
        return int(instance) if count / total >= min_purity else None

    def point_labels(self, obj: MapObject) -> np.ndarray:
        """Ground-truth ids of `obj`'s points, from the world's surfaces (backend/simulated/world_labels.py)."""
        cached = self._labels.get(obj.id)
        if cached is not None and cached[0] is obj.points:
            return cached[1]
        if self._labeler is None:
            from backend.simulated.world_labels import WorldLabeler

            self._labeler = WorldLabeler(self.world)
        labels = self._labeler.label_object(obj.points, self.observed_as(obj))
        self._labels[obj.id] = (obj.points, labels)
        return labels

    # queries -------------------------------------------------------------------------------
    def labels_under(self, query: ImageQuery) -> Optional[np.ndarray]:
        """H x W ground-truth ids under the query's pixels (0 = nothing), or None when its source is unknown."""
        if query.source is None:
            return None
        return self._resolve(query.source, query.rgb.shape[:2])

    def _resolve(self, source: PixelSource, shape: tuple[int, int] | None) -> np.ndarray:
        if isinstance(source, FramePixels):
            x0, y0, x1, y1 = source.box_xyxy
            return self.instance_at(source.stamp_ns)[y0:y1, x0:x1]
        if isinstance(source, RenderedPixels):
            obj = self._objects.get(source.object_id)
            if obj is None:
                raise ValueError(f"object {source.object_id} is not one of the mapped objects the simulation knows")
            labels = self.point_labels(obj)
            index = source.point_index
            out = np.zeros(index.shape, dtype=labels.dtype)
            drawn = index >= 0
            out[drawn] = labels[index[drawn]]
            return out
        if isinstance(source, SideBySidePixels):
            left, right = self._resolve(source.left, None), self._resolve(source.right, None)
            return side_by_side(left.astype(np.uint16), right.astype(np.uint16), source.height_px, nearest=True)
        raise TypeError(f"unknown pixel source {type(source).__name__}")

    # on disk -------------------------------------------------------------------------------
    def save(self, run_dir: Path) -> Path:
        path = Path(run_dir) / TRUTH_FILE
        data = {
            "world": f"{self.world.scene} seed {self.world.seed}",
            "segment_votes": [[ref.stamp_ns, ref.index, {str(k): v for k, v in votes.items()}]
                              for ref, votes in self.segment_votes.items()],
            "seen_pixels": {str(k): v for k, v in self.seen_pixels.items()},
            "seen_pixels_any_depth": {str(k): v for k, v in self.seen_pixels_any_depth.items()},
        }
        path.write_text(json.dumps(data) + "\n", encoding="utf-8")
        return path

    @classmethod
    def load(cls, run_dir: Path, capture: Path, objects: Iterable[MapObject] = ()) -> "SimulationTruth":
        """The side channel of a finished run: votes from RUN/simulation_truth.json, the world and the
        instance images from the capture; `objects`: the run's saved objects (`load_objects`)."""
        world = world_beside(capture)
        if world is None:
            raise InputError(f"{capture} has no {WORLD_FILE} beside it: it is not a capture of the synthetic world")
        path = Path(run_dir) / TRUTH_FILE
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist: run the build on the simulated capture first")
        data = json.loads(path.read_text(encoding="utf-8"))
        truth = cls(world)
        for stamp, index, votes in data["segment_votes"]:
            truth.segment_votes[SegmentRef(int(stamp), int(index))] = {int(k): int(v) for k, v in votes.items()}
        truth.seen_pixels = Counter({int(k): int(v) for k, v in data["seen_pixels"].items()})
        truth.seen_pixels_any_depth = Counter({int(k): int(v) for k, v in data["seen_pixels_any_depth"].items()})
        truth.read_instances(capture)
        truth.objects_mapped(objects)
        return truth

    def read_instances(self, capture: Path) -> int:
        """Every /sim/instance image of a capture on disk; returns how many."""
        from backend.ingest.sources import McapSource

        count = 0
        with McapSource(capture) as source:
            for message in source:
                if message.topic == SIM_INSTANCE.name:
                    msg = messages.decode(message.data, SIM_INSTANCE.msgtype)
                    self.add_instance(messages.stamp_ns(msg), messages.depth_from_image(msg))
                    count += 1
        return count


def attach_simulation(capture: Path | str, reader=None) -> Optional[SimulationTruth]:
    """The side channel of a capture of the synthetic world, None for any other capture. With a
    `reader` (backend.ingest.capture_reader.CaptureReader), the instance images arrive with the frames."""
    world = world_beside(capture)
    if world is None:
        return None
    truth = SimulationTruth(world)
    if reader is not None:
        reader.watch(SIM_INSTANCE.name, truth.receive_instance)
    return truth

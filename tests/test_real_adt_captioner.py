"""The embedded CPU captioner (YOLOX-Nano, COCO names) scored per crop on three real labelled
frames: the Aria Digital Twin kitchen (team_shared/data/adt-kitchen, see its README.md).

Production path: DetectorSegmenter -> extract_local_objects -> each LocalObject's Crop -> the
ImageQuery the semantics stage builds (backend/semantics/stage.py crop_queries) -> DetectorCaptioner.
Each crop is scored against the ground-truth instance under most of its mask pixels and that
instance's ADT category, mapped by hand to a COCO class where there is one (ADT_TO_COCO).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from backend.mapping.downsample import SampleConfig
from backend.mapping.local_objects import LocalExtractionConfig, extract_local_objects
from backend.perception.depth_segments import DetectorSegmenter, DetectorSegmenterConfig
from backend.models import ModelsConfig
from backend.semantics.detector_captioner import DetectorCaptioner, DetectorCaptionerConfig
from backend.semantics.lexicon import is_abstention
from backend.types import FramePixels, ImageQuery
from tests.adt_util import ADT_FRAMES, adt_root, categories, load_raw, load_upright, rotate_frame_cw, rotate_cw, world_points

pytest.importorskip("onnxruntime")

# ADT categories that ARE COCO classes, decided one by one from the 108 categories of
# annotations.json (those visible in the three frames are marked *). Left out on purpose:
# "table" (the only one is KitchIsland, a kitchen island/counter, not a dining table)*, "coffee
# table"/"side table"/"console table"/"dressing table", "cooktop" (a portable hob, not an oven)*,
# "tea kettle"/"pot"/"frying pan"/"blender"/"coffee maker"/"food processor"*, "tray"/"cutting
# board"*, "container"/"box"*, "smart home video" (a Facebook Portal screen, not a tv)*,
# "magazine"/"notebook" (not books), "bar stool"/"step stool", "food object" (spice jars; COCO
# has no jar)*, "kitchen utensil" but its knife (see ADT_NAME_TO_COCO)*, "toy", "speaker".
ADT_TO_COCO: dict[str, str] = {
    "person": "person",  # the wearer's hands and arms (not visible in these three frames)
    "chair": "chair",
    "dining chair": "chair",
    "armchair": "chair",
    "couch": "couch",
    "bed frame": "bed",
    "mattress": "bed",
    "dining table": "dining table",
    "house plant": "potted plant",
    "book": "book",
    "vase": "vase",  # *
    "cup": "cup",  # * mugs
    "bowl": "bowl",  # * WoodenBowl
    "pet bowl": "bowl",  # * cat bowls are bowls
    "bottle": "bottle",
    "spray bottle": "bottle",  # *
    "liquid soap dispenser": "bottle",  # * DishSoap_1 (a squeeze bottle by the sink), HandSoap_1 (a pump bottle)
    "fork": "fork",  # *
    "spoon": "spoon",  # *
    "scissors": "scissors",  # *
    "refrigerator": "refrigerator",  # *
    "toaster": "toaster",  # *
    "television": "tv",
    "laptop computer": "laptop",
    "computer keyboard": "keyboard",
    "computer mouse": "mouse",
    "remote control": "remote",
    "desk clock": "clock",
    "wall clock": "clock",
}
# Instances whose category is too broad but which are one COCO class: "kitchen utensil" holds a
# sugar canister, spice jars, a coffee-pod carousel and the kitchen knife; "freestanding accessory"
# and "cleaning utensil" hold bleach and clothes-spray bottles.
ADT_NAME_TO_COCO: dict[str, str] = {
    "KitchenKnife": "knife",  # *
    "Bleach_1": "bottle",  # *
    "Bleach_2": "bottle",  # *
    "Bleach_4": "bottle",  # *
    "ClotheSpray_1": "bottle",  # *
    "ClotheSpray_2": "bottle",  # *
}

NONE = "(no instance)"

ACCURACY_FLOOR = {False: 0.75, True: 0.55}
"""Least share of COCO-known crops the default captioner names rightly, by whether the segmenter adds
class-agnostic RGB-D segments. With them (18 crops) measured 4 of 7 = 0.57: three DishSoap_1 crops
"bottle" and one spoon crop "spoon", all named by their detection; a WoodenBowl segment re-detected
as "toilet"; two WoodenSpoon segments "unknown". Without them (the segmenter's default, 7 crops, all
from detections) 4 of 4 = 1.00. Re-detection in every crop (use_detector_label=False) got 0 of 7 and
0 of 4. So few crops: one crop more or less right moves the figure by 0.14 to 0.25."""


@dataclass
class Scores:
    total: int = 0
    coco: int = 0
    correct: int = 0
    wrong: int = 0
    abstained: int = 0
    non_coco: int = 0
    non_coco_named: int = 0
    detector_crops: int = 0
    detector_crops_abstained: int = 0
    confusions: Counter = field(default_factory=Counter)
    """(truth, answer) -> count, for COCO-known crops answered wrongly."""
    non_coco_names: Counter = field(default_factory=Counter)
    """(ADT category, answer) -> count."""

    @property
    def accuracy(self) -> float:
        return self.correct / self.coco if self.coco else 0.0

    def line(self) -> str:
        return (
            f"crops {self.total}; COCO-known {self.coco}: correct {self.correct}, wrong {self.wrong}, "
            f"abstained {self.abstained} (accuracy {self.accuracy:.2f}); non-COCO {self.non_coco}: named "
            f"{self.non_coco_named}; from a detection {self.detector_crops}: abstained {self.detector_crops_abstained}"
        )


@dataclass
class CropRow:
    frame: str
    detector_label: str | None
    confidence: float
    category: str
    name: str
    truth: str | None
    """COCO class of the ground-truth instance, or None when its category is not one."""
    purity: float
    """Fraction of the crop's mask pixels on that instance."""
    query: ImageQuery


def _coco_of(category: str, name: str) -> str | None:
    return ADT_NAME_TO_COCO.get(name, ADT_TO_COCO.get(category))


@lru_cache(maxsize=1)
def _crop_rows(root: Path, model: Path, rgbd_segments: bool) -> tuple[CropRow, ...]:
    cats = categories(root)
    segmenter = DetectorSegmenter(DetectorSegmenterConfig(rgbd_segments=rgbd_segments), models=ModelsConfig(yolox_onnx=str(model)))
    rows = []
    for name in ADT_FRAMES:
        frame, instance = load_upright(root, name)
        detections = segmenter.segment(frame)
        unit = np.zeros(8, np.float32)
        unit[0] = 1.0
        for det in detections:
            # The embedder is not under test: any fixed unit vector lets extraction run.
            det.embedding = unit
        for obj in extract_local_objects(frame, detections, LocalExtractionConfig(), SampleConfig()):
            crop = obj.crop
            x0, y0, x1, y1 = crop.box_xyxy
            ids = instance[y0:y1, x0:x1][crop.mask]
            values, counts = np.unique(ids, return_counts=True)
            top = int(values[np.argmax(counts)])
            category, inst_name = cats.get(top, (NONE, NONE)) if top else (NONE, NONE)
            # The query exactly as backend/semantics/stage.py crop_queries builds it.
            query = ImageQuery(rgb=crop.image, source=FramePixels(int(crop.stamp_ns), tuple(crop.box_xyxy)), mask=crop.mask, kind="crop",
                               detector_label=crop.label,
                               detector_score=float(crop.confidence) if crop.label else None)
            rows.append(CropRow(name, crop.label, float(crop.confidence), category, inst_name,
                                _coco_of(category, inst_name), float(counts.max() / counts.sum()), query))
    return tuple(rows)


def _score(rows, captioner: DetectorCaptioner, log: list[str] | None = None) -> Scores:
    s = Scores()
    for row in rows:
        answer = captioner.caption(row.query)
        abstained = is_abstention(answer)
        s.total += 1
        if row.detector_label:
            s.detector_crops += 1
            s.detector_crops_abstained += abstained
        if row.truth is not None:
            s.coco += 1
            if abstained:
                s.abstained += 1
            elif answer == row.truth:
                s.correct += 1
            else:
                s.wrong += 1
                s.confusions[(row.truth, answer)] += 1
        else:
            s.non_coco += 1
            if not abstained:
                s.non_coco_named += 1
                s.non_coco_names[(row.category, answer)] += 1
        if log is not None:
            log.append(f"  {row.frame} det={row.detector_label!s:14} conf={row.confidence:.2f} "
                       f"gt={row.category}/{row.name} ({row.purity:.0%}) coco={row.truth!s:12} -> {answer}")
    return s


def _paths(team_shared: Path) -> tuple[Path, Path]:
    root = adt_root(team_shared)
    model = Path(team_shared) / "models" / "yolox_nano.onnx"
    if not (root / "annotations.json").is_file() or not model.is_file():
        pytest.skip(f"ADT kitchen frames or yolox_nano.onnx not found under {team_shared}")
    return root, model


def test_adt_rotation_keeps_world_points(team_shared):
    """The upright frame back-projects every depth pixel to the same world point as the raw one."""
    root, _ = _paths(team_shared)
    raw, instance = load_raw(root, ADT_FRAMES[0])
    up = rotate_frame_cw(raw)
    h, w = raw.depth_m.shape
    vs, us = np.nonzero(raw.depth_m > 0)
    pick = np.linspace(0, len(us) - 1, 500).astype(int)
    us, vs = us[pick], vs[pick]
    # (u, v) in the raw W x H image is (H-1-v, u) in the rotated one.
    ur, vr = h - 1 - vs, us
    assert np.array_equal(up.depth_m[vr, ur], raw.depth_m[vs, us])
    assert np.array_equal(rotate_cw(instance)[vr, ur], instance[vs, us])
    np.testing.assert_allclose(world_points(up, ur, vr), world_points(raw, us, vs), atol=1e-9)
    # The upright camera's y axis points down in the z-up map (the wearer looks ahead, not sideways):
    # the rotation and T_MAP_WORLD are the right way round.
    assert up.T_map_camera.matrix()[2, 1] < -0.8  # -0.885: looking 28 degrees down
    assert abs(raw.T_map_camera.matrix()[2, 1]) < 0.1  # the raw image is sideways


@pytest.mark.parametrize("rgbd_segments", [False, True], ids=["detections", "with-rgbd-segments"])
def test_adt_captioner_per_crop_accuracy(team_shared, rgbd_segments):
    root, model = _paths(team_shared)
    rows = _crop_rows(root, model, rgbd_segments)
    models = ModelsConfig(yolox_onnx=str(model))
    default = DetectorCaptioner(DetectorCaptionerConfig(), models=models)
    redetect = DetectorCaptioner(DetectorCaptionerConfig(use_detector_label=False), models=models)
    log: list[str] = []
    ours = _score(rows, default, log)
    old = _score(rows, redetect)
    print("\n".join([f"ADT captioner crops (default captioner, rgbd_segments={rgbd_segments}):", *log]))
    print(f"ADT captioner default (detector label): {ours.line()}")
    print(f"ADT captioner re-detect (old):          {old.line()}")
    print(f"ADT captioner default confusions {dict(ours.confusions)}; non-COCO named {dict(ours.non_coco_names)}")
    print(f"ADT captioner re-detect confusions {dict(old.confusions)}; non-COCO named {dict(old.non_coco_names)}")

    assert ours.total > 0 and ours.coco > 0
    # Every crop cut from a detection gets a name, never an abstention.
    assert ours.detector_crops > 0 and ours.detector_crops_abstained == 0
    # Measured 1.00 without RGB-D segments and 0.57 with them (see ACCURACY_FLOOR).
    assert ours.accuracy >= ACCURACY_FLOOR[rgbd_segments], ours.line()
    assert ours.accuracy >= old.accuracy, f"default {ours.line()} / re-detect {old.line()}"


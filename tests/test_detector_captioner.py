"""The embedded detector captioner (YOLOX-Nano, COCO names) and the caption-rule background judge."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from backend.models import ModelsConfig
from backend.perception.yolox import YoloxDetector
from backend.semantics.detector_captioner import (
    DetectorCaptioner,
    DetectorCaptionerConfig,
    RuleBackgroundJudge,
    box_mask_iou,
    head_noun,
)
from backend.types import ImageQuery
from tests.doubles.fixed_box_detector import FixedBoxDetector


NO_BORDER = DetectorCaptionerConfig(border_fraction=0)
"""The fixed-box doubles answer in the coordinates of the image they are given: no border."""


def _box_mask(shape, x0, y0, x1, y1):
    mask = np.zeros(shape, bool)
    mask[y0:y1, x0:x1] = True
    return mask


def _table_and_cup():
    """A 100 x 100 image: a dining table box over most of it (0.9), a cup box on it (0.6)."""
    return FixedBoxDetector([("dining table", 0.9, (10, 30, 95, 95)), ("cup", 0.6, (40, 35, 56, 55))])


def test_box_mask_iou_is_exact_on_pixel_boxes():
    mask = _box_mask((20, 20), 0, 0, 10, 5)  # 50 pixels
    assert box_mask_iou((0, 0, 10, 10), mask) == pytest.approx(0.5)
    assert box_mask_iou((0, 0, 10, 5), mask) == pytest.approx(1.0)
    assert box_mask_iou((10, 10, 20, 20), mask) == 0.0
    assert box_mask_iou((5.5, 0, 10, 5), mask) == pytest.approx(25 / 50)  # fractional edges round outwards
    assert box_mask_iou((-5, -5, 100, 100), mask) == pytest.approx(50 / 400)  # clipped to the image


def test_the_box_matching_the_mask_names_it_not_the_more_confident_one_around_it():
    captioner = DetectorCaptioner(NO_BORDER, detector=_table_and_cup())
    rgb = np.zeros((100, 100, 3), np.uint8)
    assert captioner.caption(ImageQuery(rgb, mask=_box_mask((100, 100), 41, 36, 55, 54))) == "cup"
    assert captioner.caption(ImageQuery(rgb, mask=_box_mask((100, 100), 12, 32, 90, 90))) == "dining table"
    # A mask overlapping nothing well enough: no caption from a box.
    assert captioner.caption(ImageQuery(rgb, mask=_box_mask((100, 100), 0, 0, 8, 8))) == "unknown"
    with pytest.raises(ValueError, match="mask is empty"):
        captioner.caption(ImageQuery(rgb, mask=np.zeros((100, 100), bool)))


def test_without_a_mask_the_most_confident_box_at_the_centre_names_it():
    rgb = np.zeros((100, 100, 3), np.uint8)
    assert DetectorCaptioner(NO_BORDER, detector=_table_and_cup()).caption(ImageQuery(rgb)) == "dining table"
    cup_first = FixedBoxDetector([("cup", 0.8, (40, 40, 60, 60)), ("dining table", 0.7, (0, 0, 100, 100))])
    assert DetectorCaptioner(NO_BORDER, detector=cup_first).caption(ImageQuery(rgb)) == "cup"
    off_centre = FixedBoxDetector([("cup", 0.8, (0, 0, 20, 20))])
    assert DetectorCaptioner(NO_BORDER, detector=off_centre).caption(ImageQuery(rgb)) == "unknown"
    assert DetectorCaptioner(NO_BORDER, detector=FixedBoxDetector([])).caption(ImageQuery(rgb)) == "unknown"


def test_context_is_ignored_and_config_is_checked():
    detector = _table_and_cup()
    captioner = DetectorCaptioner(DetectorCaptionerConfig(no_detection_caption="thing", border_fraction=0), detector=detector)
    rgb = np.zeros((100, 100, 3), np.uint8)
    query = ImageQuery(rgb, mask=_box_mask((100, 100), 41, 36, 55, 54))
    assert captioner.caption(query, context="There is a sofa near the object.") == captioner.caption(query) == "cup"
    assert captioner.caption(ImageQuery(rgb, mask=_box_mask((100, 100), 0, 0, 8, 8))) == "thing"
    assert detector.calls == 3 and captioner.name == "yolox-captioner"
    with pytest.raises(ValueError, match="min_mask_iou"):
        DetectorCaptionerConfig(min_mask_iou=0.0)


@pytest.mark.parametrize(
    "caption, background",
    [
        ("white wall", True),
        ("The object is a wooden floor.", True),
        ("a ceiling", True),
        ("A wall with a painting on it.", True),
        ("floor lamp", False),
        ("wall clock", False),
        ("a chair near the wall", False),
        ("dining table", False),
        ("", False),
    ],
)
def test_rule_background_judge_reads_the_head_noun(caption, background):
    image = ImageQuery(np.zeros((4, 4, 3), np.uint8))
    assert RuleBackgroundJudge().is_background(image, caption) is background


def test_head_noun():
    assert head_noun("The object is a small red mug.") == "mug"
    assert head_noun("a stack of books") == "stack"
    assert head_noun("some books and a bookcase") == "books"


def test_yolox_captioner_names_the_7scenes_frame0_objects(team_shared):
    """The boxes the models README reports on redkitchen frame 0, drawn by eye as region masks."""
    rgb = cv2.imread(str(team_shared / "data" / "7scenes-redkitchen" / "frame-000000.color.jpg"))[:, :, ::-1].copy()
    detector = YoloxDetector(models=ModelsConfig(yolox_onnx=str(team_shared / "models" / "yolox_nano.onnx")))
    captioner = DetectorCaptioner(detector=detector)
    regions = {"dining table": (200, 150, 640, 480), "chair": (420, 140, 550, 212), "cup": (365, 162, 404, 204)}
    for label, box in regions.items():
        assert captioner.caption(ImageQuery(rgb, mask=_box_mask(rgb.shape[:2], *box))) == label
    x0, y0, x1, y1 = regions["cup"]
    crop = np.ascontiguousarray(rgb[y0 - 20 : y1 + 20, x0 - 20 : x1 + 20])  # a crop around the mug, no mask
    assert captioner.caption(ImageQuery(crop)) == "cup"


class RecordingDetector:
    """Test double: remembers the image it was given and reports one box at its centre."""

    def __init__(self, half: float = 10.0):
        self.seen = None
        self.half = half

    def detect(self, rgb):
        from backend.perception.yolox import COCO_CLASSES, BoxDetection

        self.seen = rgb
        h, w = rgb.shape[:2]
        box = (w / 2 - self.half, h / 2 - self.half, w / 2 + self.half, h / 2 + self.half)
        return [BoxDetection(box, 0.9, COCO_CLASSES.index("cup"))]


def test_small_images_get_a_grey_border_and_boxes_come_back_in_image_coordinates():
    detector = RecordingDetector()
    captioner = DetectorCaptioner(DetectorCaptionerConfig(border_fraction=0.5), detector=detector)
    crop = np.full((60, 40, 3), 200, np.uint8)
    chosen = captioner.choose(ImageQuery(crop))
    assert detector.seen.shape == (120, 100, 3) and detector.seen[0, 0, 0] == 114  # 30 px of border each side
    np.testing.assert_allclose(chosen.box_xyxy, (10, 20, 30, 40))  # the framed centre, shifted back
    big = np.full((480, 640, 3), 200, np.uint8)
    captioner.choose(ImageQuery(big))
    assert detector.seen.shape == big.shape  # whole frames are left as they are


def test_a_crop_cut_from_a_detection_is_named_by_it_without_detecting_again():
    detector = FixedBoxDetector([])
    captioner = DetectorCaptioner(NO_BORDER, detector=detector)
    crop = ImageQuery(np.zeros((40, 40, 3), np.uint8), mask=np.ones((40, 40), bool), detector_label="chair", detector_score=0.7)
    assert captioner.caption(crop) == "chair"
    assert detector.calls == 0
    # The switch off: the crop is detected again, finds nothing and abstains.
    redetect = DetectorCaptioner(DetectorCaptionerConfig(border_fraction=0, use_detector_label=False), detector=detector)
    assert redetect.caption(crop) == "unknown" and detector.calls == 1


def test_a_composite_keeps_its_crops_detection_and_a_reshot_has_none():
    from backend.semantics.rag import composite_query

    crop = ImageQuery(np.zeros((40, 40, 3), np.uint8), detector_label="cup", detector_score=0.6)
    reshot = ImageQuery(np.zeros((50, 50, 3), np.uint8), kind="reshot")
    joined = composite_query(reshot, crop, 32)
    assert (joined.detector_label, joined.detector_score) == ("cup", 0.6)
    centre_cup = FixedBoxDetector([("cup", 0.9, (10, 10, 40, 40))])
    assert DetectorCaptioner(NO_BORDER, detector=centre_cup).caption(reshot) == "unknown"
    assert centre_cup.calls == 0
    renders_too = DetectorCaptioner(DetectorCaptionerConfig(border_fraction=0, detect_in_renders=True), detector=centre_cup)
    assert renders_too.caption(reshot) == "cup"


def test_the_no_detection_answer_must_be_an_abstention():
    with pytest.raises(ValueError, match="abstention"):
        DetectorCaptionerConfig(no_detection_caption="chair")

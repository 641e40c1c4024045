"""The embedded CPU default captioner: YOLOX-Nano boxes named with the COCO vocabulary, and a
background judge made of rules on the caption. Offline, no VLM: weaker than a real VLM (80 COCO
names, no walls or floors, no modifiers), but real and runnable on a 2-core machine.

Which detection names the image (`DetectorCaptioner`):
- A crop cut from a detection (`ImageQuery.detector_label`; a composite keeps its crop's): that
  detection's class. The segmenter's detector saw the object in the whole frame, where YOLOX
  works best; run again on the small crop it mostly finds nothing (on the 7-Scenes kitchen the
  chairs' crops came back empty), so re-detection is only for images no detection made.
- A re-shot or a composite with no detection behind it: abstain, unless `detect_in_renders`.
  YOLOX learnt from photographs; on the point-cloud renders of the 7-Scenes kitchen's 24 fused
  objects it named 16 of them, none rightly ("cake" for the table, a cup, books and the TV,
  "snowboard" for a chair, "kite", "cow"), at scores up to 0.78 that do not tell them apart. So
  the CPU default cannot verify a caption with a re-shot; an endpoint VLM can.
- With a mask (a crop's segment): the most confident detection whose box overlaps the mask with
  an intersection-over-union of at least `min_mask_iou` (box area against mask pixels). IoU rather
  than "touches the mask", so the box of a table does not name the cup standing on it.
- Without a mask: the most confident detection whose box contains the image centre.
- Nothing qualifies: `no_detection_caption` ("unknown"), an abstention.
A RAG context is ignored: a detector cannot use text, and the caption it gives with a context is
the one it gives without.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from typing import ClassVar, Protocol

import cv2
import numpy as np

from backend.models import ModelsConfig
from backend.perception.yolox import BoxDetection, YoloxConfig
from backend.types import BackgroundJudge, Captioner, ImageQuery
from shared.errors import ConfigError


class BoxDetector(Protocol):
    """Anything that finds COCO boxes in an RGB image (YoloxDetector, or a test double)."""

    def detect(self, rgb: np.ndarray) -> list[BoxDetection]: ...


@dataclass
class DetectorCaptionerConfig:
    """How detector boxes become a caption."""

    kind: ClassVar[str] = "embedded"

    yolox: YoloxConfig = field(default_factory=YoloxConfig)
    """The filtering of the YOLOX-Nano detector built when none is injected (its ONNX file: --models.yolox-onnx)."""
    min_mask_iou: float = 0.3
    """Least intersection-over-union of a box with the query's mask for the box to name it, 0..1."""
    use_detector_label: bool = True
    """Name a crop cut from a detection by that detection's class (False: always re-detect in the image)."""
    detect_in_renders: bool = False
    """Run the detector on re-shots and composites too (off: YOLOX names point-cloud renders at random, see the module docs)."""
    no_detection_caption: str = "unknown"
    """The answer when no detection qualifies; must be an abstention (see lexicon.yaml)."""
    border_fraction: float = 0.5
    """Grey border added on every side, as a fraction of the image's larger side, before detection (0 = none)."""
    border_below_px: int = 320
    """Only images whose larger side is below this many pixels (crops, not whole frames) get the border."""

    def __post_init__(self) -> None:
        if not 0.0 < self.min_mask_iou <= 1.0:
            raise ConfigError(f"DetectorCaptionerConfig.min_mask_iou must be in (0, 1], got {self.min_mask_iou!r}")
        if self.border_fraction < 0:
            raise ConfigError(f"DetectorCaptionerConfig.border_fraction must be >= 0, got {self.border_fraction!r}")
        from backend.semantics.lexicon import is_abstention

        if not is_abstention(self.no_detection_caption):
            raise ConfigError(
                f"DetectorCaptionerConfig.no_detection_caption must be an abstention such as 'unknown' (one that "
                f"names nothing, see lexicon.yaml), got {self.no_detection_caption!r}"
            )

    def build(self, context: "BuildContext") -> tuple["DetectorCaptioner", "RuleBackgroundJudge"]:
        """(captioner, background judge): YOLOX-Nano names crops, rules on the caption judge background."""
        return DetectorCaptioner(self, models=context.models), RuleBackgroundJudge()


def box_mask_iou(box_xyxy: tuple[float, float, float, float], mask: np.ndarray) -> float:
    """IoU of a pixel box (x0, y0, x1, y1; pixel i covers [i, i+1)) with a boolean mask."""
    h, w = mask.shape
    x0, y0, x1, y1 = box_xyxy
    c0, r0 = int(np.clip(np.floor(x0), 0, w)), int(np.clip(np.floor(y0), 0, h))
    c1, r1 = int(np.clip(np.ceil(x1), 0, w)), int(np.clip(np.ceil(y1), 0, h))
    box_area = max(c1 - c0, 0) * max(r1 - r0, 0)
    inside = int(mask[r0:r1, c0:c1].sum()) if box_area else 0
    union = box_area + int(mask.sum()) - inside
    return inside / union if union else 0.0


def _contains(box_xyxy: tuple[float, float, float, float], x: float, y: float) -> bool:
    x0, y0, x1, y1 = box_xyxy
    return x0 <= x <= x1 and y0 <= y <= y1


class DetectorCaptioner(Captioner):
    """Embedded CPU captioner: names the image with the COCO class of a YOLOX-Nano detection (see the
    module docs for which). Not a VLM; ignores any RAG context."""

    name = "yolox-captioner"

    def __init__(self, config: DetectorCaptionerConfig | None = None, detector: BoxDetector | None = None,
                 models: ModelsConfig | None = None) -> None:
        """`models`: where the YOLOX ONNX file is (the build's `models`), for the detector built when none is given."""
        self.config = config if config is not None else DetectorCaptionerConfig()
        if detector is None:
            from backend.perception.yolox import YoloxDetector  # onnxruntime: the 'models' extra

            detector = YoloxDetector(self.config.yolox, models)
        self.detector = detector

    def _detect(self, rgb: np.ndarray) -> list[BoxDetection]:
        """Detections in image coordinates. YOLOX learnt objects at the scale of whole scenes and
        misses one that fills its input: a tight crop of a mug gave nothing, the same crop inside
        a grey border of half its size a cup at 0.8 (7-Scenes, frames 0-195)."""
        border = int(round(self.config.border_fraction * max(rgb.shape[:2])))
        if border <= 0 or max(rgb.shape[:2]) >= self.config.border_below_px:
            return list(self.detector.detect(rgb))
        framed = cv2.copyMakeBorder(rgb, border, border, border, border, cv2.BORDER_CONSTANT, value=(114, 114, 114))
        shifted = []
        for d in self.detector.detect(framed):
            x0, y0, x1, y1 = d.box_xyxy
            shifted.append(replace(d, box_xyxy=(x0 - border, y0 - border, x1 - border, y1 - border)))
        return shifted

    def choose(self, image: ImageQuery) -> BoxDetection | None:
        """The detection that names the image, or None."""
        detections = sorted(self._detect(image.rgb), key=lambda d: -d.score)
        if image.mask is not None:
            mask = np.asarray(image.mask, dtype=bool)
            if not mask.any():
                raise ValueError("the query's mask is empty; give a mask with at least one pixel or none")
            fits = [d for d in detections if box_mask_iou(d.box_xyxy, mask) >= self.config.min_mask_iou]
        else:
            h, w = image.rgb.shape[:2]
            fits = [d for d in detections if _contains(d.box_xyxy, w / 2, h / 2)]
        return fits[0] if fits else None

    def caption(self, image: ImageQuery, context: str | None = None) -> str:
        if self.config.use_detector_label and image.detector_label:
            return image.detector_label
        if image.kind != "crop" and not self.config.detect_in_renders:
            return self.config.no_detection_caption
        chosen = self.choose(image)
        return chosen.label if chosen is not None else self.config.no_detection_caption


BACKGROUND_WORDS: frozenset[str] = frozenset({
    "wall", "walls", "wallpaper", "partition",
    "floor", "floors", "flooring", "ground", "carpeting", "tiling",
    "ceiling", "ceilings", "roof",
    "background", "surface",
})  # fmt: skip
"""Head nouns that make a caption background: the room's own surfaces (walls, floors, ceilings and
their usual synonyms) and the words a captioner uses when it sees only them. A caption is judged
by its head noun, so "floor lamp" and "wall clock" stay objects while "white wall" does not."""

_LEADING = re.compile(r"^(?:the object is|this is|it is|there is|an image of|a picture of)\s+", re.IGNORECASE)
_ARTICLES = {"a", "an", "the", "some", "large", "small"}
_BREAKS = {"with", "of", "in", "on", "near", "behind", "next", "beside", "and", "or", "under", "above", "at"}


def head_noun(caption: str) -> str:
    """The last word of a caption's first noun phrase (before "with", "of", "and", ...), lowercased."""
    text = _LEADING.sub("", caption.strip().lower())
    words = [w for w in re.findall(r"[a-z][a-z\-']*", text) if w not in _ARTICLES]
    phrase: list[str] = []
    for word in words:
        if word in _BREAKS:
            break
        phrase.append(word)
    return phrase[-1] if phrase else ""


class RuleBackgroundJudge(BackgroundJudge):
    """Embedded background judge: background when the caption's head noun is in BACKGROUND_WORDS.
    Reads only the caption, never the pixels (so it works with any captioner)."""

    name = "caption-rules"

    def __init__(self, words: frozenset[str] = BACKGROUND_WORDS) -> None:
        self.words = frozenset(w.lower() for w in words)

    def is_background(self, image: ImageQuery, caption: str) -> bool:
        return head_noun(caption) in self.words

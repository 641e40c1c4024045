"""SAM (Segment Anything) through segment-anything's automatic mask generator: the real segmenter.

For the users' GPU servers (`pip install 'rag3dsg[gpu]'`, plus a checkpoint such as
sam_vit_h_4b8939.pth downloaded from the segment-anything project). Masks are class-agnostic
(label None); confidence is SAM's predicted IoU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Optional

import numpy as np

from backend.ingest.posed_frame import PosedFrame
from backend.models import ModelsConfig, sam_checkpoint
from backend.perception.base import Detection, Segmenter
from shared.errors import ConfigError

SAM_MODEL_TYPES = ("vit_h", "vit_l", "vit_b")


@dataclass
class SamConfig:
    """The automatic mask generator's settings (segment-anything's names); the checkpoint is
    --models.sam-checkpoint (backend/models.py)."""

    kind: ClassVar[str] = "sam"

    model_type: str = "vit_h"
    """Backbone of the checkpoint: vit_h, vit_l or vit_b."""
    device: str = "cuda"
    """torch device ("cuda", "cuda:1", "cpu")."""
    points_per_side: int = 32
    """Prompt grid side: points_per_side^2 point prompts per image."""
    points_per_batch: int = 64
    """Point prompts run together (GPU memory vs speed)."""
    pred_iou_thresh: float = 0.88
    """Masks with a lower predicted IoU are dropped, 0..1."""
    stability_score_thresh: float = 0.95
    """Masks with a lower stability score are dropped, 0..1."""
    box_nms_thresh: float = 0.7
    """Box IoU for suppressing duplicate masks, 0..1."""
    crop_n_layers: int = 0
    """Extra passes on image crops (0: the whole image only)."""
    min_mask_region_area: int = 100
    """Holes and islands smaller than this many pixels are removed from masks (needs OpenCV)."""
    min_area_px: int = 0
    """Masks with fewer pixels are dropped after generation."""

    def __post_init__(self) -> None:
        if self.model_type not in SAM_MODEL_TYPES:
            raise ConfigError(f"model_type must be one of {SAM_MODEL_TYPES}, got {self.model_type!r}")
        for name in ("pred_iou_thresh", "stability_score_thresh", "box_nms_thresh"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in 0..1, got {getattr(self, name)}")
        if self.points_per_side < 1 or self.points_per_batch < 1:
            raise ConfigError(
                f"points_per_side and points_per_batch must be >= 1, got {self.points_per_side}, {self.points_per_batch}"
            )

    def build(self, context: "BuildContext") -> "SamSegmenter":
        """The segmenter, its checkpoint from the registry (--models.sam-checkpoint)."""
        return SamSegmenter(self, context.models)


def _import_segment_anything():
    try:
        import segment_anything
    except ImportError as exc:
        raise ImportError(
            "the SAM segmenter needs segment-anything and torch: pip install 'rag3dsg[gpu]' "
            "(or choose the CPU default segmenter \"yolox+depth\")"
        ) from exc
    return segment_anything


def sam_output_to_detection(record: dict, image_hw: tuple[int, int]) -> Detection:
    """One SamAutomaticMaskGenerator record (binary_mask mode) to a Detection."""
    mask = np.asarray(record["segmentation"], dtype=bool)
    if mask.shape != tuple(image_hw):
        raise ValueError(f"SAM mask has shape {mask.shape}, expected {tuple(image_hw)}")
    # SAM's bbox is XYWH with x + w the last mask column (inclusive); ours is exclusive.
    x, y, w, h = (int(round(float(v))) for v in record["bbox"])
    height, width = image_hw
    box = (max(x, 0), max(y, 0), min(x + w + 1, width), min(y + h + 1, height))
    return Detection(
        mask=mask,
        box_xyxy=box,
        confidence=float(np.clip(record["predicted_iou"], 0.0, 1.0)),
        label=None,
        source="sam",
    )


class SamSegmenter(Segmenter):
    """"sam": Segment Anything's automatic masks, class-agnostic, confidence = predicted IoU."""

    name = "sam"

    def __init__(self, config: SamConfig, models: Optional[ModelsConfig] = None):
        """`models`: where the checkpoint is (the build's `models.sam_checkpoint`)."""
        self.config = config
        checkpoint = sam_checkpoint(models)
        sa = _import_segment_anything()
        model = sa.sam_model_registry[config.model_type](checkpoint=str(checkpoint))
        model.to(device=config.device)
        self._generator = sa.SamAutomaticMaskGenerator(
            model,
            points_per_side=config.points_per_side,
            points_per_batch=config.points_per_batch,
            pred_iou_thresh=config.pred_iou_thresh,
            stability_score_thresh=config.stability_score_thresh,
            box_nms_thresh=config.box_nms_thresh,
            crop_n_layers=config.crop_n_layers,
            min_mask_region_area=config.min_mask_region_area,
            output_mode="binary_mask",
        )

    def segment(self, frame: PosedFrame) -> list[Detection]:
        records = self._generator.generate(np.ascontiguousarray(frame.rgb))
        detections = [sam_output_to_detection(r, frame.rgb.shape[:2]) for r in records]
        detections = [d for d in detections if d.mask.sum() >= max(self.config.min_area_px, 1)]
        return sorted(detections, key=lambda d: -d.confidence)

"""CLIP through open_clip: the real embedder (image tower on mask crops, text tower for queries).

For the users' GPU servers (`pip install 'rag3dsg[gpu]'`). The weights come from a local
checkpoint file (`--models.clip-checkpoint`, backend/models.py) or from open_clip's pretrained tag, which open_clip
downloads and caches on the user's machine.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Optional

import numpy as np

from backend.ingest.posed_frame import PosedFrame
from backend.models import ModelsConfig, clip_checkpoint
from backend.perception.base import Detection, Embedder
from shared.errors import ConfigError


@dataclass
class ClipConfig:
    """Which CLIP model to load and how masks become image crops."""

    kind: ClassVar[str] = "clip"

    model_name: str = "ViT-H-14"
    """open_clip architecture name (ConceptGraphs uses ViT-H-14)."""
    pretrained: str = "laion2b_s32b_b79k"
    """open_clip pretrained tag, downloaded by open_clip; ignored when --models.clip-checkpoint is set."""
    device: str = "cuda"
    """torch device ("cuda", "cuda:1", "cpu")."""
    crop_padding: float = 0.1
    """Each crop is the mask's box grown by this fraction of its larger side on every edge."""
    min_crop_padding_px: int = 10
    """The padding is at least this many pixels."""
    batch_size: int = 32
    """Crops per forward pass."""

    def __post_init__(self) -> None:
        if self.crop_padding < 0 or self.min_crop_padding_px < 0:
            raise ConfigError(
                f"crop padding must be >= 0, got crop_padding={self.crop_padding}, min_crop_padding_px={self.min_crop_padding_px}"
            )
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size}")

    def build(self, context: "BuildContext") -> "ClipEmbedder":
        """The embedder, its weights from the registry."""
        return ClipEmbedder(self, context.models)


def _import_open_clip():
    try:
        import open_clip
        import torch
    except ImportError as exc:
        raise ImportError(
            "the CLIP embedder needs open-clip-torch and torch: pip install 'rag3dsg[gpu]' "
            "(or choose the CPU default embedder \"appearance+label\")"
        ) from exc
    return open_clip, torch


def padded_crop_box(
    box_xyxy: tuple[int, int, int, int], image_hw: tuple[int, int], padding: float, min_padding_px: int
) -> tuple[int, int, int, int]:
    """A detection box grown on every side and clipped to the image (x1/y1 exclusive)."""
    x0, y0, x1, y1 = box_xyxy
    pad = max(int(round(padding * max(x1 - x0, y1 - y0))), min_padding_px)
    h, w = image_hw
    return max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)


class ClipEmbedder(Embedder):
    """"clip": open_clip's image embedding of each segment's padded box crop, unit norm."""

    name = "clip"

    def __init__(self, config: Optional[ClipConfig] = None, models: Optional[ModelsConfig] = None):
        """`models`: where local weights are (the build's `models.clip_checkpoint`; None there: the pretrained tag)."""
        self.config = config or ClipConfig()
        open_clip, torch = _import_open_clip()
        self._torch = torch
        checkpoint = clip_checkpoint(models)
        weights = str(checkpoint) if checkpoint is not None else self.config.pretrained
        model, _, preprocess = open_clip.create_model_and_transforms(
            self.config.model_name, pretrained=weights, device=self.config.device
        )
        model.eval()
        self._model = model
        self._preprocess = preprocess
        self._tokenizer = open_clip.get_tokenizer(self.config.model_name)
        self.dim = int(getattr(getattr(model, "visual", None), "output_dim", 0) or 0)

    def _normalised(self, features) -> np.ndarray:
        array = features.detach().float().cpu().numpy()
        norms = np.linalg.norm(array, axis=1, keepdims=True)
        if np.any(norms == 0):
            raise ValueError("CLIP returned a zero feature vector")
        return (array / norms).astype(np.float32)

    def encode_crops(self, crops: list[np.ndarray]) -> np.ndarray:
        """N x dim unit rows for RGB uint8 crops."""
        from PIL import Image

        torch = self._torch
        rows = []
        for start in range(0, len(crops), self.config.batch_size):
            batch = torch.stack(
                [self._preprocess(Image.fromarray(c)) for c in crops[start : start + self.config.batch_size]]
            ).to(self.config.device)
            with torch.no_grad():
                rows.append(self._normalised(self._model.encode_image(batch)))
        return np.concatenate(rows) if rows else np.zeros((0, self.dim), dtype=np.float32)

    def encode_text(self, texts: list[str]) -> np.ndarray:
        """N x dim unit rows from CLIP's text tower (for text queries against object features)."""
        torch = self._torch
        tokens = self._tokenizer(list(texts)).to(self.config.device)
        with torch.no_grad():
            return self._normalised(self._model.encode_text(tokens))

    def embed(self, frame: PosedFrame, detections: list[Detection]) -> None:
        if not detections:
            return
        crops = []
        for d in detections:
            x0, y0, x1, y1 = padded_crop_box(
                d.box_xyxy, frame.rgb.shape[:2], self.config.crop_padding, self.config.min_crop_padding_px
            )
            if x1 <= x0 or y1 <= y0:
                raise ValueError(f"detection box {d.box_xyxy} is empty inside a {frame.rgb.shape[1]}x{frame.rgb.shape[0]} image")
            crops.append(np.ascontiguousarray(frame.rgb[y0:y1, x0:x1]))
        features = self.encode_crops(crops)
        if not self.dim:
            self.dim = features.shape[1]
        for d, f in zip(detections, features):
            d.embedding = f

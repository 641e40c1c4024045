"""YOLOX-Nano object detector (COCO, 80 classes) through onnxruntime on the CPU.

The embedded default detector: no model hub, no GPU. The ONNX file comes from the model registry
(backend/models.py, `yolox_onnx`): `--models.yolox-onnx`, the environment variable
RAG3DSG_YOLOX_ONNX, or a download verified against the registry's SHA-256 and cached in
`--models.cache-dir` (default `$XDG_CACHE_HOME/rag3dsg/models`, i.e. `~/.cache/rag3dsg/models`).

The network takes a 1x3x416x416 float32 BGR image in 0..255, letterboxed with pad value 114 and
not normalised; it outputs 1 x N x 85 rows (x, y, w, h relative to the grids of strides 8, 16 and
32, objectness, 80 class scores).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import cv2
import numpy as np

from backend.models import ModelsConfig, yolox_onnx
from shared.errors import ConfigError

COCO_CLASSES: tuple[str, ...] = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog",
    "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella",
    "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite",
    "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle",
    "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange",
    "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch", "potted plant",
    "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "teddy bear", "hair drier", "toothbrush",
)  # fmt: skip
"""The 80 COCO class names in the order of the network's class scores."""

STRIDES: tuple[int, ...] = (8, 16, 32)
PAD_VALUE = 114


@dataclass
class YoloxConfig:
    """How YOLOX-Nano's detections are filtered (its ONNX file comes from the model registry, backend/models.py)."""

    input_size: int = 416
    """Square network input side in pixels (YOLOX-Nano: 416)."""
    score_threshold: float = 0.3
    """Minimum objectness x class score kept, 0..1."""
    nms_iou: float = 0.45
    """IoU above which a lower-scored box of the same class is suppressed, 0..1."""
    ignore_classes: list[str] = field(default_factory=list)
    """COCO class names to drop (e.g. ["person"] for empty-room maps)."""
    max_detections: int = 100
    """At most this many boxes per image after NMS (highest scores first)."""
    num_threads: int = 2
    """onnxruntime intra-op threads (the CPU default must run on a 2-core machine)."""

    def __post_init__(self) -> None:
        if self.input_size <= 0 or self.input_size % 32:
            raise ConfigError(f"input_size must be a positive multiple of 32, got {self.input_size}")
        for name in ("score_threshold", "nms_iou"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"{name} must be in 0..1, got {value}")
        unknown = [c for c in self.ignore_classes if c not in COCO_CLASSES]
        if unknown:
            raise ConfigError(f"ignore_classes has names that are not COCO classes: {unknown}")
        if self.num_threads < 1:
            raise ConfigError(f"num_threads must be >= 1, got {self.num_threads}")


@dataclass
class BoxDetection:
    """One detector box in original-image pixels."""

    box_xyxy: tuple[float, float, float, float]
    """(x0, y0, x1, y1) in pixels of the input image, clipped to it."""
    score: float
    """Objectness x class score, 0..1."""
    class_id: int
    """Index into COCO_CLASSES."""

    @property
    def label(self) -> str:
        return COCO_CLASSES[self.class_id]


def letterbox(bgr: np.ndarray, size: int) -> tuple[np.ndarray, float]:
    """Resize keeping the aspect ratio into the top-left of a size x size canvas padded with 114.

    Returns the canvas (uint8, H=W=size) and the scale from original to network pixels.
    """
    h, w = bgr.shape[:2]
    scale = min(size / h, size / w)
    new_w, new_h = int(round(w * scale)), int(round(h * scale))
    canvas = np.full((size, size, 3), PAD_VALUE, dtype=np.uint8)
    canvas[:new_h, :new_w] = cv2.resize(bgr, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    return canvas, scale


def grid_and_strides(size: int, strides: tuple[int, ...] = STRIDES) -> tuple[np.ndarray, np.ndarray]:
    """Per output row: its grid cell (x, y) (N x 2) and its stride (N x 1), in the network's order."""
    grids, expanded = [], []
    for stride in strides:
        n = size // stride
        ys, xs = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        grids.append(np.stack([xs.ravel(), ys.ravel()], axis=1))
        expanded.append(np.full((n * n, 1), stride))
    return np.concatenate(grids).astype(np.float32), np.concatenate(expanded).astype(np.float32)


def decode_outputs(raw: np.ndarray, input_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Raw N x 85 rows to boxes (N x 4, xyxy in network pixels) and scores (N x 80)."""
    grid, stride = grid_and_strides(input_size)
    if raw.ndim != 2 or raw.shape[0] != grid.shape[0] or raw.shape[1] < 6:
        raise ValueError(f"YOLOX output has shape {raw.shape}, expected ({grid.shape[0]}, 5 + classes)")
    xy = (raw[:, :2] + grid) * stride
    wh = np.exp(raw[:, 2:4]) * stride
    boxes = np.concatenate([xy - wh / 2, xy + wh / 2], axis=1)
    scores = raw[:, 4:5] * raw[:, 5:]
    return boxes, scores


def postprocess(
    raw: np.ndarray, scale: float, image_hw: tuple[int, int], config: YoloxConfig
) -> list[BoxDetection]:
    """Decode, threshold, class-aware NMS, and map boxes back to the original image."""
    boxes, scores = decode_outputs(raw, config.input_size)
    class_ids = scores.argmax(axis=1)
    best = scores[np.arange(len(scores)), class_ids]
    keep = best >= config.score_threshold
    ignored = [COCO_CLASSES.index(c) for c in config.ignore_classes]
    if ignored:
        keep &= ~np.isin(class_ids, ignored)
    boxes, best, class_ids = boxes[keep] / scale, best[keep], class_ids[keep]
    if len(boxes) == 0:
        return []
    h, w = image_hw
    boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, w)
    boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, h)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
    kept = cv2.dnn.NMSBoxesBatched(
        xywh.tolist(), best.tolist(), class_ids.tolist(), config.score_threshold, config.nms_iou
    )
    kept = sorted(np.asarray(kept, dtype=int).ravel().tolist(), key=lambda i: -best[i])
    return [
        BoxDetection(tuple(float(v) for v in boxes[i]), float(best[i]), int(class_ids[i]))
        for i in kept[: config.max_detections]
    ]


class YoloxDetector:
    """YOLOX-Nano on onnxruntime's CPU provider: RGB image -> COCO boxes (see the module docs)."""

    def __init__(self, config: Optional[YoloxConfig] = None, models: Optional[ModelsConfig] = None):
        """`models`: where the ONNX file is (the build's `models`; the registry's defaults when None)."""
        self.config = config or YoloxConfig()
        try:
            import onnxruntime as ort
        except ImportError as exc:
            raise ImportError(
                "the YOLOX detector needs onnxruntime: pip install 'rag3dsg[models]'"
            ) from exc
        self.model_path = yolox_onnx(models)
        options = ort.SessionOptions()
        options.intra_op_num_threads = self.config.num_threads
        options.inter_op_num_threads = 1
        self._session = ort.InferenceSession(
            str(self.model_path), sess_options=options, providers=["CPUExecutionProvider"]
        )
        self._input_name = self._session.get_inputs()[0].name

    def detect(self, rgb: np.ndarray) -> list[BoxDetection]:
        """Boxes for an H x W x 3 uint8 RGB image, highest score first."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an H x W x 3 uint8 RGB image, got {rgb.dtype} {rgb.shape}")
        canvas, scale = letterbox(np.ascontiguousarray(rgb[:, :, ::-1]), self.config.input_size)
        blob = canvas.transpose(2, 0, 1)[None].astype(np.float32)
        raw = self._session.run(None, {self._input_name: blob})[0][0]
        return postprocess(raw, scale, rgb.shape[:2], self.config)

"""Laying images out for a provider: two images side by side in equal squares (the paper's
composite of a re-shot and a crop). Below every stage: the semantics stage lays out the pixels,
and the simulation's side channel lays out the ground truth under them the same way."""

from __future__ import annotations

import cv2
import numpy as np


def _fit(image: np.ndarray, height: int, width: int, nearest: bool) -> np.ndarray:
    """`image` scaled to `height` rows (aspect kept, at most `width` columns) and padded with
    zeros on the right to exactly `width` columns."""
    h, w = image.shape[:2]
    scale = min(height / h, width / w)
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    resized = cv2.resize(image, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)
    out = np.zeros((height, width) + image.shape[2:], dtype=image.dtype)
    out[: resized.shape[0], : resized.shape[1]] = resized
    return out


def side_by_side(left: np.ndarray, right: np.ndarray, height_px: int, nearest: bool) -> np.ndarray:
    """`left` and `right` each fitted into a `height_px` square (aspect kept, padded with zeros),
    joined left to right; `nearest` scales label-like images without mixing values."""
    return np.concatenate([_fit(left, height_px, height_px, nearest), _fit(right, height_px, height_px, nearest)], axis=1)

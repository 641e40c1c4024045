"""Simulated perception: ground-truth masks and embeddings of the synthetic world, with noise.

These providers read the ground-truth instance image of each frame from the simulation's side
channel (`backend.simulated.truth.SimulationTruth`, keyed by the frame's stamp), which only
captures of the synthetic world (`rag3dsg sim`) have; they refuse any other frame. They exist to measure
the mapping stages against known answers, not to stand in for a real model on real data.

Randomness: each frame draws from `numpy.random.default_rng([seed, frame.index])`, so a frame's
output depends on the seed and the frame alone, not on the order frames are processed in.
"""

from __future__ import annotations

import hashlib
from typing import Optional

import cv2
import numpy as np

from backend.ingest.posed_frame import PosedFrame
from backend.perception.base import Detection, Embedder, Segmenter
from backend.simulated.configs import SimulatedEmbedderConfig, SimulatedSegmenterConfig
from backend.simulated.truth import SimulationTruth, instance_votes

NOTHING_CATEGORY = "<no ground-truth object>"
"""Category whose vector a segment gets when it covers only instance id 0."""


def _require_instance(truth: SimulationTruth, frame: PosedFrame) -> np.ndarray:
    if not truth.has_instance(frame.stamp_ns):
        raise ValueError(
            f"frame {frame.index} has no ground-truth instance image: simulated providers run only on "
            "captures of the synthetic world (use yolox+depth / appearance+label or sam / clip on real data)"
        )
    instance = truth.instance_at(frame.stamp_ns)
    if instance.shape != frame.rgb.shape[:2]:
        raise ValueError(f"instance image shape {instance.shape} does not match the colour image {frame.rgb.shape[:2]}")
    return instance


def _tight_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def visible_confidence(mask: np.ndarray, config: SimulatedSegmenterConfig) -> float:
    """The noise-free confidence of a mask: `confidence_mean`, scaled down for a small mask
    (area / (area + confidence_half_px)) and for one that touches the image border."""
    area = int(np.count_nonzero(mask))
    confidence = config.confidence_mean
    if config.confidence_half_px > 0:
        confidence *= area / (area + config.confidence_half_px)
    if mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any():
        confidence *= config.truncated_confidence_scale
    return confidence


def touching_pairs(instance: np.ndarray, ids: set[int]) -> list[tuple[int, int]]:
    """Sorted (a, b), a < b, of ids in `ids` whose masks share a 4-neighbour pixel edge."""
    pairs = set()
    for a, b in ((instance[:, :-1], instance[:, 1:]), (instance[:-1], instance[1:])):
        differ = a != b
        for p, q in zip(a[differ].tolist(), b[differ].tolist()):
            if p in ids and q in ids:
                pairs.add((min(p, q), max(p, q)))
    return sorted(pairs)


class SimulatedSegmenter(Segmenter):
    """"simulated": the synthetic world's ground-truth instance masks with configurable noise."""

    name = "simulated"

    def __init__(self, truth: SimulationTruth, config: Optional[SimulatedSegmenterConfig] = None):
        self.config = config or SimulatedSegmenterConfig()
        self.truth = truth
        self.world = truth.world
        self._structural = {o.id for o in self.world.objects if o.structural}

    def segment(self, frame: PosedFrame) -> list[Detection]:
        instance = _require_instance(self.truth, frame)
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, frame.index])
        ids, counts = np.unique(instance, return_counts=True)
        kept = {
            int(i)
            for i, c in zip(ids, counts)
            if i != 0 and c >= max(cfg.min_pixels, 1) and (cfg.include_structural or int(i) not in self._structural)
        }
        groups = self._merge(instance, kept, rng)
        masks = []
        for group in groups:
            mask = np.isin(instance, group)
            masks.extend(self._split(mask, rng) if rng.random() < cfg.split_prob else [mask])
        detections = []
        for mask in masks:
            mask = self._jitter(mask, rng)
            votes = instance_votes(instance, mask)
            confidence = float(np.clip(rng.normal(visible_confidence(mask, cfg), cfg.confidence_sigma), 0.0, 1.0))
            label = None
            if cfg.with_labels and votes:
                label = self.world.object(max(votes, key=lambda k: (votes[k], -k))).category
            detections.append(
                Detection(mask=mask, box_xyxy=_tight_box(mask), confidence=confidence, label=label,
                          source="simulated")
            )
        return detections

    def _merge(self, instance: np.ndarray, kept: set[int], rng: np.random.Generator) -> list[list[int]]:
        merged_into: dict[int, int] = {}
        if self.config.merge_prob > 0:
            for a, b in touching_pairs(instance, kept):
                # One draw per eligible pair keeps the realised rate equal to merge_prob.
                if a not in merged_into and b not in merged_into and rng.random() < self.config.merge_prob:
                    merged_into[b] = a
                    merged_into[a] = a
        groups: dict[int, list[int]] = {}
        for i in sorted(kept):
            groups.setdefault(merged_into.get(i, i), []).append(i)
        return list(groups.values())

    @staticmethod
    def _split(mask: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
        ys, xs = np.nonzero(mask)
        angle = rng.uniform(0.0, np.pi)
        side = (xs - xs.mean()) * np.cos(angle) + (ys - ys.mean()) * np.sin(angle) >= 0
        if side.all() or not side.any():
            return [mask]
        halves = []
        for keep in (side, ~side):
            half = np.zeros_like(mask)
            half[ys[keep], xs[keep]] = True
            halves.append(half)
        return halves

    def _jitter(self, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.config.jitter_px == 0:
            return mask
        radius = int(rng.integers(-self.config.jitter_px, self.config.jitter_px + 1))
        if radius == 0:
            return mask
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(radius) + 1, 2 * abs(radius) + 1))
        op = cv2.dilate if radius > 0 else cv2.erode
        out = op(mask.astype(np.uint8), kernel).astype(bool)
        return out if out.any() else mask


def category_vector(category: str, dim: int) -> np.ndarray:
    """A fixed random unit vector per category name (seeded by the SHA-256 of the name)."""
    seed = int.from_bytes(hashlib.sha256(category.encode("utf-8")).digest()[:8], "little")
    v = np.random.default_rng(seed).standard_normal(dim)
    return v / np.linalg.norm(v)


class SimulatedEmbedder(Embedder):
    """"simulated": f = normalise(category vector + instance offset + observation noise).

    The category of a segment is that of the ground-truth instance covering most of its mask; a
    segment spanning several instances (under-segmentation) gets the pixel-weighted mix of their
    noise-free vectors; one over no instance at all (id 0 only) gets the "nothing" category's
    vector. Noise vectors have i.i.d. N(0, sigma^2 / dim) components (norm about sigma).
    """

    name = "simulated"

    def __init__(self, truth: SimulationTruth, config: Optional[SimulatedEmbedderConfig] = None):
        self.config = config or SimulatedEmbedderConfig()
        self.truth = truth
        self.world = truth.world
        self.dim = self.config.dim
        self._instance_vectors: dict[int, np.ndarray] = {}

    def instance_vector(self, instance_id: int) -> np.ndarray:
        """The noise-free (per-instance) vector of a ground-truth instance, not normalised."""
        if instance_id not in self._instance_vectors:
            category = self.world.object(instance_id).category
            rng = np.random.default_rng([self.config.seed, instance_id])
            offset = rng.standard_normal(self.dim) * (self.config.instance_sigma / np.sqrt(self.dim))
            self._instance_vectors[instance_id] = category_vector(category, self.dim) + offset
        return self._instance_vectors[instance_id]

    def embed(self, frame: PosedFrame, detections: list[Detection]) -> None:
        instance = _require_instance(self.truth, frame)
        rng = np.random.default_rng([self.config.seed, frame.index, 1])
        for detection in detections:
            votes = instance_votes(instance, detection.mask)
            noise = rng.standard_normal(self.dim) * (self.config.observation_sigma / np.sqrt(self.dim))
            if votes:
                total = sum(votes.values())
                base = sum(self.instance_vector(i) * (n / total) for i, n in sorted(votes.items()))
            else:
                base = category_vector(NOTHING_CATEGORY, self.dim)
            f = base + noise
            detection.embedding = (f / np.linalg.norm(f)).astype(np.float32)

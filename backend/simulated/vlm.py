"""A simulated VLM for captures of the synthetic world. It never runs on real data.

It is blind to the method: it answers from what a real VLM would receive, the pixels of the image
and the prompt's text, by one rule for every image, whichever stage asks. The only thing it adds
is what a real VLM would know by looking: which object of the world each pixel shows. That comes
from the simulation's side channel (`backend.simulated.truth`): the instance image under a
camera crop, the labels of the rendered points under a re-shot (`backend.simulated.world_labels`).

Reading an image (`read_image`, the same function for a crop, a re-shot and each half of a
composite; the composite's prompt says it holds two pictures side by side, split at width // 2):

1. **What shows.** A pixel carries its object's label only where the image shows something: it
   must have a label (0 where no object is, and where a renderer drew no point) and must not be
   part of a flat fill, i.e. one exact colour (within `flat_fill_tolerance`) that covers at least
   `flat_fill_min_fraction` of the image. A render's empty background, and a render replaced by a
   black image, therefore show nothing.
2. **What the image is of.** The prompt asks for the object in the middle of the picture, so
   showing pixels are weighted by a Gaussian around the image centre (`centre_sigma`). The
   dominant instance has the largest weight; objects of interest beat the room's floor, walls and
   ceiling when the best of them holds at least `foreground_min_fraction` of the weight. The mask
   of a crop's segment is not used: a real VLM is not shown it.
3. **How clearly.** The probability of recognising the dominant instance is
   `(1 - base_error_prob) * size * fill ** fill_exponent * share ** clutter_exponent * context`,
   where size = n / (n + recognition_half_px) for its n showing pixels; fill = the share of its
   silhouette (its pixels, closed by `silhouette_radius_px` and with holes filled) that its
   pixels cover, so a sparse or holed view reads as one; share = its weight over the weight of
   every object (not floor, walls or ceiling) that shows; context = 1 - isolation_cost * (1 -
   min(1, s / context_full_share)) for the share s of the showing pixels that are something else
   (what stands around it, the floor under it): an object shown with nothing around it, on a
   blank page, is harder to recognise. A composite is answered from its clearer half.

Answering, with one Generator seeded by the config seed and a hash of the image's pixels, their
labels and the context (the same question always gets the same answer):
- With a context (object-level RAG's nearby captions), the VLM names one of the world's categories
  the context mentions with probability `context_pull * (1 - clarity)`, right or wrong: the less
  clear the image, the more it leans on the hint.
- Otherwise it names the dominant instance with probability `clarity`. A misreading is an "I am
  not sure" answer (`unsure_share`, `unsure_caption`), else a part-whole slip where the world
  relates the object to a part or a whole (`part_whole_share`), else another category of the world.
- The name is the category or, with `synonym_prob`, a synonym; with `modifier_prob` a colour word
  (from the object's albedo) or a size word goes in front.

The free parameters and how they were set are in BENCHMARKS.md (issue 16's calibration):
`centre_sigma` and `isolation_cost` are fitted so that the passive mode and the re-shot-only
mode match the paper's two figures on the calibration worlds; the rest keep the defaults below
and are swept for sensitivity.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass

import cv2
import numpy as np

from backend.simulated.configs import SimulatedVlmConfig
from backend.simulated.truth import SimulationTruth
from backend.types import BackgroundJudge, Captioner, ImageQuery
from shared.sim.world import World, WorldObject

COLOR_WORDS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("white", (0.92, 0.92, 0.90)),
    ("black", (0.08, 0.08, 0.09)),
    ("grey", (0.50, 0.50, 0.50)),
    ("red", (0.80, 0.15, 0.12)),
    ("orange", (0.95, 0.55, 0.08)),
    ("yellow", (0.95, 0.80, 0.15)),
    ("green", (0.25, 0.55, 0.22)),
    ("blue", (0.18, 0.40, 0.75)),
    ("teal", (0.20, 0.50, 0.55)),
    ("purple", (0.55, 0.25, 0.60)),
    ("brown", (0.50, 0.34, 0.20)),
    ("beige", (0.80, 0.70, 0.52)),
)
"""Colour words the simulated VLM may add, with the RGB (0..1) each stands for; an object gets the
word nearest to its albedo."""

SMALL_OBJECT_M = 0.25
"""An object whose largest extent is under this many metres may be called "small"."""
LARGE_OBJECT_M = 1.2
"""An object whose largest extent is over this many metres may be called "large"."""


@dataclass(frozen=True)
class Reading:
    """What the simulated VLM makes of one image (or one half of a composite)."""

    instance_id: int
    """The dominant ground-truth instance, 0 when nothing shows."""
    pixels: int = 0
    """Its showing pixels."""
    share: float = 0.0
    """Its centre weight over that of every object of interest that shows (1 for floor, walls, ceiling alone)."""
    fill: float = 0.0
    """The share of its silhouette its showing pixels cover."""
    surroundings: float = 0.0
    """The share of the showing pixels that are something else than it."""
    clarity: float = 0.0
    """Probability of recognising it (module docs, step 3)."""


def labels_of(truth: SimulationTruth, query: ImageQuery, who: str) -> np.ndarray:
    """The ground-truth ids under the query's pixels, from the side channel; refuses a query whose
    pixels the synthetic world does not know (real data)."""
    labels = truth.labels_under(query)
    if labels is None:
        raise ValueError(
            f"{who} runs only on captures of the synthetic world: this {query.kind} query's pixels come from "
            "nowhere the simulation knows (real data); use a real or embedded provider instead"
        )
    if labels.shape != query.rgb.shape[:2]:
        raise ValueError(f"{who}: the ground truth of this {query.kind} query is {labels.shape}, its image {query.rgb.shape[:2]}")
    return np.asarray(labels).astype(np.int64, copy=False)


def showing(rgb: np.ndarray, config: SimulatedVlmConfig) -> np.ndarray:
    """H x W bool: pixels that are not part of a flat fill (module docs, step 1)."""
    pixels = np.asarray(rgb).reshape(-1, 3)
    packed = (pixels[:, 0].astype(np.int32) << 16) | (pixels[:, 1].astype(np.int32) << 8) | pixels[:, 2]
    colours, counts = np.unique(packed, return_counts=True)
    top = int(np.argmax(counts))
    out = np.ones(len(pixels), dtype=bool)
    if counts[top] >= config.flat_fill_min_fraction * len(pixels):
        fill = np.array([colours[top] >> 16, (colours[top] >> 8) & 255, colours[top] & 255], dtype=np.int16)
        out = np.abs(pixels.astype(np.int16) - fill).max(axis=1) > config.flat_fill_tolerance
    return out.reshape(np.asarray(rgb).shape[:2])


def centre_weights(shape: tuple[int, int], sigma: float) -> np.ndarray:
    """A Gaussian around the image centre, sigma in half-widths and half-heights."""
    height, width = shape
    y = (np.arange(height) - (height - 1) / 2.0) / max(height / 2.0, 0.5)
    x = (np.arange(width) - (width - 1) / 2.0) / max(width / 2.0, 0.5)
    return np.exp(-0.5 * (y[:, None] ** 2 + x[None, :] ** 2) / sigma**2)


def silhouette_fill(pixels: np.ndarray, radius_px: int) -> float:
    """The share of the silhouette of `pixels` (closed by a disc, holes filled) that they cover."""
    count = int(np.count_nonzero(pixels))
    if count == 0:
        return 0.0
    mask = pixels.astype(np.uint8)
    if radius_px > 0:
        pad = radius_px + 1  # closing near the border must not be cut by it
        mask = np.pad(mask, pad)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)[pad:-pad, pad:-pad]
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    silhouette = np.zeros_like(mask)
    cv2.drawContours(silhouette, contours, -1, 1, thickness=cv2.FILLED)
    return min(1.0, count / max(int(np.count_nonzero(silhouette | mask)), 1))


def read_image(labels: np.ndarray, rgb: np.ndarray, world: World, config: SimulatedVlmConfig) -> Reading:
    """The simulated VLM's reading of one picture whose pixels show `labels` (module docs, steps 1-3)."""
    labels = np.asarray(labels).astype(np.int64, copy=False)
    known = {o.id for o in world.objects}
    unknown = sorted(set(np.unique(labels).tolist()) - known - {0})
    if unknown:
        raise ValueError(f"instance ids {unknown[:10]} are not objects of the {world.scene} world (seed {world.seed})")
    visible = (labels > 0) & showing(rgb, config)
    if not visible.any():
        return Reading(0)
    weights = centre_weights(labels.shape, config.centre_sigma)
    ids, inverse = np.unique(labels[visible], return_inverse=True)
    weight = np.bincount(inverse, weights=weights[visible])
    structural = {o.id for o in world.objects if o.structural}
    order = sorted(range(len(ids)), key=lambda k: (-weight[k], int(ids[k])))
    best = order[0]
    objects = [k for k in order if int(ids[k]) not in structural]
    if objects and int(ids[best]) in structural and weight[objects[0]] >= config.foreground_min_fraction * weight.sum():
        best = objects[0]
    instance = int(ids[best])
    object_weight = sum(weight[k] for k in objects)
    share = 1.0 if instance in structural and not objects else float(weight[best] / max(object_weight, weight[best]))
    own = visible & (labels == instance)
    n = int(np.count_nonzero(own))
    fill = silhouette_fill(own, config.silhouette_radius_px)
    surroundings = 1.0 - n / int(np.count_nonzero(visible))
    context = 1.0 - config.isolation_cost * (1.0 - min(1.0, surroundings / config.context_full_share))
    clarity = (
        (1.0 - config.base_error_prob)
        * n / (n + config.recognition_half_px)
        * fill**config.fill_exponent
        * share**config.clutter_exponent
        * context
    )
    return Reading(instance, n, share, fill, surroundings, float(clarity))


def read_query(labels: np.ndarray, query: ImageQuery, world: World, config: SimulatedVlmConfig) -> Reading:
    """The reading of a query: of its image, or of the clearer half of a composite (ties: the left)."""
    if query.kind != "composite":
        return read_image(labels, query.rgb, world, config)
    split = query.rgb.shape[1] // 2
    if split == 0:
        raise ValueError(f"a composite query must be at least 2 pixels wide, got width {query.rgb.shape[1]}")
    halves = [read_image(labels[:, columns], query.rgb[:, columns], world, config)
              for columns in (slice(0, split), slice(split, None))]
    return halves[1] if halves[1].clarity > halves[0].clarity else halves[0]


def query_seed(labels: np.ndarray, rgb: np.ndarray, seed: int, context: str | None) -> np.random.Generator:
    """A Generator that depends only on the seed, the image's labels and pixels, and the context."""
    digest = hashlib.blake2b(digest_size=16)
    instance = np.ascontiguousarray(np.asarray(labels).astype(np.uint32))
    digest.update(str(instance.shape).encode())
    digest.update(instance.tobytes())
    digest.update(np.ascontiguousarray(rgb).tobytes())
    digest.update(b"\x00" + context.encode("utf-8") if context is not None else b"\x01")
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *np.frombuffer(digest.digest(), dtype=np.uint32).tolist()])


def _mentions(text: str, names: list[str]) -> bool:
    lowered = text.lower()
    return any(re.search(rf"(?<![a-z]){re.escape(n.lower())}(?![a-z])", lowered) for n in names)


class SimulatedCaptioner(Captioner):
    """Simulated VLM captioner (synthetic world only): reads the image by the rule of the module
    docs and answers through its confusion model. Refuses real data."""

    name = "simulated-vlm"

    def __init__(self, truth: SimulationTruth, config: SimulatedVlmConfig | None = None) -> None:
        self.truth = truth
        self.world = world = truth.world
        self.config = config if config is not None else SimulatedVlmConfig()
        self._objects = {o.id: o for o in world.objects}
        # One representative object per category, for misreadings and for names a context mentions.
        self._by_category: dict[str, WorldObject] = {}
        for obj in sorted(world.objects_of_interest(), key=lambda o: o.id):
            self._by_category.setdefault(obj.category, obj)
        self._part_whole: dict[int, list[int]] = {o.id: [] for o in world.objects}
        for rel in world.relations:
            if rel.relation == "part of" and rel.subject in self._objects and rel.object in self._objects:
                self._part_whole[rel.subject].append(rel.object)
                self._part_whole[rel.object].append(rel.subject)

    def caption(self, image: ImageQuery, context: str | None = None) -> str:
        cfg = self.config
        labels = labels_of(self.truth, image, who=f"{self.name} ({type(self).__name__})")
        reading = read_query(labels, image, self.world, cfg)
        if reading.instance_id == 0:
            return cfg.empty_caption
        truth = self._objects[reading.instance_id]
        rng = query_seed(labels, image.rgb, cfg.seed, context)
        # Draw every decision in a fixed order, used or not, so one probability does not shift the others.
        u_context, u_read, u_unsure, u_slip, u_synonym, u_modifier = rng.random(6)
        mentioned = []
        if context is not None and context.strip():
            mentioned = [o for o in self._by_category.values() if _mentions(context, o.names())]
        if mentioned and u_context < cfg.context_pull * (1.0 - reading.clarity):
            named = mentioned[int(rng.integers(len(mentioned)))]
        elif u_read < reading.clarity:
            named = truth
        elif u_unsure < cfg.unsure_share:
            return cfg.unsure_caption
        elif u_slip < cfg.part_whole_share and self._part_whole[truth.id]:
            named = self._objects[self._part_whole[truth.id][int(rng.integers(len(self._part_whole[truth.id])))]]
        else:
            others = [o for c, o in self._by_category.items() if c != truth.category]
            named = others[int(rng.integers(len(others)))] if others else truth
        words = named.category
        if named.synonyms and u_synonym < cfg.synonym_prob:
            words = named.synonyms[int(rng.integers(len(named.synonyms)))]
        if u_modifier < cfg.modifier_prob:
            words = f"{self._modifier(named, rng)} {words}"
        return words

    @staticmethod
    def _modifier(obj: WorldObject, rng: np.random.Generator) -> str:
        size = max(obj.extent)
        if rng.random() < 0.5:
            if size < SMALL_OBJECT_M:
                return "small"
            if size > LARGE_OBJECT_M:
                return "large"
        albedo = np.asarray(obj.appearance.color, dtype=float)
        names, colors = zip(*COLOR_WORDS)
        return names[int(np.argmin(np.linalg.norm(np.asarray(colors) - albedo, axis=1)))]


class SimulatedBackgroundJudge(BackgroundJudge):
    """Simulated background judge (synthetic world only): background when the dominant instance of
    the image, read as by `SimulatedCaptioner`, is the room's floor, a wall or the ceiling; the
    caption is ignored. Refuses real data."""

    name = "simulated-background"

    def __init__(self, truth: SimulationTruth, config: SimulatedVlmConfig | None = None) -> None:
        self.truth = truth
        self.world = truth.world
        self.config = config if config is not None else SimulatedVlmConfig()
        self._structural = {o.id for o in self.world.objects if o.structural}

    def is_background(self, image: ImageQuery, caption: str) -> bool:
        labels = labels_of(self.truth, image, who=f"{self.name} ({type(self).__name__})")
        return read_query(labels, image, self.world, self.config).instance_id in self._structural

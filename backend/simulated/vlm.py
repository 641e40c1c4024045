"""A simulated VLM for captures of the synthetic world: it answers from the ground-truth labels
under the image it is shown, through a configurable confusion model. It never runs on real data.

What the simulated VLM "sees" (`read_query`): the ground-truth instance ids under every pixel of
the image, looked up from the query's pixel source in the simulation's side channel
(`backend.simulated.truth`), i.e. the WHOLE crop, not only the object's mask. A real VLM asked for "the
central object in the image" names what fills the picture, so an occluder that covers most of a
crop is named instead of the object the crop was cut for (the paper's Figure 1: a vase in front
of a table). Two refinements keep it from naming the room behind every object:
- Objects of interest beat the room's floor, walls and ceiling whenever the best of them covers
  at least `foreground_min_fraction` of the labelled pixels (a VLM names the chair, not the wall
  showing between its legs); otherwise the surface that covers most pixels is named.
- Equal pixel counts are broken by the pixels inside the query's mask, then by the smaller id;
  with `mask_only` the mask alone is read (when the query has one).

Re-shots (kind "reshot") are read the same way from their rendered instance image: the labels
carried by the object's fused points (`backend.simulated.world_labels`), 0 where no point was
splatted. Composites (kind "composite") follow the paper's layout, the re-shot on the left half
and the best crop on the right half, at equal widths (the left `width // 2` columns are the
re-shot); each half's pixel shares are added, so the instance that dominates both halves together
is named.

The confusion model, applied to the dominant instance in this order, with one Generator seeded by
the config seed and a hash of the query (its instance ids, mask, kind and context), so the same
query always gets the same answer and re-runs and caches agree:
1. random error (`random_error_prob`): the name of another category of the world;
2. else a part-whole slip (`part_whole_prob`, only for objects in a "part of" relation of the
   world): the whole is named for a part, or a part for the whole;
3. synonym (`synonym_prob`): one of the named category's synonyms instead of its canonical name;
4. modifier (`modifier_prob`): a colour word (from the object's albedo) or, for clearly small or
   large objects, a size word, put in front.

How the simulated VLM uses what it is given besides pixels (the paper's intent for object-level
RAG and for the concatenated re-shot):
- A composite whose two halves have the same dominant instance multiplies the random-error and
  part-whole probabilities by `agreement_error_scale`: two views that agree are harder to misread.
- A context (the caption of the nearest reliable object, with its position) is "relevant" when it
  names the true object's category or that of an object related to it in the world (on, in, part
  of, near). A relevant context multiplies the random-error and part-whole probabilities by
  `context_error_scale`, and cancels any part-whole slip towards an object the context names: told
  that a bookcase stands nearby, the VLM does not call the book it is shown a bookcase.
- A context that names only unrelated objects (random retrieval) gives no help, and with
  `misleading_context_prob` the VLM echoes the object it names (a context-induced hallucination).
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass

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


@dataclass
class Reading:
    """What the simulated VLM sees in one query."""

    instance_id: int
    """The dominant ground-truth instance, 0 when no pixel is labelled."""
    halves_agree: bool = False
    """Composite only: the re-shot half and the crop half have the same dominant instance."""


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


def _shares(instance: np.ndarray, mask: np.ndarray | None) -> dict[int, tuple[float, int]]:
    """Per labelled id: (fraction of the labelled pixels, pixels inside the mask)."""
    ids, counts = np.unique(instance[instance > 0], return_counts=True)
    total = counts.sum()
    in_mask: dict[int, int] = {}
    if mask is not None:
        inside = np.asarray(mask, dtype=bool) & (instance > 0)
        masked_ids, masked_counts = np.unique(instance[inside], return_counts=True)
        in_mask = dict(zip(masked_ids.tolist(), masked_counts.tolist()))
    return {int(i): (float(c) / total, in_mask.get(int(i), 0)) for i, c in zip(ids, counts)}


def _pick(shares: dict[int, tuple[float, int]], world: World, foreground_min_fraction: float) -> int:
    """The dominant id of pooled shares: objects of interest first when they cover enough."""
    if not shares:
        return 0
    structural = {o.id for o in world.objects if o.structural}

    def rank(i: int) -> tuple[float, int, int]:
        share, masked = shares[i]
        return (share, masked, -i)

    best = max(shares, key=rank)
    objects = [i for i in shares if i not in structural]
    if objects and best in structural:
        best_object = max(objects, key=rank)
        total = sum(s for s, _ in shares.values())
        if shares[best_object][0] >= foreground_min_fraction * total:
            return best_object
    return best


def read_query(labels: np.ndarray, query: ImageQuery, world: World, config: SimulatedVlmConfig) -> Reading:
    """The dominant ground-truth instance of a query whose pixels show `labels` (`labels_of`; see
    the module docs for the rules)."""
    instance = np.asarray(labels).astype(np.int64, copy=False)
    mask = query.mask if query.mask is not None else None
    if config.mask_only and mask is not None:
        instance = np.where(np.asarray(mask, dtype=bool), instance, 0)
    known = {o.id for o in world.objects}
    unknown = sorted(set(np.unique(instance).tolist()) - known - {0})
    if unknown:
        raise ValueError(f"instance ids {unknown[:10]} are not objects of the {world.scene} world (seed {world.seed})")
    if query.kind != "composite":
        return Reading(_pick(_shares(instance, mask), world, config.foreground_min_fraction))
    split = instance.shape[1] // 2
    if split == 0:
        raise ValueError(f"a composite query must be at least 2 pixels wide, got width {instance.shape[1]}")
    halves = []
    for columns in (slice(0, split), slice(split, None)):
        halves.append(_shares(instance[:, columns], None if mask is None else np.asarray(mask)[:, columns]))
    pooled: dict[int, tuple[float, int]] = {}
    for half in halves:
        for i, (share, masked) in half.items():
            previous = pooled.get(i, (0.0, 0))
            pooled[i] = (previous[0] + share, previous[1] + masked)
    left, right = (_pick(h, world, config.foreground_min_fraction) for h in halves)
    return Reading(_pick(pooled, world, config.foreground_min_fraction), halves_agree=bool(left and left == right))


def query_seed(labels: np.ndarray, query: ImageQuery, seed: int, context: str | None) -> np.random.Generator:
    """A Generator that depends only on the seed and the query's ground truth (`labels`), mask, kind and context."""
    digest = hashlib.blake2b(digest_size=16)
    instance = np.ascontiguousarray(np.asarray(labels).astype(np.uint32))
    digest.update(str(instance.shape).encode())
    digest.update(instance.tobytes())
    if query.mask is not None:
        digest.update(np.packbits(np.asarray(query.mask, dtype=bool)).tobytes())
    digest.update(query.kind.encode())
    digest.update(b"\x00" + context.encode("utf-8") if context is not None else b"\x01")
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *np.frombuffer(digest.digest(), dtype=np.uint32).tolist()])


def _mentions(text: str, names: list[str]) -> bool:
    lowered = text.lower()
    return any(re.search(rf"(?<![a-z]){re.escape(n.lower())}(?![a-z])", lowered) for n in names)


class SimulatedCaptioner(Captioner):
    """Simulated VLM captioner (synthetic world only): answers from the ground-truth labels under the
    image through the confusion model of `SimulatedVlmConfig` (see the module docs). Refuses real data."""

    name = "simulated-vlm"

    def __init__(self, truth: SimulationTruth, config: SimulatedVlmConfig | None = None) -> None:
        self.truth = truth
        self.world = world = truth.world
        self.config = config if config is not None else SimulatedVlmConfig()
        self._objects = {o.id: o for o in world.objects}
        interest = world.objects_of_interest()
        # One representative object per category, for random errors and echoes.
        self._by_category: dict[str, WorldObject] = {}
        for obj in sorted(interest, key=lambda o: o.id):
            self._by_category.setdefault(obj.category, obj)
        self._part_whole: dict[int, list[int]] = {o.id: [] for o in world.objects}
        self._related: dict[int, set[int]] = {o.id: set() for o in world.objects}
        for rel in world.relations:
            if rel.subject not in self._objects or rel.object not in self._objects:
                continue
            self._related[rel.subject].add(rel.object)
            self._related[rel.object].add(rel.subject)
            if rel.relation == "part of":
                self._part_whole[rel.subject].append(rel.object)
                self._part_whole[rel.object].append(rel.subject)

    def caption(self, image: ImageQuery, context: str | None = None) -> str:
        cfg = self.config
        labels = labels_of(self.truth, image, who=f"{self.name} ({type(self).__name__})")
        reading = read_query(labels, image, self.world, cfg)
        if reading.instance_id == 0:
            return cfg.empty_caption
        truth = self._objects[reading.instance_id]
        rng = query_seed(labels, image, cfg.seed, context)
        error_scale = cfg.agreement_error_scale if reading.halves_agree else 1.0
        mentioned: list[WorldObject] = []
        relevant = False
        if context is not None and context.strip():
            mentioned = [o for o in self._by_category.values() if _mentions(context, o.names())]
            related_categories = {truth.category} | {self._objects[i].category for i in self._related[truth.id]}
            relevant = any(o.category in related_categories for o in mentioned)
            if relevant:
                error_scale *= cfg.context_error_scale
        # Draw every decision in a fixed order, used or not, so one probability does not shift the others.
        u_echo, u_random, u_slip, u_synonym, u_modifier = rng.random(5)
        named = truth
        if mentioned and not relevant and u_echo < cfg.misleading_context_prob:
            named = mentioned[int(rng.integers(len(mentioned)))]
        elif u_random < cfg.random_error_prob * error_scale:
            others = [o for c, o in self._by_category.items() if c != truth.category]
            if others:
                named = others[int(rng.integers(len(others)))]
        elif u_slip < cfg.part_whole_prob * error_scale and self._part_whole[truth.id]:
            candidate = self._objects[self._part_whole[truth.id][int(rng.integers(len(self._part_whole[truth.id])))]]
            # Told that the candidate stands nearby, the VLM does not call this object by its name.
            if not (context and _mentions(context, candidate.names())):
                named = candidate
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
    """Simulated background judge (synthetic world only): background when the dominant ground-truth
    instance under the image (read as by `SimulatedCaptioner`) is the room's floor, a wall or the
    ceiling; the caption is ignored. Refuses real data."""

    name = "simulated-background"

    def __init__(self, truth: SimulationTruth, config: SimulatedVlmConfig | None = None) -> None:
        self.truth = truth
        self.world = truth.world
        self.config = config if config is not None else SimulatedVlmConfig()
        self._structural = {o.id for o in self.world.objects if o.structural}

    def is_background(self, image: ImageQuery, caption: str) -> bool:
        labels = labels_of(self.truth, image, who=f"{self.name} ({type(self).__name__})")
        reading = read_query(labels, image, self.world, self.config)
        return reading.instance_id in self._structural

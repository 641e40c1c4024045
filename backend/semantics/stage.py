"""The semantics stage: fused objects -> captioned, verified, rectified nodes (paper section 3.2).

Per object (`describe_object`):
    crop captions     the captioner names each of the top-k crops (best crop first)
    re-shot           the best virtual view of the object's points is rendered and captioned
    uncertainty       similarities of the crop captions to the re-shot caption, KMeans K = 3,
                      consensus cluster and reliability s_hat
    consensus         the merger turns the consensus captions and the re-shot caption into c_hat
    background        the background judge looks at the crop most similar to the re-shot
Across objects (`rectify`):
    object-level RAG  the most reliable half keeps c_hat; every other object is re-captioned
                      from its re-shot beside its best crop, with its nearest reliable object's
                      caption as context

Abstentions: an answer that names nothing ("object", "unknown", "I cannot tell";
`lexicon.is_abstention`) is set aside before clustering, voting and merging, whichever provider
gave it. It lowers the object's reliability: s_hat is scaled by the share of the object's answers
(its crop captions and its re-shot caption) that named something. When the re-shot abstains, the
medoid of the crop captions that named something is the reference instead (as in "no_reshot").
When every answer abstains, the node keeps the label mapping voted for most (the segmenter's
detector classes) with reliability 0.0, or is `UNNAMED_CAPTION` when mapping had none. A RAG
re-caption that abstains leaves the caption as it was.

Every caption a provider gives (crop, re-shot, merged, RAG re-caption) must pass the
vocabulary-free node-caption rule (`caption_checks`: at most 8 words of at most 32 characters,
letters, digits and noun-phrase punctuation) or it is INVALID_CAPTION, whichever provider gave
it: no text that is not a short noun phrase becomes a node's caption.

`SemanticsConfig.mode` selects the paper's method ("full"), its passive baseline (captions of
the top-3 crops, majority vote, no re-shot, no RAG), "reshot_only" (the caption of the best
re-shot alone: the paper's "re-shot VLM" row; no crop is captioned, and the background judge is
shown the re-shot) or one of the ablations: "no_reshot" (the
medoid crop caption is the reference and no re-shot image is made), "no_rag" (c_hat is final),
"random_rag" (anchors drawn at random from the document), "no_uncertainty" (the document is a
random half instead of the most reliable half).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Literal, Optional, Sequence

import numpy as np

from backend.mapping.objects import MapObject
from backend.caption_checks import is_sane_caption
from backend.semantics.factory import SemanticProviders
from backend.semantics.lexicon import canonical, names_something, normalize
from backend.types import INVALID_CAPTION, UNNAMED_CAPTION, FramePixels, ImageQuery
from backend.semantics.rag import RagCandidate, RagConfig, anchor_context, composite_query, plan_rag
from backend.semantics.reshot import ReshotResult, prior_directions_of, reshoot
from backend.semantics.reshot_views import ReshotConfig
from backend.semantics.uncertainty import (
    CaptionConsensus,
    UncertaintyConfig,
    consensus_without_reshot,
    estimate_reliability,
    passive_majority_caption,
)
from shared.errors import ConfigError

Mode = Literal["full", "passive", "reshot_only", "no_reshot", "no_rag", "random_rag", "no_uncertainty"]
MODES: tuple[str, ...] = ("full", "passive", "reshot_only", "no_reshot", "no_rag", "random_rag", "no_uncertainty")


@dataclass
class SemanticsConfig:
    """The semantics stage: which method or ablation, and its parameters."""

    mode: Mode = "full"
    """"full" (the paper's method), "passive" (baseline), "reshot_only" (the re-shot's caption alone) or an
    ablation: no_reshot, no_rag, random_rag, no_uncertainty."""
    crop_captions: int = 5
    """Captioned crops per object, the most confident first (the paper's top-k)."""
    passive_crops: int = 3
    """Crops the passive baseline votes over (the paper: top-3)."""
    prune_background: bool = True
    """Ask the background judge about each object's best crop and mark walls, floors and ceilings."""
    reshot: ReshotConfig = field(default_factory=ReshotConfig)
    """Candidate views, their scores and the rendering of the re-shot."""
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    """KMeans over the caption similarities."""
    rag: RagConfig = field(default_factory=RagConfig)
    """The object document and retrieval."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"SemanticsConfig.mode must be one of {MODES}, got {self.mode!r}")
        if self.crop_captions < 1 or self.passive_crops < 1:
            raise ConfigError(f"crop_captions and passive_crops must be >= 1, got {self.crop_captions}, {self.passive_crops}")

    def rag_config(self) -> RagConfig:
        """The RAG settings this mode implies."""
        rag = replace(self.rag)
        if self.mode == "random_rag":
            rag.retrieval = "random"
        if self.mode == "no_uncertainty":
            rag.selection = "random"
        return rag


@dataclass
class ObjectSemantics:
    """Everything the semantics stage decided about one object, for the graph and for review."""

    object_id: int
    crop_queries: list[ImageQuery]
    crop_captions: list[str]
    reshot: Optional[ReshotResult] = None
    reshot_caption: Optional[str] = None
    consensus: Optional[CaptionConsensus] = None
    consensus_caption: str = INVALID_CAPTION
    merge_rule: str = ""
    reliability: float = 0.0
    best_crop: int = 0
    """Index (into crop_queries) of the crop most similar to the re-shot caption."""
    is_background: bool = False
    rag_anchor: Optional[int] = None
    final_caption: str = INVALID_CAPTION
    caption_rule: str = ""
    """How final_caption was reached: the merge rule, "rag", "passive majority", ..."""

    @property
    def tag(self) -> str:
        return canonical(self.final_caption) if names_something(self.final_caption) else self.final_caption


def crop_queries(obj: MapObject, k: int) -> list[ImageQuery]:
    """The object's k most confident crops that kept their pixels, as captioner queries."""
    queries = []
    for crop in obj.crops:
        if crop.image is None or crop.image.size == 0:
            continue
        queries.append(ImageQuery(rgb=crop.image, source=FramePixels(int(crop.stamp_ns), tuple(crop.box_xyxy)),
                                  mask=crop.mask, kind="crop",
                                  detector_label=crop.label, detector_score=float(crop.confidence) if crop.label else None))
        if len(queries) == k:
            break
    return queries


def _sane(caption: str) -> str:
    """A provider's caption, or INVALID_CAPTION when it fails the node-caption rule."""
    return caption if is_sane_caption(caption) else INVALID_CAPTION


def _caption(providers: SemanticProviders, query: ImageQuery, context: Optional[str] = None) -> str:
    return _sane(providers.captioner.caption(query) if context is None else providers.captioner.caption(query, context=context))


def _merge(providers: SemanticProviders, captions: list[str], reference: str) -> tuple[str, str]:
    caption, rule = providers.merger.merge_with_rule(captions, reference)
    return _sane(caption), rule


def _map_label(obj: MapObject) -> Optional[str]:
    """The label mapping voted for most (ties: alphabetical), or None."""
    named = [(n, label) for label, n in obj.labels.items() if names_something(label)]
    return min(named, key=lambda item: (-item[0], item[1]))[1] if named else None


def _fall_back_to_map_label(result: ObjectSemantics, obj: MapObject) -> None:
    """Every answer abstained: the node keeps mapping's label, or stays unnamed; reliability 0."""
    label = _map_label(obj)
    result.final_caption = result.consensus_caption = label if label is not None else UNNAMED_CAPTION
    result.reliability = 0.0
    result.caption_rule = result.merge_rule = "map label (all answers abstained)" if label else "all answers abstained"


def _describe_passive(result: ObjectSemantics, obj: MapObject, captions: list[str], config: SemanticsConfig) -> None:
    top = captions[: config.passive_crops]
    named = [c for c in top if names_something(c)]
    result.caption_rule = "passive majority"
    if not named:
        _fall_back_to_map_label(result, obj)
        return
    majority = passive_majority_caption(named, top_k=len(named))
    result.final_caption = result.consensus_caption = majority
    result.reliability = sum(normalize(c) == normalize(majority) for c in named) / len(top)
    result.best_crop = next(i for i, c in enumerate(captions) if normalize(c) == normalize(majority))


def _describe_reshot_only(obj: MapObject, providers: SemanticProviders, config: SemanticsConfig) -> ObjectSemantics:
    """The best re-shot's caption is the node's; the background judge looks at the re-shot too."""
    result = ObjectSemantics(obj.id, [], [])
    result.reshot = reshoot(obj.points, obj.colors, prior_directions_of(obj.crops), config.reshot)
    query = result.reshot.best.to_image_query(obj.id)
    result.reshot_caption = _caption(providers, query)
    if names_something(result.reshot_caption):
        result.final_caption = result.consensus_caption = result.reshot_caption
        result.reliability = 1.0
        result.caption_rule = result.merge_rule = "re-shot alone"
    else:
        _fall_back_to_map_label(result, obj)
    if config.prune_background:
        result.is_background = providers.background.is_background(query, result.final_caption)
    return result


def describe_object(obj: MapObject, providers: SemanticProviders, config: SemanticsConfig, text_encoder) -> ObjectSemantics:
    """Captions, re-shot, uncertainty, consensus caption and background flag of one object."""
    if config.mode == "reshot_only":
        return _describe_reshot_only(obj, providers, config)
    k = config.passive_crops if config.mode == "passive" else config.crop_captions
    queries = crop_queries(obj, k)
    captions = [_caption(providers, q) for q in queries]
    result = ObjectSemantics(obj.id, queries, captions)
    if config.mode == "passive":
        _describe_passive(result, obj, captions, config)
    else:
        named_index = [i for i, c in enumerate(captions) if names_something(c)]
        named = [captions[i] for i in named_index]
        answers, named_answers = len(captions), len(named)
        reshot_named = False
        if config.mode != "no_reshot":
            result.reshot = reshoot(obj.points, obj.colors, prior_directions_of(obj.crops), config.reshot)
            result.reshot_caption = _caption(providers, result.reshot.best.to_image_query(obj.id))
            reshot_named = names_something(result.reshot_caption)
            answers += 1
            named_answers += int(reshot_named)
        if reshot_named:
            consensus = estimate_reliability(named, result.reshot_caption, text_encoder, config.uncertainty)
            if len(consensus.similarities):
                result.best_crop = named_index[int(np.argmax(consensus.similarities))]
        elif named:
            consensus = consensus_without_reshot(named, text_encoder, config.uncertainty)
            result.best_crop = named_index[named.index(consensus.reference_caption)]
        else:
            consensus = None
        if consensus is None:
            _fall_back_to_map_label(result, obj)
        else:
            result.consensus = consensus
            result.reliability = float(consensus.reliability) * named_answers / answers
            result.consensus_caption, result.merge_rule = _merge(providers, consensus.consensus_captions,
                                                                 consensus.reference_caption)
            result.final_caption = result.consensus_caption
            result.caption_rule = result.merge_rule
    if config.prune_background and queries:
        result.is_background = providers.background.is_background(queries[result.best_crop], result.final_caption)
    return result


def rectify(semantics: Sequence[ObjectSemantics], objects: Sequence[MapObject], providers: SemanticProviders,
            config: SemanticsConfig) -> None:
    """Object-level RAG over all objects (in place): uncertain objects get re-captioned with context."""
    if config.mode in ("passive", "reshot_only", "no_rag"):
        return
    by_id = {o.id: o for o in objects}
    candidates = [RagCandidate(s.object_id, s.reliability, s.consensus_caption, by_id[s.object_id].center())
                  for s in semantics if not s.is_background]
    plan = plan_rag(candidates, config.rag_config())
    entries = {s.object_id: s for s in semantics}
    for object_id, anchors in plan.anchors.items():
        item = entries[object_id]
        if not anchors or not item.crop_queries:
            continue
        context = anchor_context([entries[a].final_caption for a in anchors])
        crop = item.crop_queries[item.best_crop]
        query = crop if item.reshot is None else composite_query(item.reshot.best.to_image_query(item.object_id), crop,
                                                                 config.rag.composite_height_px)
        answer = _caption(providers, query, context)
        item.rag_anchor = anchors[0]
        if names_something(answer):
            item.final_caption = answer
            item.caption_rule = "rag"
        else:
            item.caption_rule = f"{item.caption_rule}; rag abstained"


def describe_objects(objects: Sequence[MapObject], providers: SemanticProviders, config: SemanticsConfig, text_encoder,
                     progress: Optional[Callable[[int, int], None]] = None) -> list[ObjectSemantics]:
    """The whole stage: every object described, then rectified by RAG."""
    def one(obj: MapObject) -> ObjectSemantics:
        return describe_object(obj, providers, config, text_encoder)

    semantics: list[ObjectSemantics] = []
    if providers.parallel_calls > 1:
        # Endpoint calls wait on the network: describe several objects at once, within the
        # client's concurrency limit; results keep the objects' order.
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=providers.parallel_calls) as pool:
            for item in pool.map(one, objects):
                semantics.append(item)
                if progress:
                    progress(len(semantics), len(objects))
    else:
        for obj in objects:
            semantics.append(one(obj))
            if progress:
                progress(len(semantics), len(objects))
    rectify(semantics, objects, providers, config)
    return semantics
